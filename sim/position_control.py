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
  tilt or the thrust saturates or the vehicle rests on the ground (anti-windup).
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
    if yaw_w > 1.0:
        yaw_w = 1.0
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
        lx if rx_sp > lx else (-lx if rx_sp < -lx else rx_sp),
        ly if ry_sp > ly else (-ly if ry_sp < -ly else ry_sp),
        lz if rz_sp > lz else (-lz if rz_sp < -lz else rz_sp),
    )


class PositionController:
    """Position P -> velocity PID -> acceleration -> (attitude, normalised thrust)."""

    def __init__(
        self,
        dt_s: float,
        hover_thrust_norm: float,
        gravity_m_s2: float,
        gains: PositionGains | None = None,
    ) -> None:
        self.dt = dt_s
        self.hover = hover_thrust_norm
        self.g = gravity_m_s2
        self.gains = gains or PositionGains()
        self.reset()

    def reset(self) -> None:
        self.int_n = self.int_e = self.int_d = 0.0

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
        en, ee, ed = vn - vel[0], ve - vel[1], vd - vel[2]
        an = g.vel_p_xy_1_s * en + self.int_n - g.vel_d_xy * accel[0]
        ae = g.vel_p_xy_1_s * ee + self.int_e - g.vel_d_xy * accel[1]
        ad = g.vel_p_z_1_s * ed + self.int_d - g.vel_d_z * accel[2]
        # thrust direction: body z along -(a - g); keep some positive vertical thrust
        up = self.g - ad
        min_up = self.g * g.thrust_min_norm / self.hover * math.cos(g.max_tilt_rad)
        if up < min_up:
            up = min_up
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
            dt = self.dt
            if not tilt_limited:
                self.int_n = _clip(self.int_n + g.vel_i_xy_1_s2 * en * dt, lim)
                self.int_e = _clip(self.int_e + g.vel_i_xy_1_s2 * ee * dt, lim)
            if not thrust_limited:
                self.int_d = _clip(self.int_d + g.vel_i_z_1_s2 * ed * dt, lim)
        return quat_from_body_z((zn, ze, zd), yaw_sp), thrust


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (-lim if v < -lim else v)
