"""Offboard setpoints as PX4's mavlink receiver reads them, validated into values the commander can
fly: SET_ATTITUDE_TARGET (rates or an attitude quaternion, with thrust) and
SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT (position, velocity, acceleration, yaw, yaw rate).

Pure functions of the message's fields and the vehicle's pose at receipt. A function returns a
setpoint, or a reason string (a counter name) for a message that must not be applied; the
STATUSTEXT PX4 sends for it is in :data:`PX4_TEXTS`.

SET_POSITION_TARGET_* (PX4's ``handle_message_set_position_target_local_ned`` and
``_global_int``): type_mask bit set = field ignored (1/2/4 position, 8/16/32 velocity, 64/128/256
acceleration, 512 force, 1024 yaw, 2048 yaw rate); a force setpoint is refused ("force not
supported"); a message with no position, velocity or acceleration is "invalid". Frames:

* LOCAL_NED (1): the vehicle's local frame (LOCAL_POSITION_NED's origin);
* LOCAL_OFFSET_NED (7): positions relative to the vehicle's position at receipt, NED axes;
* BODY_NED (8): positions as LOCAL_NED, velocities and accelerations in the heading frame
  (rotated by the current yaw, z still down) - MAVLink's definition;
* BODY_OFFSET_NED (9) and BODY_FRD (12): positions relative to the vehicle, and every vector, in
  the heading frame;
* GLOBAL_INT (5) and GLOBAL_RELATIVE_ALT_INT (6) for the global message: latitude and longitude
  (1e7 degrees) and the altitude AMSL or above home; the position counts only when all three are
  given, velocities and accelerations are NED.

In a body frame an ignored horizontal component is taken as zero before the rotation (as PX4
does), so north and east come out together. The result must also be a setpoint PX4's position
controller flies (``PositionControl::_inputValid``: every axis has something, north and east in
pairs); PX4 accepts such a message as proof of life and then flies a failsafe setpoint, the
simulator refuses it (``invalid_combination``, documented in sim/README.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from sim.position_control import NAN, TrajectorySetpoint
from sim.rotation import Quat, Vec3, heading_to_ned

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK)
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_IGNORE_THRUST = 64
ATT_IGNORE_ATTITUDE = 128
MAX_BODY_RATE_RAD_S = 20.0  # beyond any rate controller's limits: clamp, never pass further

# POSITION_TARGET_TYPEMASK bits
POS_IGNORE = (1, 2, 4)
VEL_IGNORE = (8, 16, 32)
ACC_IGNORE = (64, 128, 256)
FORCE_SET = 512
YAW_IGNORE = 1024
YAW_RATE_IGNORE = 2048

# MAV_FRAME
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_OFFSET_NED = 7
MAV_FRAME_BODY_NED = 8
MAV_FRAME_BODY_OFFSET_NED = 9
MAV_FRAME_BODY_FRD = 12
LOCAL_FRAMES = frozenset(
    {
        MAV_FRAME_LOCAL_NED,
        MAV_FRAME_LOCAL_OFFSET_NED,
        MAV_FRAME_BODY_NED,
        MAV_FRAME_BODY_OFFSET_NED,
        MAV_FRAME_BODY_FRD,
    }
)
_OFFSET_FRAMES = frozenset(
    {MAV_FRAME_LOCAL_OFFSET_NED, MAV_FRAME_BODY_OFFSET_NED, MAV_FRAME_BODY_FRD}
)
_HEADING_FRAMES = frozenset({MAV_FRAME_BODY_NED, MAV_FRAME_BODY_OFFSET_NED, MAV_FRAME_BODY_FRD})

#: Beyond these a setpoint is not a mistake of units but garbage: refused (``out_of_range``).
MAX_POSITION_M = 1.0e5
MAX_SPEED_M_S = 100.0
MAX_ACCEL_M_S2 = 100.0
MAX_YAW_RATE_RAD_S = 20.0

#: PX4's STATUSTEXT (mavlink_log_critical) for a refused position target, by reason.
PX4_TEXTS = {
    "unsupported_frame": "SET_POSITION_TARGET_LOCAL_NED coordinate frame {frame} unsupported",
    "unsupported_global_frame": "SET_POSITION_TARGET_GLOBAL_INT invalid coordinate frame {frame}",
    "force": "SET_POSITION_TARGET_LOCAL_NED force not supported",
    "no_setpoint": "SET_POSITION_TARGET_LOCAL_NED invalid",
}


@dataclass(frozen=True)
class AttitudeTarget:
    """A validated SET_ATTITUDE_TARGET: finite, thrust present, rates or a unit quaternion."""

    time_s: float
    type_mask: int
    quat_wxyz: Quat | None  # None: rates mode (bit 128)
    rates_frd_rad_s: Vec3
    thrust_norm: float
    yaw_rate_given: bool


@dataclass(frozen=True)
class PositionTarget:
    """A validated SET_POSITION_TARGET_*: the trajectory setpoint in world NED."""

    time_s: float
    type_mask: int
    frame: int
    trajectory: TrajectorySetpoint


OffboardSetpoint = AttitudeTarget | PositionTarget


@dataclass(frozen=True)
class Pose:
    """What resolving a relative frame needs: the vehicle's world NED position and yaw."""

    pos_ned_m: Vec3
    yaw_rad: float


def validate_attitude_target(
    time_s: float,
    type_mask: int,
    q: Sequence[float],
    rates: Sequence[float],
    thrust: float,
) -> AttitudeTarget | str:
    """Turn raw SET_ATTITUDE_TARGET fields into an :class:`AttitudeTarget`, or say why not.

    Returns a reason string (a counter name) for a message that must not be applied: ``no_thrust``
    (bit 64: since 2026 PX4 takes it as no proof of life), ``rates_incomplete`` (rates mode without
    both roll and pitch rate), ``nonfinite``, ``bad_quaternion``.
    """
    if type_mask & ATT_IGNORE_THRUST:
        return "no_thrust"
    r = _body_rates(type_mask, rates) if math.isfinite(thrust) else "nonfinite"
    if isinstance(r, str):
        return r
    thrust_norm = max(0.0, min(1.0, float(thrust)))
    yaw_given = not (type_mask & ATT_IGNORE_YAW_RATE)
    if type_mask & ATT_IGNORE_ATTITUDE:  # rates mode
        if type_mask & (ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE):
            return "rates_incomplete"
        return AttitudeTarget(time_s, type_mask, None, r, thrust_norm, yaw_given)
    quat = _unit_quaternion(q)
    if isinstance(quat, str):
        return quat
    return AttitudeTarget(time_s, type_mask, quat, r, thrust_norm, yaw_given)


def _body_rates(type_mask: int, rates: Sequence[float]) -> Vec3 | str:
    """The given body rates, clamped (ignored ones 0), or ``nonfinite``."""
    r = [0.0, 0.0, 0.0]
    for i, bit in enumerate((ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE)):
        if not (type_mask & bit):
            v = float(rates[i])
            if not math.isfinite(v):
                return "nonfinite"
            r[i] = max(-MAX_BODY_RATE_RAD_S, min(MAX_BODY_RATE_RAD_S, v))
    return r[0], r[1], r[2]


def _unit_quaternion(q: Sequence[float]) -> Quat | str:
    """``q`` normalised, or why not: ``nonfinite``, ``bad_quaternion`` (norm far from 1)."""
    qq = [float(x) for x in q]
    if not all(math.isfinite(x) for x in qq):
        return "nonfinite"
    norm = math.sqrt(sum(x * x for x in qq))
    if not 0.5 < norm < 1.5:
        return "bad_quaternion"
    return qq[0] / norm, qq[1] / norm, qq[2] / norm, qq[3] / norm


def _used(values: Sequence[float], bits: Sequence[int], type_mask: int) -> list[float] | None:
    """The components the mask keeps (NaN where ignored), None when every one is ignored."""
    out = [NAN if type_mask & bit else float(v) for v, bit in zip(values, bits, strict=True)]
    return None if all(type_mask & bit for bit in bits) else out


def _bad(v: list[float] | None, limit: float) -> str | None:
    if v is None:
        return None
    for x in v:
        if math.isinf(x):
            return "nonfinite"
        if abs(x) > limit:  # False for NaN
            return "out_of_range"
    return None


def _rotated(v: list[float] | None, yaw: float) -> list[float] | None:
    """A heading-frame vector in NED; ignored horizontal components count as zero."""
    if v is None:
        return None
    if math.isnan(v[0]) and math.isnan(v[1]):
        return v
    n, e, _ = heading_to_ned(yaw, (_zero_if_nan(v[0]), _zero_if_nan(v[1]), 0.0))
    return [n, e, v[2]]


def _zero_if_nan(x: float) -> float:
    return 0.0 if math.isnan(x) else x


def _vec(v: list[float] | None) -> Vec3:
    return (NAN, NAN, NAN) if v is None else (v[0], v[1], v[2])


def _problem(
    type_mask: int,
    pos: list[float] | None,
    vel: list[float] | None,
    acc: list[float] | None,
    yaw: float,
    rate: float,
) -> str | None:
    """Why these fields are no setpoint, or None."""
    for v, limit in ((pos, MAX_POSITION_M), (vel, MAX_SPEED_M_S), (acc, MAX_ACCEL_M_S2)):
        bad = _bad(v, limit)
        if bad is not None:
            return bad
    if pos is None and vel is None and acc is None:
        return "no_setpoint"
    if acc is not None and type_mask & FORCE_SET:
        return "force"
    if math.isinf(yaw) or math.isinf(rate):
        return "nonfinite"
    return "out_of_range" if abs(rate) > MAX_YAW_RATE_RAD_S else None  # False for NaN


def _finish(
    time_s: float,
    type_mask: int,
    frame: int,
    pos: list[float] | None,
    vel: list[float] | None,
    acc: list[float] | None,
    yaw_yawrate: tuple[float, float],
) -> PositionTarget | str:
    yaw = NAN if type_mask & YAW_IGNORE else float(yaw_yawrate[0])
    rate = NAN if type_mask & YAW_RATE_IGNORE else float(yaw_yawrate[1])
    problem = _problem(type_mask, pos, vel, acc, yaw, rate)
    if problem is not None:
        return problem
    traj = TrajectorySetpoint(_vec(pos), _vec(vel), _vec(acc), yaw, rate)
    if traj.problem() is not None:
        return "invalid_combination"
    return PositionTarget(time_s, type_mask, frame, traj)


def position_target_local(
    time_s: float,
    frame: int,
    type_mask: int,
    fields: Sequence[float],
    *,
    origin_ned_m: Vec3,
    pose: Pose,
) -> PositionTarget | str:
    """SET_POSITION_TARGET_LOCAL_NED: ``fields`` = (x, y, z, vx, vy, vz, afx, afy, afz, yaw,
    yaw_rate) as on the wire; ``origin_ned_m`` is the local frame's origin in world NED."""
    if frame not in LOCAL_FRAMES:
        return "unsupported_frame"
    pos = _used(fields[0:3], POS_IGNORE, type_mask)
    vel = _used(fields[3:6], VEL_IGNORE, type_mask)
    acc = _used(fields[6:9], ACC_IGNORE, type_mask)
    for v in (pos, vel, acc):
        if _bad(v, math.inf) is not None:
            return "nonfinite"
    if frame in _HEADING_FRAMES:
        vel = _rotated(vel, pose.yaw_rad)
        acc = _rotated(acc, pose.yaw_rad)
    if pos is not None:
        if frame in _OFFSET_FRAMES:
            if frame != MAV_FRAME_LOCAL_OFFSET_NED:
                pos = _rotated(pos, pose.yaw_rad)
            base = pose.pos_ned_m
        else:
            base = origin_ned_m
        assert pos is not None
        pos = [p + b for p, b in zip(pos, base, strict=True)]
    return _finish(time_s, type_mask, frame, pos, vel, acc, (fields[9], fields[10]))


def position_target_global(
    time_s: float,
    frame: int,
    type_mask: int,
    lat_lon_e7: tuple[int, int],
    fields: Sequence[float],
    *,
    to_ned: Callable[[int, int, float], Vec3],
    home_alt_amsl_m: float,
) -> PositionTarget | str:
    """SET_POSITION_TARGET_GLOBAL_INT: ``fields`` = (alt, vx, vy, vz, afx, afy, afz, yaw,
    yaw_rate); ``to_ned(lat_e7, lon_e7, alt_amsl_m)`` gives world NED."""
    if frame not in (MAV_FRAME_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return "unsupported_global_frame"
    pos: list[float] | None = None
    if not type_mask & (POS_IGNORE[0] | POS_IGNORE[1] | POS_IGNORE[2]):
        alt = float(fields[0])
        if not math.isfinite(alt):
            return "nonfinite"
        if frame == MAV_FRAME_GLOBAL_RELATIVE_ALT_INT:
            alt += home_alt_amsl_m
        pos = list(to_ned(lat_lon_e7[0], lat_lon_e7[1], alt))
    vel = _used(fields[1:4], VEL_IGNORE, type_mask)
    acc = _used(fields[4:7], ACC_IGNORE, type_mask)
    return _finish(time_s, type_mask, frame, pos, vel, acc, (fields[7], fields[8]))
