"""SET_POSITION_TARGET_* as PX4 reads them: every type_mask combination PX4's position controller
can fly, each frame's meaning, and the refusals (force, nothing given, broken pairs, non-finite,
out of range, unsupported frames). Pure functions: no vehicle, no socket."""

from __future__ import annotations

import itertools
import math

import pytest

from sim.position_control import TrajectorySetpoint
from sim.setpoints import (
    FORCE_SET,
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_BODY_NED,
    MAV_FRAME_BODY_OFFSET_NED,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    MAV_FRAME_LOCAL_NED,
    MAV_FRAME_LOCAL_OFFSET_NED,
    Pose,
    PositionTarget,
    position_target_global,
    position_target_local,
)

NAN = math.nan
POSE = Pose((10.0, 20.0, -5.0), math.pi / 2)  # facing east
ORIGIN = (1.0, 2.0, 0.0)
FIELDS = (1.0, 2.0, -3.0, 0.5, -0.5, 0.25, 0.1, 0.2, 0.3, 0.7, 0.1)
POS, VEL, ACC, YAW, YAW_RATE = 0b111, 0b111000, 0b111000000, 1024, 2048
# what MAVSDK's Offboard sends (offboard_impl.cpp)
MAVSDK_MASKS = {
    "set_position_ned": VEL | ACC | YAW_RATE,
    "set_velocity_ned": POS | ACC | YAW_RATE,
    "set_velocity_body": POS | ACC | YAW,
    "set_acceleration_ned": POS | VEL | YAW | YAW_RATE,
    "set_position_velocity_ned": ACC | YAW_RATE,
    "set_position_velocity_acceleration_ned": YAW_RATE,
}


def _local(frame: int, mask: int, fields: tuple[float, ...] = FIELDS) -> PositionTarget | str:
    return position_target_local(0.0, frame, mask, fields, origin_ned_m=ORIGIN, pose=POSE)


def _ok(sp: PositionTarget | str) -> TrajectorySetpoint:
    assert isinstance(sp, PositionTarget), sp
    return sp.trajectory


@pytest.mark.parametrize("name", sorted(MAVSDK_MASKS))
def test_every_mavsdk_offboard_setpoint_is_accepted(name: str) -> None:
    frame = MAV_FRAME_BODY_NED if name == "set_velocity_body" else MAV_FRAME_LOCAL_NED
    t = _ok(_local(frame, MAVSDK_MASKS[name]))
    assert t.problem() is None


def test_every_mask_of_whole_vectors_is_flown_or_refused_by_px4s_rules() -> None:
    """Each of position, velocity, acceleration whole or absent, yaw and yaw rate in or out:
    accepted exactly when something is given; the given vectors come through, the others NaN."""
    for p, v, a, y, r in itertools.product((0, POS), (0, VEL), (0, ACC), (0, YAW), (0, YAW_RATE)):
        mask = p | v | a | y | r
        sp = _local(MAV_FRAME_LOCAL_NED, mask)
        if p and v and a:
            assert sp == "no_setpoint"
            continue
        t = _ok(sp)
        assert all(math.isnan(x) for x in t.pos_ned_m) == bool(p)
        assert all(math.isnan(x) for x in t.vel_ned_m_s) == bool(v)
        assert all(math.isnan(x) for x in t.accel_ned_m_s2) == bool(a)
        assert math.isnan(t.yaw_rad) == bool(y) and math.isnan(t.yaw_rate_rad_s) == bool(r)
        if not p:
            assert t.pos_ned_m == (FIELDS[0] + ORIGIN[0], FIELDS[1] + ORIGIN[1], FIELDS[2])


def test_mixed_axes_position_horizontal_velocity_vertical() -> None:
    """Per axis (PX4's PositionControl): hold north/east, climb at a rate."""
    mask = 0b100 | 0b011000 | ACC | YAW | YAW_RATE  # x, y position; vz
    t = _ok(_local(MAV_FRAME_LOCAL_NED, mask))
    assert t.pos_ned_m[:2] == (2.0, 4.0) and math.isnan(t.pos_ned_m[2])
    assert math.isnan(t.vel_ned_m_s[0]) and t.vel_ned_m_s[2] == 0.25


def test_refusals() -> None:
    assert _local(MAV_FRAME_LOCAL_NED, POS | VEL | FORCE_SET) == "force"  # acceleration as force
    assert _local(MAV_FRAME_LOCAL_NED, POS | VEL | ACC | YAW) == "no_setpoint"
    assert _local(MAV_FRAME_LOCAL_NED, 0b110 | VEL | ACC) == "invalid_combination"  # x alone
    assert _local(MAV_FRAME_LOCAL_NED, 0b011 | VEL | ACC) == "invalid_combination"  # no down
    assert _local(0, VEL | ACC) == "unsupported_frame"  # a global frame in the local message
    assert _local(MAV_FRAME_LOCAL_NED, VEL | ACC, (math.inf, *FIELDS[1:])) == "nonfinite"
    assert _local(MAV_FRAME_LOCAL_NED, VEL | ACC, (NAN, *FIELDS[1:])) == "invalid_combination"
    assert _local(MAV_FRAME_LOCAL_NED, POS | ACC, (*FIELDS[:3], 1e3, *FIELDS[4:])) == (
        "out_of_range"
    )
    assert _local(MAV_FRAME_LOCAL_NED, VEL | ACC, (*FIELDS[:9], math.inf, 0.0)) == "nonfinite"
    # an ignored field may hold anything
    t = _ok(_local(MAV_FRAME_LOCAL_NED, VEL | ACC | YAW | YAW_RATE, (*FIELDS[:3], *[NAN] * 8)))
    assert t.pos_ned_m == (2.0, 4.0, -3.0)


def test_frames() -> None:
    c, s = math.cos(POSE.yaw_rad), math.sin(POSE.yaw_rad)
    x, y, z = FIELDS[:3]
    vx, vy, vz = FIELDS[3:6]
    # LOCAL_OFFSET_NED: relative to the vehicle, NED axes; velocity NED
    t = _ok(_local(MAV_FRAME_LOCAL_OFFSET_NED, ACC))
    assert t.pos_ned_m == pytest.approx((10.0 + x, 20.0 + y, -5.0 + z))
    assert t.vel_ned_m_s == (vx, vy, vz)
    # BODY_NED: position as LOCAL_NED, vectors turned by the heading
    t = _ok(_local(MAV_FRAME_BODY_NED, ACC))
    assert t.pos_ned_m == pytest.approx((ORIGIN[0] + x, ORIGIN[1] + y, z))
    assert t.vel_ned_m_s == pytest.approx((c * vx - s * vy, s * vx + c * vy, vz))
    # BODY_OFFSET_NED and BODY_FRD: everything relative to the vehicle and its heading
    for frame in (MAV_FRAME_BODY_OFFSET_NED, MAV_FRAME_BODY_FRD):
        t = _ok(_local(frame, VEL))
        assert t.pos_ned_m == pytest.approx((10.0 + c * x - s * y, 20.0 + s * x + c * y, -5.0 + z))
        a = FIELDS[6:9]
        assert t.accel_ned_m_s2 == pytest.approx((c * a[0] - s * a[1], s * a[0] + c * a[1], a[2]))
    # forward only in the body frame: the ignored right component counts as zero
    t = _ok(_local(MAV_FRAME_BODY_NED, POS | 0b010000 | ACC))
    assert t.vel_ned_m_s == pytest.approx((0.0, vx, vz))  # forward = east


def test_global_frames() -> None:
    def to_ned(lat_e7: int, lon_e7: int, alt: float) -> tuple[float, float, float]:
        return lat_e7 * 1e-5, lon_e7 * 1e-5, 500.0 - alt  # a stand-in projection

    fields = (12.0, *FIELDS[3:])
    t = position_target_global(
        0.0, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, VEL | ACC, (100, 200), fields,
        to_ned=to_ned, home_alt_amsl_m=488.0,
    )  # fmt: skip
    assert _ok(t).pos_ned_m == pytest.approx((1e-3, 2e-3, 500.0 - 500.0))
    t = position_target_global(
        0.0, MAV_FRAME_GLOBAL_INT, VEL | ACC, (100, 200), fields,
        to_ned=to_ned, home_alt_amsl_m=488.0,
    )  # fmt: skip
    assert _ok(t).pos_ned_m[2] == pytest.approx(500.0 - 12.0)
    # position counts only as a whole; velocity alone is fine
    t = position_target_global(
        0.0, MAV_FRAME_GLOBAL_INT, 0b001 | ACC, (100, 200), fields,
        to_ned=to_ned, home_alt_amsl_m=488.0,
    )  # fmt: skip
    assert math.isnan(_ok(t).pos_ned_m[0]) and _ok(t).vel_ned_m_s == FIELDS[3:6]
    assert (
        position_target_global(
            0.0,
            MAV_FRAME_LOCAL_NED,
            VEL | ACC,
            (0, 0),
            fields,
            to_ned=to_ned,
            home_alt_amsl_m=0.0,
        )  # fmt: skip
        == "unsupported_global_frame"
    )
