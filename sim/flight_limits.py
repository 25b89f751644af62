"""The motion limits of each kind of flight, from PX4's multicopter position-control parameters.

* offboard: MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP / _DN, flown unsmoothed (PX4 feeds offboard
  trajectory setpoints straight to its position controller);
* the auto modes (Hold, Mission, Return, Orbit, reposition): MPC_XY_CRUISE (or the speed a
  DO_CHANGE_SPEED / DO_REPOSITION / mission item set), MPC_Z_V_AUTO_UP / _DN, smoothed with
  MPC_ACC_HOR, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX;
* take-off climbs at MPC_TKO_SPEED; landing descends at MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, at
  MPC_LAND_SPEED below MPC_LAND_ALT2 and in between linearly (PX4's landing speed profile).

Every kind is tilt-limited by MPC_TILTMAX_AIR. The horizontal speed never exceeds MPC_XY_VEL_MAX.
"""

from __future__ import annotations

import math

from sim.params import ParamStore
from sim.position_control import MotionLimits


def _limits(
    params: ParamStore, speed_xy: float, speed_up: float, speed_down: float, smooth: bool
) -> MotionLimits:
    return MotionLimits(
        speed_xy_m_s=speed_xy,
        speed_up_m_s=speed_up,
        speed_down_m_s=speed_down,
        tilt_rad=math.radians(params["MPC_TILTMAX_AIR"]),
        accel_xy_m_s2=params["MPC_ACC_HOR"],
        accel_up_m_s2=params["MPC_ACC_UP_MAX"],
        accel_down_m_s2=params["MPC_ACC_DOWN_MAX"],
        smooth=smooth,
    )


def offboard_limits(params: ParamStore) -> MotionLimits:
    xy, up, down = params["MPC_XY_VEL_MAX"], params["MPC_Z_VEL_MAX_UP"], params["MPC_Z_VEL_MAX_DN"]
    return _limits(params, xy, up, down, smooth=False)


def auto_limits(
    params: ParamStore, cruise_m_s: float | None = None, *, up_m_s: float | None = None
) -> MotionLimits:
    """The auto modes' limits; ``cruise_m_s`` overrides MPC_XY_CRUISE, ``up_m_s`` the climb."""
    cruise = params["MPC_XY_CRUISE"] if cruise_m_s is None else cruise_m_s
    xy = max(0.1, min(cruise, params["MPC_XY_VEL_MAX"]))
    up = params["MPC_Z_V_AUTO_UP"] if up_m_s is None else up_m_s
    return _limits(params, xy, up, params["MPC_Z_V_AUTO_DN"], smooth=True)


def takeoff_limits(params: ParamStore) -> MotionLimits:
    return auto_limits(params, up_m_s=params["MPC_TKO_SPEED"])


def landing_speed(params: ParamStore, height_m: float) -> float:
    """Descent speed (m/s, down positive) at ``height_m`` above the landing point."""
    fast = params["MPC_Z_V_AUTO_DN"]
    slow = params["MPC_LAND_SPEED"]
    alt1, alt2 = params["MPC_LAND_ALT1"], params["MPC_LAND_ALT2"]
    if height_m >= alt1:
        return fast
    if height_m <= alt2 or alt1 <= alt2:
        return slow
    return slow + (fast - slow) * (height_m - alt2) / (alt1 - alt2)
