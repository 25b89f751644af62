"""Body-rate controller (PID + feed-forward, anti-windup) and the quad-X mixer with saturation.

Behaviour follows PX4's ``mc_rate_control`` and its sequential-desaturation allocator, written
from scratch in physical units:

* angular-acceleration demand ``alpha = P (w_sp - w) + I int(w_sp - w) - D w_dot`` per axis (the
  derivative acts on the measured rate, so setpoint steps do not kick),
* torque ``tau = J alpha + c_w w_sp + w x J w``: the feed-forward cancels the angular drag at
  the commanded rate and the gyroscopic coupling, so a constant rate is held without integrator,
* mixer: rotor thrusts from (collective, roll, pitch, yaw). Saturation: roll/pitch are scaled down
  if their spread alone exceeds the rotor range, or if they would push a rotor below zero (the
  collective is never raised to make room, like PX4 with airmode off, so a thrust below hover on
  the ground never lifts off); a rotor above its maximum lowers the collective as little as
  needed; yaw gets what headroom is left. Roll and pitch thus win over yaw, and yaw never changes
  the collective.
* anti-windup: an axis' integrator is frozen while the mixer saturates that axis, while the
  vehicle rests on the ground, and it is clamped to ``integral_limit``.

Default gains: with motor lag ``tau_m`` the roll loop is ``tau_m s^2 + (1 + D) s + P``; P = 20,
D = 0.4 gives 20 rad/s natural frequency with damping 0.7 for the SIH quad (tau_m = 0.05 s).
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.airframe import Airframe


@dataclass(frozen=True)
class RateGains:
    """Per-axis (roll, pitch, yaw) gains of the rate PID, in angular-acceleration units."""

    p_1_s: tuple[float, float, float] = (20.0, 20.0, 10.0)
    i_1_s2: tuple[float, float, float] = (0.5, 0.5, 0.3)
    d: tuple[float, float, float] = (0.4, 0.4, 0.0)
    integral_limit_rad_s2: tuple[float, float, float] = (10.0, 10.0, 4.0)


class RateController:
    """Rate PID + mixer. :meth:`update` returns the four rotor thrust targets in newtons."""

    __slots__ = (
        "dt",
        "dx",
        "dy",
        "dz",
        "gains",
        "int_x",
        "int_y",
        "int_z",
        "inv4d",
        "inv4k",
        "ix",
        "ix_gain",
        "iy",
        "iy_gain",
        "iz",
        "iz_gain",
        "kw",
        "lx",
        "ly",
        "lz",
        "prev_x",
        "prev_y",
        "prev_z",
        "px",
        "py",
        "pz",
        "saturated_rp",
        "saturated_yaw",
        "tmax",
    )

    def __init__(self, airframe: Airframe, dt_s: float, gains: RateGains | None = None) -> None:
        g = gains or RateGains()
        self.gains = g
        self.dt = dt_s
        self.ix, self.iy, self.iz = airframe.inertia_kg_m2
        self.kw = airframe.angular_drag_n_m_s_rad
        self.tmax = airframe.max_thrust_per_rotor_n
        self.inv4d = 1.0 / (4.0 * airframe.rotor_offset_m)
        self.inv4k = 1.0 / (4.0 * airframe.yaw_torque_per_thrust_m)
        self.px, self.py, self.pz = g.p_1_s
        # integral gains pre-multiplied by dt; derivative gains pre-divided by dt
        self.ix_gain, self.iy_gain, self.iz_gain = (k * dt_s for k in g.i_1_s2)
        self.dx, self.dy, self.dz = (k / dt_s for k in g.d)
        self.lx, self.ly, self.lz = g.integral_limit_rad_s2
        self.reset()

    def reset(self, rates_frd_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Clear the integrators; ``rates_frd_rad_s`` seeds the derivative's previous sample."""
        self.int_x = self.int_y = self.int_z = 0.0
        self.prev_x, self.prev_y, self.prev_z = rates_frd_rad_s
        self.saturated_rp = False
        self.saturated_yaw = False

    def update(
        self,
        spx: float,
        spy: float,
        spz: float,
        wx: float,
        wy: float,
        wz: float,
        thrust_total_n: float,
        freeze_integral: bool,
    ) -> tuple[float, float, float, float]:
        """One control step: rate setpoint and measurement (FRD, rad/s) -> rotor thrusts (N)."""
        ex = spx - wx
        ey = spy - wy
        ez = spz - wz
        if not freeze_integral:
            if not self.saturated_rp:
                v = self.int_x + self.ix_gain * ex
                self.int_x = self.lx if v > self.lx else (max(v, -self.lx))
                v = self.int_y + self.iy_gain * ey
                self.int_y = self.ly if v > self.ly else (max(v, -self.ly))
            if not self.saturated_yaw:
                v = self.int_z + self.iz_gain * ez
                self.int_z = self.lz if v > self.lz else (max(v, -self.lz))
        ax = self.px * ex + self.int_x - self.dx * (wx - self.prev_x)
        ay = self.py * ey + self.int_y - self.dy * (wy - self.prev_y)
        az = self.pz * ez + self.int_z - self.dz * (wz - self.prev_z)
        self.prev_x = wx
        self.prev_y = wy
        self.prev_z = wz
        ix = self.ix
        iy = self.iy
        iz = self.iz
        kw = self.kw
        tx = ix * ax + kw * spx + (wy * iz * wz - wz * iy * wy)
        ty = iy * ay + kw * spy + (wz * ix * wx - wx * iz * wz)
        tz = iz * az + kw * spz + (wx * iy * wy - wy * ix * wx)
        return self.mix(thrust_total_n, tx, ty, tz)

    def mix(
        self, thrust_total_n: float, tx: float, ty: float, tz: float
    ) -> tuple[float, float, float, float]:
        """Quad-X allocation with roll/pitch priority; sets the saturation flags."""
        tmax = self.tmax
        r = tx * self.inv4d
        p = ty * self.inv4d
        y = tz * self.inv4k
        c = 0.25 * thrust_total_n
        # roll/pitch parts: rotor 0 and 1 get +-m0, rotors 2 and 3 get +-m2
        m0 = p - r
        m2 = r + p
        a0 = m0 if m0 >= 0.0 else -m0
        a2 = m2 if m2 >= 0.0 else -m2
        s = max(a2, a0)
        sat_rp = False
        if 2.0 * s > tmax:
            k = 0.5 * tmax / s
            m0 *= k
            m2 *= k
            a0 *= k
            a2 *= k
            s = 0.5 * tmax
            sat_rp = True
        if c < s:
            # never raise the collective to make room (PX4 without airmode): give up roll/pitch
            k = c / s
            m0 *= k
            m2 *= k
            a0 *= k
            a2 *= k
            s = c
            sat_rp = True
        elif c > tmax - s:
            c = tmax - s
        # yaw: rotors 0, 1 get +y, rotors 2, 3 get -y; clip to the headroom left
        if y >= 0.0:
            ymax = tmax - c - a0
            lim = c - a2
        else:
            ymax = tmax - c - a2
            lim = c - a0
            y = -y
        ymax = min(ymax, lim)
        sat_yaw = False
        if y > ymax:
            y = max(0.0, ymax)
            sat_yaw = True
        if tz < 0.0:
            y = -y
        self.saturated_rp = sat_rp
        self.saturated_yaw = sat_yaw
        return (c + m0 + y, c - m0 + y, c + m2 - y, c - m2 - y)
