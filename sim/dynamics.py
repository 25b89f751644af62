"""Rigid-body quad-X dynamics with motor lag, drag, wind and ground contact.

Frames: inertial NED, body FRD; the attitude quaternion ``(w, x, y, z)`` rotates body vectors into
NED (Hamilton product, ``q_dot = 1/2 q * (0, omega)``). Rotor numbering and the yaw-torque sign are
documented in :mod:`sim.airframe`.

Model, per rotor ``i`` with command ``c_i`` (thrust target in newtons, already ``cmd_i * T_max``):

* motor lag ``T_i' = (c_i - T_i) / tau`` integrated exactly over one step,
* thrust ``T_i`` along body -z, roll torque ``-y_i T_i``, pitch torque ``x_i T_i``, yaw torque
  ``+-k T_i`` (counter-clockwise rotors 0 and 1 positive),
* ``m v' = R (0, 0, -sum T) + m g - c_d (v - wind)``,
* ``I w' = tau_rotors - c_w w - w x I w``,
* fixed step, semi-implicit Euler for velocity/position and angular rate, the exponential map for
  the quaternion (then renormalised), so the attitude stays a unit quaternion for ever.

Ground: a flat plane at NED down = ``ground_down_m``. When the vehicle touches it and the net
force pushes into it, the ground carries the load: velocity and rates are zero (static friction,
no sliding), roll and pitch are levelled (yaw kept) and the kinematic acceleration is zero, so an
ideal accelerometer reads ``(0, 0, -g)``. A descent that would cross the plane stops on it.

The hot path is plain Python floats (no numpy): small-array numpy costs about a microsecond per
operation, far more than the whole step here.
"""

from __future__ import annotations

import math

from sim.airframe import Airframe
from sim.rotation import ned_to_frd

_LEVEL_EPS = 1e-12
#: The ground keeps carrying the vehicle until the net upward acceleration exceeds this: a thrust
#: equal to the weight up to rounding must not make the contact (and the land detector) flicker.
_LIFTOFF_ACCEL_M_S2 = 1e-6
#: Distance above the plane that still counts as touching it.
_CONTACT_TOLERANCE_M = 1e-9


class QuadDynamics:
    """The plant: state in plain float attributes, advanced by :meth:`step` / :meth:`step_ideal`."""

    __slots__ = (
        "_alpha",
        "_d",
        "_g",
        "_half_dt",
        "_ix",
        "_ix_inv",
        "_iy",
        "_iy_inv",
        "_iz",
        "_iz_inv",
        "_k",
        "_kd",
        "_kw",
        "_m_inv",
        "ad",
        "ae",
        "airframe",
        "an",
        "contact",
        "contact_steps",
        "dt",
        "ground_down_m",
        "pd",
        "pe",
        "pn",
        "qw",
        "qx",
        "qy",
        "qz",
        "t0",
        "t1",
        "t2",
        "t3",
        "vd",
        "ve",
        "vn",
        "wind_d",
        "wind_e",
        "wind_n",
        "wx",
        "wy",
        "wz",
    )

    def __init__(self, airframe: Airframe, dt_s: float, ground_down_m: float = 0.0) -> None:
        self.airframe = airframe
        self.dt = dt_s
        self.ground_down_m = ground_down_m
        self._alpha = 1.0 - math.exp(-dt_s / airframe.motor_time_constant_s)
        self._d = airframe.rotor_offset_m
        self._k = airframe.yaw_torque_per_thrust_m
        self._kw = airframe.angular_drag_n_m_s_rad
        self._kd = airframe.linear_drag_n_s_m
        self._m_inv = 1.0 / airframe.mass_kg
        self._g = airframe.gravity_m_s2
        self._ix, self._iy, self._iz = airframe.inertia_kg_m2
        self._ix_inv = 1.0 / self._ix
        self._iy_inv = 1.0 / self._iy
        self._iz_inv = 1.0 / self._iz
        self._half_dt = 0.5 * dt_s
        self.wind_n = self.wind_e = self.wind_d = 0.0
        self.reset((0.0, 0.0, ground_down_m), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))

    def reset(
        self,
        pos_ned_m: tuple[float, float, float],
        vel_ned_m_s: tuple[float, float, float],
        quat_wxyz: tuple[float, float, float, float],
        *,
        accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0),
        rates_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
        motor_thrust_n: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
    ) -> None:
        """Put the body in a given state (the quaternion is normalised)."""
        self.pn, self.pe, self.pd = (float(v) for v in pos_ned_m)
        self.vn, self.ve, self.vd = (float(v) for v in vel_ned_m_s)
        self.an, self.ae, self.ad = (float(v) for v in accel_ned_m_s2)
        qw, qx, qy, qz = (float(v) for v in quat_wxyz)
        n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self.qw, self.qx, self.qy, self.qz = qw / n, qx / n, qy / n, qz / n
        self.wx, self.wy, self.wz = (float(v) for v in rates_frd_rad_s)
        self.t0, self.t1, self.t2, self.t3 = (float(v) for v in motor_thrust_n)
        self.contact = self.pd >= self.ground_down_m - _CONTACT_TOLERANCE_M
        self.contact_steps = 0

    # ------------------------------------------------------------------ hot path
    def step(self, c0: float, c1: float, c2: float, c3: float) -> None:
        """Advance one step with rotor thrust targets ``c_i`` (N), through the motor lag."""
        a = self._alpha
        t0 = self.t0 + (c0 - self.t0) * a
        t1 = self.t1 + (c1 - self.t1) * a
        t2 = self.t2 + (c2 - self.t2) * a
        t3 = self.t3 + (c3 - self.t3) * a
        self.t0 = t0
        self.t1 = t1
        self.t2 = t2
        self.t3 = t3
        d = self._d
        kw = self._kw
        wx = self.wx
        wy = self.wy
        wz = self.wz
        # torques (body FRD): rotors, angular drag, gyroscopic w x I w
        ixwx = self._ix * wx
        iywy = self._iy * wy
        izwz = self._iz * wz
        dwx = (d * (t1 + t2 - t0 - t3) - kw * wx - (wy * izwz - wz * iywy)) * self._ix_inv
        dwy = (d * (t0 + t2 - t1 - t3) - kw * wy - (wz * ixwx - wx * izwz)) * self._iy_inv
        dwz = (self._k * (t0 + t1 - t2 - t3) - kw * wz - (wx * iywy - wy * ixwx)) * self._iz_inv
        self._translate(t0 + t1 + t2 + t3, dwx, dwy, dwz, False)

    def step_ideal(self, thrust_total_n: float, wx: float, wy: float, wz: float) -> None:
        """Advance one step with the rates imposed and the total thrust acting at once (no lag)."""
        q = 0.25 * thrust_total_n
        self.t0 = self.t1 = self.t2 = self.t3 = q
        self.wx = wx
        self.wy = wy
        self.wz = wz
        self._translate(thrust_total_n, 0.0, 0.0, 0.0, True)

    def _translate(  # noqa: PLR0915 - a numerical kernel, see its docstring
        self, f: float, dwx: float, dwy: float, dwz: float, ideal: bool
    ) -> None:
        """Translation, ground contact and the attitude update of one step.

        Written out: a numerical kernel in scalars (about 80 lines); it runs at every physics step
        of every vehicle, where tuples, helper calls and attribute lookups in a loop would cost
        more than the arithmetic (see the module docstring).
        """
        qw = self.qw
        qx = self.qx
        qy = self.qy
        qz = self.qz
        kd = self._kd
        mi = self._m_inv
        vn = self.vn
        ve = self.ve
        vd = self.vd
        # thrust along body -z: R (0, 0, -f) = -f * third column of R
        fm = f * mi
        an = -fm * 2.0 * (qx * qz + qw * qy) - kd * mi * (vn - self.wind_n)
        ae = -fm * 2.0 * (qy * qz - qw * qx) - kd * mi * (ve - self.wind_e)
        ad = -fm * (1.0 - 2.0 * (qx * qx + qy * qy)) - kd * mi * (vd - self.wind_d) + self._g
        pd = self.pd
        gd = self.ground_down_m
        if pd >= gd - _CONTACT_TOLERANCE_M and ad > -_LIFTOFF_ACCEL_M_S2:
            # resting on the ground: it carries the load, friction holds the vehicle
            self.pd = gd
            self.vn = self.ve = self.vd = 0.0
            self.an = self.ae = self.ad = 0.0
            self.wx = self.wy = self.wz = 0.0
            if qx * qx + qy * qy > _LEVEL_EPS:
                n = math.sqrt(qw * qw + qz * qz)
                if n < 1e-9:  # upside down: pick yaw 0
                    self.qw, self.qx, self.qy, self.qz = 1.0, 0.0, 0.0, 0.0
                else:
                    self.qw, self.qx, self.qy, self.qz = qw / n, 0.0, 0.0, qz / n
            self.contact = True
            self.contact_steps += 1
            return
        dt = self.dt
        self.an = an
        self.ae = ae
        self.ad = ad
        vn += an * dt
        ve += ae * dt
        vd += ad * dt
        pd += vd * dt
        if pd >= gd:
            # touchdown: the plane stops the descent (and, by friction, the sliding)
            pd = gd
            vn = ve = vd = 0.0
            self.contact = True
        else:
            self.contact = False
            self.contact_steps = 0
        self.pn += vn * dt
        self.pe += ve * dt
        self.pd = pd
        self.vn = vn
        self.ve = ve
        self.vd = vd
        if ideal:
            wx = self.wx
            wy = self.wy
            wz = self.wz
        else:
            wx = self.wx + dwx * dt
            wy = self.wy + dwy * dt
            wz = self.wz + dwz * dt
            self.wx = wx
            self.wy = wy
            self.wz = wz
        # exponential map: q <- q * (cos h, sin h * w / |w|), h = |w| dt / 2
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)
        if wn > 1e-12:
            h = wn * self._half_dt
            ca = math.cos(h)
            s = math.sin(h) / wn
            b = wx * s
            c = wy * s
            e = wz * s
            nw = qw * ca - qx * b - qy * c - qz * e
            nx = qw * b + qx * ca + qy * e - qz * c
            ny = qw * c - qx * e + qy * ca + qz * b
            nz = qw * e + qx * c - qy * b + qz * ca
            n = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            self.qw = nw * n
            self.qx = nx * n
            self.qy = ny * n
            self.qz = nz * n

    # ------------------------------------------------------------------ derived quantities
    def specific_force_frd(self) -> tuple[float, float, float]:
        """R^T (a - g): what an ideal accelerometer reads."""
        return ned_to_frd(
            (self.qw, self.qx, self.qy, self.qz), (self.an, self.ae, self.ad - self._g)
        )
