"""Input transformation of the paper (section IV, eq. 13-15): planned acceleration and jerk per
axis (NED) into body-rate and normalised-thrust setpoints (FRD) for the autopilot.

With a := R r mu + g (13), the multirotor (12) becomes three triple integrators with jerk
u = R M(mu) [mu_dot; omega_B], M(mu) = [r, -S(r mu)] (15). The minimum-norm inverse is
[mu_dot; omega_B] = M(mu)^+ R^T u with, for mu != 0 and |r| = 1, the 4x3 matrix

    M(mu)^+ = [ r^T ; -S(r / mu)^T ]   (the row r^T stacked on the 3x3 block -S(r / mu)^T).

The paper prints it as [r, -S(r/mu)^T]^T, which does not typecheck as written (r is a column):
that is a typo for the stacking above, which is what :func:`input_matrix_pinv` computes and
what the closed form in :class:`InputTransform` uses.

Pure mathematics: no I/O, no clock. Frames: inertial NED, body FRD; SI units and radians.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from etmav.core.errors import ParameterError, check_number

#: Standard gravity (m/s^2); PX4's CONSTANTS_ONE_G has the same value.
STANDARD_GRAVITY_M_S2 = 9.80665
#: Gravity in the inertial NED frame: down is +z.
GRAVITY_NED_M_S2 = np.array([0.0, 0.0, STANDARD_GRAVITY_M_S2])
#: Direction of the thrust in the body FRD frame (r of the paper): a multicopter pushes along -z.
THRUST_AXIS_FRD = np.array([0.0, 0.0, -1.0])
#: Below this specific thrust (m/s^2) the transformation (15) is singular: refuse to invert.
MIN_SPECIFIC_THRUST_M_S2 = 1e-3


def skew(v: np.ndarray) -> np.ndarray:
    """S(v) of the paper: the 3x3 skew-symmetric matrix with S(v) w = v x w."""
    x, y, z = (float(c) for c in v)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def input_matrix(mu: float, r: np.ndarray = THRUST_AXIS_FRD) -> np.ndarray:
    """M(mu) = [r, -S(r mu)], shape (3, 4): maps [mu_dot; omega_B] to R^T u (15)."""
    r = np.asarray(r, dtype=float)
    return np.column_stack([r, -skew(r * mu)])


def input_matrix_pinv(mu: float, r: np.ndarray = THRUST_AXIS_FRD) -> np.ndarray:
    """M(mu)^+ = [r^T; -S(r / mu)^T] (r^T on top of -S(r / mu)^T), shape (4, 3): the right inverse
    of M(mu) for mu != 0, |r| = 1 (the paper's "[r, -S(r/mu)^T]^T" is a typo for this)."""
    if not abs(mu) >= MIN_SPECIFIC_THRUST_M_S2:
        raise ValueError(
            f"specific thrust mu must satisfy |mu| >= {MIN_SPECIFIC_THRUST_M_S2}, got {mu!r}"
        )
    r = np.asarray(r, dtype=float)
    return np.vstack([r[None, :], -skew(r / mu).T])


def jerk_to_rates(
    jerk_ned_m_s3: np.ndarray, rot_ned_frd: np.ndarray, mu_m_s2: float
) -> tuple[float, np.ndarray]:
    """The feed-forward of (15): (mu_dot in m/s^3, omega_B in rad/s FRD) with the least norm.

    ``rot_ned_frd`` is R (body FRD to NED). The returned omega_B has no component along r: the
    yaw rate is free and is chosen elsewhere.
    """
    sol = input_matrix_pinv(mu_m_s2) @ (
        np.asarray(rot_ned_frd).T @ np.asarray(jerk_ned_m_s3, dtype=float)
    )
    return float(sol[0]), sol[1:]


def thrust_from_acceleration(acc_ned_m_s2: np.ndarray) -> tuple[float, np.ndarray]:
    """(13) solved for the thrust: mu = |a - g| and the inertial thrust direction (a - g) / mu."""
    f = np.asarray(acc_ned_m_s2, dtype=float) - GRAVITY_NED_M_S2
    mu = float(np.linalg.norm(f))
    if not mu >= MIN_SPECIFIC_THRUST_M_S2:
        raise ValueError(
            f"planned acceleration {acc_ned_m_s2!r} needs (near) zero thrust: free fall"
        )
    return mu, f / mu


def tilt_rad(rot_ned_frd: np.ndarray) -> float:
    """Angle between the body's thrust axis and straight up."""
    cos_tilt = -float((np.asarray(rot_ned_frd) @ THRUST_AXIS_FRD)[2])
    return math.acos(max(-1.0, min(1.0, cos_tilt)))


def yaw_rad(rot_ned_frd: np.ndarray) -> float:
    """Heading (ZYX Euler yaw) of R."""
    r = np.asarray(rot_ned_frd)
    return math.atan2(float(r[1, 0]), float(r[0, 0]))


def quat_to_rot(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix (body FRD to NED) of a unit quaternion (w, x, y, z), MAVLink's order."""
    w, x, y, z = (float(c) for c in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0 or not math.isfinite(n):
        raise ValueError(f"quaternion must be finite and non-zero, got {q_wxyz!r}")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class SetpointLimits:
    """What the transformation may ask of the vehicle; everything beyond is clipped and counted."""

    max_tilt_rad: float = math.radians(35.0)
    max_roll_pitch_rate_rad_s: float = math.radians(180.0)
    max_yaw_rate_rad_s: float = math.radians(60.0)
    thrust_norm_min: float = 0.05
    thrust_norm_max: float = 0.9

    def __post_init__(self) -> None:
        # angles are stated in degrees, as people (and the config files) give them
        check_number("max_tilt_rad", math.degrees(self.max_tilt_rad), gt=0, lt=90, unit="deg")
        for name in ("max_roll_pitch_rate_rad_s", "max_yaw_rate_rad_s"):
            check_number(name, math.degrees(getattr(self, name)), gt=0, unit="deg/s")
        check_number("thrust_norm_min", self.thrust_norm_min, ge=0, lt=1)
        check_number("thrust_norm_max", self.thrust_norm_max, gt=0, le=1)
        if not self.thrust_norm_min < self.thrust_norm_max:
            raise ParameterError(
                "thrust_norm_min",
                f"must be < thrust_norm_max = {self.thrust_norm_max:g}, "
                f"got {self.thrust_norm_min:g}",
            )

    @property
    def rate_bounds_rad_s(self) -> tuple[float, float, float]:
        """The bounds of the body rates, in FRD order (roll, pitch, yaw)."""
        rp = self.max_roll_pitch_rate_rad_s
        return rp, rp, self.max_yaw_rate_rad_s


@dataclass(frozen=True)
class TransformConfig:
    """Gains of the input transformation.

    ``attitude_gain_1_s`` turns the measured thrust direction toward the planned one
    (0: pure feed-forward (15)); ``yaw_gain_1_s`` holds the heading.
    """

    hover_thrust: float = 0.5
    attitude_gain_1_s: float = 8.0
    yaw_gain_1_s: float = 2.0
    limits: SetpointLimits = field(default_factory=SetpointLimits)

    def __post_init__(self) -> None:
        check_number("hover_thrust", self.hover_thrust, gt=0, lt=1)
        check_number("attitude_gain_1_s", self.attitude_gain_1_s, ge=0)
        check_number("yaw_gain_1_s", self.yaw_gain_1_s, ge=0)


class RateSetpoint(NamedTuple):
    """One SET_ATTITUDE_TARGET worth: body rates (FRD, rad/s) and normalised thrust (0..1);
    with ``quat_wxyz`` an attitude target (body FRD to NED) that the autopilot's attitude loop
    flies, the rates then being the plan's feed-forward (15) at that attitude, for the record.
    A named tuple: one is made for every setpoint, on the path from telemetry to the wire."""

    rates_frd_rad_s: tuple[float, float, float]
    thrust_norm: float
    mu_m_s2: float
    mu_dot_m_s3: float
    clipped: tuple[str, ...] = ()
    quat_wxyz: tuple[float, float, float, float] | None = None

    def is_finite(self) -> bool:
        q = self.quat_wxyz or ()
        r = self.rates_frd_rad_s
        # a finite sum means every term is (NaN and inf propagate); an overflow takes the test
        return math.isfinite(r[0] + r[1] + r[2] + self.thrust_norm + sum(q)) or all(
            math.isfinite(v) for v in (*r, self.thrust_norm, *q)
        )


#: ``tilt``: the planned thrust direction beyond max_tilt (turned back to it); ``tilt_feedforward``:
#: the jerk feed-forward dropped because it would tilt the vehicle further while the vehicle is
#: at or beyond max_tilt; ``yaw_hold``: no heading hold (the body z axis near horizontal, where
#: a yaw rate cannot be had from body rates); the rest are the setpoint's bounds.
CLIP_NAMES = (
    "tilt",
    "tilt_feedforward",
    "roll_rate",
    "pitch_rate",
    "yaw_rate",
    "yaw_hold",
    "thrust",
)
#: The clip of each body rate, in FRD order.
_RATE_CLIPS = ("roll_rate", "pitch_rate", "yaw_rate")
#: Below this |cos(roll)| the heading hold is skipped (its rate would divide by ~0).
MIN_COS_ROLL_FOR_YAW = 1e-3


class InputTransform:
    """Planned (a*, u*) and measured attitude R into a :class:`RateSetpoint`; counts every clip."""

    def __init__(self, config: TransformConfig | None = None) -> None:
        self.config = config or TransformConfig()
        self.clip_counts: dict[str, int] = {name: 0 for name in CLIP_NAMES}

    def __call__(  # noqa: PLR0915 - a kernel, written out (see the docstring)
        self,
        acc_ned_m_s2: Sequence[float] | np.ndarray,
        jerk_ned_m_s3: Sequence[float] | np.ndarray,
        rot_ned_frd: Sequence[Sequence[float]] | np.ndarray,
        yaw_ref_rad: float | None = None,
        thrust_acc_ned_m_s2: Sequence[float] | np.ndarray | None = None,
    ) -> RateSetpoint:
        """``acc_ned_m_s2`` gives the thrust direction the feedback turns toward and M(mu)^+;
        ``thrust_acc_ned_m_s2`` (default: the same) the thrust magnitude, so that a caller can
        evaluate it ahead of time to cover the rotors' lag.

        Written out: the closed form of (15) with the feedback, the heading hold and every limit
        in plain floats, on the path from telemetry to setpoint (numpy's per-call cost would be
        most of the latency budget); each step is commented where it happens."""
        # Plain floats: this runs for every setpoint, where numpy's per-call cost would dominate.
        # The closed forms below are (15) with r = (0, 0, -1): with w = R^T u,
        # mu_dot = r . w = -w_z and omega = (r x w) / mu = (w_y, -w_x, 0) / mu.
        cfg, lim = self.config, self.config.limits
        clipped: list[str] = []
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot_ned_frd
        r00, r01, r02, r10, r11, r12 = (
            float(r00),
            float(r01),
            float(r02),
            float(r10),
            float(r11),
            float(r12),
        )
        r20, r21, r22 = float(r20), float(r21), float(r22)
        g = STANDARD_GRAVITY_M_S2
        fx, fy, fz = (float(acc_ned_m_s2[0]), float(acc_ned_m_s2[1]), float(acc_ned_m_s2[2]) - g)
        mu = math.sqrt(fx * fx + fy * fy + fz * fz)
        if not mu >= MIN_SPECIFIC_THRUST_M_S2:
            raise ValueError(
                f"planned acceleration {acc_ned_m_s2!r} needs (near) zero thrust: free fall"
            )
        bx, by, bz = fx / mu, fy / mu, fz / mu
        if thrust_acc_ned_m_s2 is None:
            mu_cmd = mu
        else:
            t_acc = thrust_acc_ned_m_s2
            tx, ty, tz = float(t_acc[0]), float(t_acc[1]), float(t_acc[2])
            tz -= g
            mu_cmd = math.sqrt(tx * tx + ty * ty + tz * tz)
        # Tilt limit on the planned thrust direction: rotate it toward up, keep its heading.
        cos_max = math.cos(lim.max_tilt_rad)
        at_tilt_limit = r22 <= cos_max  # the vehicle itself (cos tilt = R_22) at or beyond it
        if -bz < cos_max:
            h = math.hypot(bx, by)
            hx, hy = (bx / h, by / h) if h > 0 else (1.0, 0.0)
            st, ct = math.sin(lim.max_tilt_rad), math.cos(lim.max_tilt_rad)
            bx, by, bz = st * hx, st * hy, -ct
            clipped.append("tilt")
        ux, uy, uz = float(jerk_ned_m_s3[0]), float(jerk_ned_m_s3[1]), float(jerk_ned_m_s3[2])
        wx = r00 * ux + r10 * uy + r20 * uz
        wy = r01 * ux + r11 * uy + r21 * uz
        wz = r02 * ux + r12 * uy + r22 * uz
        mu_dot = -wz
        om_x, om_y, om_z = wy / mu, -wx / mu, 0.0
        # The feed-forward's tilt: d(cos tilt)/dt = d(-(R r)_z)/dt = r20 om_y - r21 om_x. At the
        # limit it may only tilt the vehicle back up.
        if at_tilt_limit and r20 * om_y - r21 * om_x < 0:
            om_x = om_y = 0.0
            clipped.append("tilt_feedforward")
        k = cfg.attitude_gain_1_s
        if k > 0:
            # d/dt (R r) = R (omega x r): omega = k r x (R^T b_des) turns r toward b_des.
            cx = r00 * bx + r10 * by + r20 * bz
            cy = r01 * bx + r11 * by + r21 * bz
            om_x += k * cy
            om_y -= k * cx
        # Yaw: omega along r does not move the thrust; pick it so the heading holds.
        if yaw_ref_rad is not None and abs(r22) / max(math.hypot(r21, r22), 1e-300) < (
            MIN_COS_ROLL_FOR_YAW
        ):
            clipped.append("yaw_hold")  # rolled ~90 deg: no heading hold, no division by ~0
        elif yaw_ref_rad is not None:
            yaw = math.atan2(r10, r00)
            err = math.remainder(yaw_ref_rad - yaw, 2 * math.pi)
            yaw_rate = cfg.yaw_gain_1_s * err
            roll = math.atan2(r21, r22)
            pitch = -math.asin(max(-1.0, min(1.0, r20)))
            # ZYX kinematics: yaw_dot = (sin(roll) q + cos(roll) r_z) / cos(pitch).
            om_z = (yaw_rate * math.cos(pitch) - math.sin(roll) * om_y) / math.cos(roll)
        rates = [float(om_x), float(om_y), float(om_z)]
        bounds = lim.rate_bounds_rad_s
        for i in (0, 1, 2):
            if abs(rates[i]) > bounds[i]:
                rates[i] = math.copysign(bounds[i], rates[i])
                clipped.append(_RATE_CLIPS[i])
        thrust = cfg.hover_thrust * mu_cmd / STANDARD_GRAVITY_M_S2
        if thrust > lim.thrust_norm_max or thrust < lim.thrust_norm_min:
            thrust = min(lim.thrust_norm_max, max(lim.thrust_norm_min, thrust))
            clipped.append("thrust")
        for name in clipped:
            self.clip_counts[name] += 1
        return RateSetpoint(
            rates_frd_rad_s=(rates[0], rates[1], rates[2]),
            thrust_norm=thrust,
            mu_m_s2=mu_cmd,
            mu_dot_m_s3=mu_dot,
            clipped=tuple(clipped),
        )


def attitude_target(
    acc_ned_m_s2: Sequence[float],
    jerk_ned_m_s3: Sequence[float],
    yaw_rad: float,
    thrust_acc_ned_m_s2: Sequence[float],
    config: TransformConfig,
    clip_counts: dict[str, int] | None = None,
) -> RateSetpoint:
    """The attitude that puts the thrust along a* - g with the ZYX heading ``yaw_rad`` (PX4's
    ``ControlMath::bodyzToAttitude``: y_c = (-sin yaw, cos yaw, 0), x_b = y_c x z_b,
    y_b = z_b x x_b), the thrust
    from ``thrust_acc_ned_m_s2`` (evaluated ahead of the rotors' lag by the caller), and the
    feed-forward (15) at that attitude. The tilt limit and the thrust bounds clip as
    :class:`InputTransform` does, counted in ``clip_counts``."""
    lim = config.limits
    clipped: list[str] = []
    mu, (bx, by, bz) = _thrust_direction(acc_ned_m_s2)
    if -bz < math.cos(lim.max_tilt_rad):  # beyond the tilt limit: toward up, same heading
        h = math.hypot(bx, by)
        hx, hy = (bx / h, by / h) if h > 0 else (1.0, 0.0)
        st, ct = math.sin(lim.max_tilt_rad), math.cos(lim.max_tilt_rad)
        bx, by, bz = st * hx, st * hy, -ct
        clipped.append("tilt")
    zx, zy, zz = -bx, -by, -bz  # body z (down through the rotors) is against the thrust
    ycx, ycy = -math.sin(yaw_rad), math.cos(yaw_rad)  # y_c: the heading turned by 90 deg
    xx, xy, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx  # y_c x z_b
    n = math.sqrt(xx * xx + xy * xy + xz * xz)  # > 0: the tilt limit keeps z_b off horizontal
    xx, xy, xz = xx / n, xy / n, xz / n
    yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx  # z_b x x_b
    rot = ((xx, yx, zx), (xy, yy, zy), (xz, yz, zz))
    ux, uy, uz = (float(v) for v in jerk_ned_m_s3)
    wx, wy, wz = (rot[0][i] * ux + rot[1][i] * uy + rot[2][i] * uz for i in range(3))
    mu_cmd, _ = _thrust_direction(thrust_acc_ned_m_s2)
    thrust = config.hover_thrust * mu_cmd / STANDARD_GRAVITY_M_S2
    if not lim.thrust_norm_min <= thrust <= lim.thrust_norm_max:
        thrust = min(lim.thrust_norm_max, max(lim.thrust_norm_min, thrust))
        clipped.append("thrust")
    if clip_counts is not None:
        for name in clipped:
            clip_counts[name] += 1
    return RateSetpoint(
        rates_frd_rad_s=(wy / mu, -wx / mu, 0.0),
        thrust_norm=thrust,
        mu_m_s2=mu_cmd,
        mu_dot_m_s3=-wz,
        clipped=tuple(clipped),
        quat_wxyz=rot_to_quat(rot),
    )


def _thrust_direction(acc_ned_m_s2: Sequence[float]) -> tuple[float, tuple[float, float, float]]:
    """(13) in plain floats: mu = |a - g| and (a - g) / mu."""
    fx, fy = float(acc_ned_m_s2[0]), float(acc_ned_m_s2[1])
    fz = float(acc_ned_m_s2[2]) - STANDARD_GRAVITY_M_S2
    mu = math.sqrt(fx * fx + fy * fy + fz * fz)
    if not mu >= MIN_SPECIFIC_THRUST_M_S2:
        raise ValueError(
            f"planned acceleration {acc_ned_m_s2!r} needs (near) zero thrust: free fall"
        )
    return mu, (fx / mu, fy / mu, fz / mu)


def rot_to_quat(rot: Sequence[Sequence[float]]) -> tuple[float, float, float, float]:
    """The unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method: the
    largest of the four squares first, so no division by a small number)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = ((float(v) for v in r) for r in rot)
    tr = m00 + m11 + m22
    if tr > max(m00, m11, m22):
        w = 0.5 * math.sqrt(1.0 + tr)
        q = (w, (m21 - m12) / (4 * w), (m02 - m20) / (4 * w), (m10 - m01) / (4 * w))
    elif m00 >= m11 and m00 >= m22:
        x = 0.5 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / (4 * x), x, (m01 + m10) / (4 * x), (m02 + m20) / (4 * x))
    elif m11 >= m22:
        y = 0.5 * math.sqrt(1.0 - m00 + m11 - m22)
        q = ((m02 - m20) / (4 * y), (m01 + m10) / (4 * y), y, (m12 + m21) / (4 * y))
    else:
        z = 0.5 * math.sqrt(1.0 - m00 - m11 + m22)
        q = ((m10 - m01) / (4 * z), (m02 + m20) / (4 * z), (m12 + m21) / (4 * z), z)
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])
