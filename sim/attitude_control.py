"""The attitude loop: a quaternion-error P controller that turns an attitude setpoint into body
rates, as PX4's ``mc_att_control`` does (written from scratch).

A reduced-attitude step first tilts the thrust axis the shortest way, then the yaw error is added
with weight ``yaw_p / roll_p`` (roll and pitch win over yaw); the rate setpoint is
``P * 2 sign(q_e.w) q_e.xyz`` with ``q_e = q^-1 q_sp``, plus an optional yaw-rate feed-forward about
the NED down axis, clipped to the rate limits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class AttitudeGains:
    """PX4 defaults: MC_ROLL_P = MC_PITCH_P = 6.5, MC_YAW_P = 2.8; rate limits 220 / 200 deg/s."""

    p_1_s: tuple[float, float, float] = (6.5, 6.5, 2.8)
    max_rate_rad_s: tuple[float, float, float] = (
        math.radians(220.0),
        math.radians(220.0),
        math.radians(200.0),
    )


def attitude_rates(
    q: tuple[float, float, float, float],
    q_sp: tuple[float, float, float, float],
    gains: AttitudeGains,
    yaw_rate_ff_rad_s: float = 0.0,
) -> tuple[float, float, float]:
    """Body-rate setpoint (FRD, rad/s) that turns attitude ``q`` towards ``q_sp``.

    Written out: a numerical kernel in scalars (about 70 lines); it runs at the attitude-loop rate
    of every simulated vehicle, where tuples and helper calls would cost more than the arithmetic.
    """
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
