"""Outer loops: attitude P (quaternion error) and the cascaded position/velocity controller.

Behaviour follows PX4's ``mc_att_control`` and ``mc_pos_control``, written from scratch:

* attitude: a reduced-attitude step first tilts the thrust axis the shortest way, then the yaw
  error is added with weight ``yaw_p / roll_p`` (roll and pitch win over yaw); the rate setpoint
  is ``P * 2 sign(q_e.w) q_e.xyz`` with ``q_e = q^-1 q_sp``, plus an optional yaw-rate
  feed-forward about the NED down axis, clipped to the rate limits;
* position: ``v_sp = P_pos (p_sp - p)`` (or a given velocity), limited to the horizontal and
  vertical speed limits; velocity PID with the acceleration as the derivative
  ``a_sp = P (v_sp - v) + I int(v_sp - v) - D a``; the acceleration becomes a thrust direction
  (body z along ``-(a_sp - g)``, tilt limited) and a collective thrust that keeps the vertical
  acceleration (vertical priority), scaled by the hover thrust; integrators are frozen while the
  tilt or the thrust saturates or the vehicle rests on the ground (anti-windup);
* a drag feed-forward ``(c_d / m) v_sp`` (the simulator knows its own airframe; PX4 leaves drag
  to the integrator) makes velocity tracking in still air exact, and entering in flight preloads
  the integrators with the thrust acting at that moment, so switching modes does not bump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.dynamics import quat_from_body_z


@dataclass(frozen=True)
class AttitudeGains:
    """PX4 defaults: MC_ROLL_P = MC_PITCH_P = 6.5, MC_YAW_P = 2.8; rate limits 220 / 200 deg/s."""

    p_1_s: tuple[float, float, float] = (6.5, 6.5, 2.8)
    max_rate_rad_s: tuple[float, float, float] = (
        math.radians(220.0),
        math.radians(220.0),
        math.radians(200.0),
    )


@dataclass(frozen=True)
class PositionGains:
    """PX4-like defaults (MPC_XY_P, MPC_Z_P, MPC_XY_VEL_*_ACC, MPC_Z_VEL_*_ACC, MPC_TILTMAX_AIR)."""

    pos_p_xy_1_s: float = 0.95
    pos_p_z_1_s: float = 1.0
    vel_p_xy_1_s: float = 1.8
    vel_i_xy_1_s2: float = 0.4
    vel_d_xy: float = 0.2
    vel_p_z_1_s: float = 4.0
    vel_i_z_1_s2: float = 2.0
    vel_d_z: float = 0.0
    max_speed_xy_m_s: float = 5.0
    max_speed_up_m_s: float = 1.5
    max_speed_down_m_s: float = 1.0
    max_tilt_rad: float = math.radians(35.0)
    thrust_min_norm: float = 0.12
    thrust_max_norm: float = 1.0
    integral_limit_m_s2: float = 5.0
    #: the velocity setpoint slews at most this fast (PX4 smooths it likewise: MPC_ACC_HOR,
    #: MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX); the slew is fed forward as acceleration
    max_accel_xy_m_s2: float = 3.0
    max_accel_up_m_s2: float = 4.0
    max_accel_down_m_s2: float = 3.0
    #: natural frequency of the critically damped smoothing after the slew limit
    smoothing_1_s: float = 8.0


def attitude_rates(
    q: tuple[float, float, float, float],
    q_sp: tuple[float, float, float, float],
    gains: AttitudeGains,
    yaw_rate_ff_rad_s: float = 0.0,
) -> tuple[float, float, float]:
    """Body-rate setpoint (FRD, rad/s) that turns attitude ``q`` towards ``q_sp``."""
    w, x, y, z = q
    dw, dx, dy, dz = q_sp
    # body z axes (third columns of R) of the current and desired attitude, in NED
    ezx = 2.0 * (x * z + w * y)
    ezy = 2.0 * (y * z - w * x)
    ezz = 1.0 - 2.0 * (x * x + y * y)
    fzx = 2.0 * (dx * dz + dw * dy)
    fzy = 2.0 * (dy * dz - dw * dx)
    fzz = 1.0 - 2.0 * (dx * dx + dy * dy)
    # shortest rotation taking e_z to f_z (NED): (1 + e.f, e x f), normalised
    cw = 1.0 + ezx * fzx + ezy * fzy + ezz * fzz
    cx = ezy * fzz - ezz * fzy
    cy = ezz * fzx - ezx * fzz
    cz = ezx * fzy - ezy * fzx
    yaw_w = gains.p_1_s[2] / gains.p_1_s[0] if gains.p_1_s[0] > 0 else 1.0
    yaw_w = min(yaw_w, 1.0)
    n2 = cw * cw + cx * cx + cy * cy + cz * cz
    if cw > 1e-6 and n2 > 1e-12:
        n = 1.0 / math.sqrt(n2)
        cw, cx, cy, cz = cw * n, cx * n, cy * n, cz * n
        # reduced setpoint: current attitude with the thrust axis tilted onto the desired one
        rw = cw * w - cx * x - cy * y - cz * z
        rx = cw * x + cx * w + cy * z - cz * y
        ry = cw * y - cx * z + cy * w + cz * x
        rz = cw * z + cx * y - cy * x + cz * w
        # remaining rotation about the body z axis: m = r^-1 q_sp
        mw = rw * dw + rx * dx + ry * dy + rz * dz
        mz = rw * dz - rx * dy + ry * dx - rz * dw
        if mw < 0.0:
            mw, mz = -mw, -mz
        ang = math.atan2(mz, mw) * yaw_w
        sw, sz = math.cos(ang), math.sin(ang)
        # q_sp' = r * (cos, 0, 0, sin)
        dw, dx, dy, dz = (
            rw * sw - rz * sz,
            rx * sw + ry * sz,
            ry * sw - rx * sz,
            rz * sw + rw * sz,
        )
    # error quaternion q^-1 q_sp
    ew = w * dw + x * dx + y * dy + z * dz
    ex = w * dx - x * dw - y * dz + z * dy
    ey = w * dy + x * dz - y * dw - z * dx
    ez = w * dz - x * dy + y * dx - z * dw
    sgn = 2.0 if ew >= 0.0 else -2.0
    kx, ky, kz = gains.p_1_s
    rx_sp = sgn * ex * kx
    ry_sp = sgn * ey * ky
    rz_sp = sgn * ez * kz / yaw_w if yaw_w > 0 else sgn * ez * kz
    if yaw_rate_ff_rad_s:
        # NED down axis in body: third row of R
        rx_sp += yaw_rate_ff_rad_s * 2.0 * (x * z - w * y)
        ry_sp += yaw_rate_ff_rad_s * 2.0 * (y * z + w * x)
        rz_sp += yaw_rate_ff_rad_s * ezz
    lx, ly, lz = gains.max_rate_rad_s
    return (
        lx if rx_sp > lx else (max(rx_sp, -lx)),
        ly if ry_sp > ly else (max(ry_sp, -ly)),
        lz if rz_sp > lz else (max(rz_sp, -lz)),
    )


class PositionController:
    """Position P -> velocity PID -> acceleration -> (attitude, normalised thrust)."""

    def __init__(
        self,
        dt_s: float,
        hover_thrust_norm: float,
        gravity_m_s2: float,
        gains: PositionGains | None = None,
        *,
        drag_per_mass_1_s: float = 0.0,
    ) -> None:
        self.dt = dt_s
        self.hover = hover_thrust_norm
        self.g = gravity_m_s2
        self.gains = gains or PositionGains()
        self.drag = drag_per_mass_1_s
        self.reset()

    def reset(self, vel: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Zero the velocity integrators (on the ground, before a take-off); the smoothed
        velocity setpoint starts at ``vel``."""
        self.int_n = self.int_e = self.int_d = 0.0
        self._start_reference(vel)

    def _start_reference(self, vel: tuple[float, float, float]) -> None:
        self.ref_n, self.ref_e, self.ref_d = vel
        self.fv_n, self.fv_e, self.fv_d = vel
        self.fa_n = self.fa_e = self.fa_d = 0.0

    def initialise(
        self, thrust_accel_ned: tuple[float, float, float], vel: tuple[float, float, float]
    ) -> None:
        """Bumpless entry in flight: preload the integrators so that, with zero velocity error,
        the output is the thrust acting now (``thrust_accel_ned``: rotor thrust / mass, NED)."""
        lim = self.gains.integral_limit_m_s2
        k = self.drag
        self._start_reference(vel)
        self.int_n = _clip(thrust_accel_ned[0] - k * vel[0], lim)
        self.int_e = _clip(thrust_accel_ned[1] - k * vel[1], lim)
        self.int_d = _clip(thrust_accel_ned[2] + self.g - k * vel[2], lim)

    def velocity_setpoint(
        self, pos_sp: tuple[float, float, float], pos: tuple[float, float, float]
    ) -> tuple[float, float, float]:
        g = self.gains
        return (
            g.pos_p_xy_1_s * (pos_sp[0] - pos[0]),
            g.pos_p_xy_1_s * (pos_sp[1] - pos[1]),
            g.pos_p_z_1_s * (pos_sp[2] - pos[2]),
        )

    def update(
        self,
        vel_sp: tuple[float, float, float],
        vel: tuple[float, float, float],
        accel: tuple[float, float, float],
        yaw_sp: float,
        freeze_integral: bool,
    ) -> tuple[tuple[float, float, float, float], float]:
        """Velocity setpoint (NED) -> (attitude setpoint quaternion, normalised thrust)."""
        g = self.gains
        vn, ve, vd = vel_sp
        h = math.hypot(vn, ve)
        if h > g.max_speed_xy_m_s:
            k = g.max_speed_xy_m_s / h
            vn *= k
            ve *= k
        if vd < -g.max_speed_up_m_s:
            vd = -g.max_speed_up_m_s
        elif vd > g.max_speed_down_m_s:
            vd = g.max_speed_down_m_s
        # slew-limited reference velocity and its rate (fed forward)
        dt = self.dt
        dn, de = vn - self.ref_n, ve - self.ref_e
        step_h = g.max_accel_xy_m_s2 * dt
        h = math.hypot(dn, de)
        if h > step_h:
            dn *= step_h / h
            de *= step_h / h
        dd = vd - self.ref_d
        if dd > g.max_accel_down_m_s2 * dt:
            dd = g.max_accel_down_m_s2 * dt
        elif dd < -g.max_accel_up_m_s2 * dt:
            dd = -g.max_accel_up_m_s2 * dt
        self.ref_n += dn
        self.ref_e += de
        self.ref_d += dd
        # critically damped second-order smoothing of the slewed reference rounds the corners
        # (so the lagging vehicle does not overshoot the speed limits); its rate is fed forward
        w = g.smoothing_1_s
        k1 = w * w * dt
        k2 = 2.0 * w * dt
        fa_n = self.fa_n + k1 * (self.ref_n - self.fv_n) - k2 * self.fa_n
        fa_e = self.fa_e + k1 * (self.ref_e - self.fv_e) - k2 * self.fa_e
        fa_d = self.fa_d + k1 * (self.ref_d - self.fv_d) - k2 * self.fa_d
        self.fa_n, self.fa_e, self.fa_d = fa_n, fa_e, fa_d
        vn = self.fv_n = self.fv_n + fa_n * dt
        ve = self.fv_e = self.fv_e + fa_e * dt
        vd = self.fv_d = self.fv_d + fa_d * dt
        en, ee, ed = vn - vel[0], ve - vel[1], vd - vel[2]
        k = self.drag
        an = g.vel_p_xy_1_s * en + self.int_n - g.vel_d_xy * accel[0] + k * vn + fa_n
        ae = g.vel_p_xy_1_s * ee + self.int_e - g.vel_d_xy * accel[1] + k * ve + fa_e
        ad = g.vel_p_z_1_s * ed + self.int_d - g.vel_d_z * accel[2] + k * vd + fa_d
        # thrust direction: body z along -(a - g); keep some positive vertical thrust
        up = self.g - ad
        min_up = self.g * g.thrust_min_norm / self.hover * math.cos(g.max_tilt_rad)
        up = max(up, min_up)
        horiz = math.hypot(an, ae)
        max_h = up * math.tan(g.max_tilt_rad)
        tilt_limited = horiz > max_h
        if tilt_limited:
            k = max_h / horiz
            an *= k
            ae *= k
        zn, ze, zd = -an, -ae, up
        nz = math.sqrt(zn * zn + ze * ze + zd * zd)
        zn, ze, zd = zn / nz, ze / nz, zd / nz
        thrust = self.hover * up / self.g / zd
        thrust_limited = False
        if thrust > g.thrust_max_norm:
            thrust = g.thrust_max_norm
            thrust_limited = True
        elif thrust < g.thrust_min_norm:
            thrust = g.thrust_min_norm
            thrust_limited = True
        if not freeze_integral:
            lim = g.integral_limit_m_s2
            if not tilt_limited:
                self.int_n = _clip(self.int_n + g.vel_i_xy_1_s2 * en * dt, lim)
                self.int_e = _clip(self.int_e + g.vel_i_xy_1_s2 * ee * dt, lim)
            if not thrust_limited:
                self.int_d = _clip(self.int_d + g.vel_i_z_1_s2 * ed * dt, lim)
        return quat_from_body_z((zn, ze, zd), yaw_sp), thrust


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (max(v, -lim))
