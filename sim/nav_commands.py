"""The navigation commands, as PX4's commander and navigator answer them: NAV_TAKEOFF, NAV_LAND,
NAV_RETURN_TO_LAUNCH, DO_REPOSITION, DO_CHANGE_SPEED, DO_ORBIT, MISSION_START and
DO_SET_MISSION_CURRENT.

Command parameters arrive as COMMAND_LONG's seven floats (COMMAND_INT's x and y already divided
by 1e7, as PX4's receiver does); NaN means "not given". Latitude, longitude and altitude name a
position; the altitude is AMSL whatever COMMAND_INT's frame says, because PX4's receiver copies z
into param 7 without reading the frame. MAVSDK's do_orbit sends an AMSL altitude in a relative
frame: read as relative, home's altitude was added twice and the vehicle climbed at 3 m/s (181 m
a minute into the orbit). A position that is not given is the vehicle's own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from sim.actuator import StateView
from sim.modes import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_ORBIT,
    MAV_CMD_DO_REPOSITION,
    MAV_CMD_MISSION_START,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_INFO,
    CommandOutcome,
    Mode,
)
from sim.navigator import ORBIT_DEFAULT_SPEED_M_S, ORBIT_MAX_RADIUS_M, ORBIT_MIN_RADIUS_M, Orbit
from sim.rotation import Vec3

if TYPE_CHECKING:
    from sim.commander import Commander

MAV_CMD_DO_SET_MISSION_CURRENT = 224
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1
SPEED_NO_CHANGE = -1.0  # DO_CHANGE_SPEED param2
SPEED_DEFAULT = -2.0
ORBIT_DEFAULT_RADIUS_M = 10.0  # used when DO_ORBIT gives none (PX4: the vehicle's default)
ORBIT_YAW_FRONT_TO_CENTER = 0  # ORBIT_YAW_BEHAVIOUR


def _given(x: float) -> bool:
    return math.isfinite(x)


def _target(c: Commander, p: Sequence[float], state: StateView, frame: int | None) -> Vec3:
    """The position of params 5, 6, 7 in world NED; what is not given is the vehicle's own."""
    here = state.pos_ned_m
    lat, lon, alt = p[4], p[5], p[6]
    if _given(lat) and _given(lon) and abs(lat) <= 90.0 and abs(lon) <= 180.0:
        n, e, _ = c.geo.to_ned(lat, lon, 0.0)
    else:
        n, e = here[0], here[1]
    down = c.geo.alt_amsl_m - alt if _given(alt) else here[2]  # AMSL: the frame is not read
    return n, e, down


def _outcome(result: int, reason: str = "") -> CommandOutcome:
    return CommandOutcome(result, reason)


def handle_nav_command(
    c: Commander,
    command: int,
    p: Sequence[float],
    now_s: float,
    state: StateView,
    frame: int | None,
) -> CommandOutcome | None:
    """The outcome of a navigation command, or None for a command that is not one."""
    if command == MAV_CMD_NAV_TAKEOFF:
        c.navigator.set_takeoff_altitude(float(p[6]) if _given(p[6]) else None)
        return c.user_mode_change(Mode.TAKEOFF, now_s, state)
    if command in (MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH):
        # Land and Return are always accepted (no requirement can fail); PX4's commander says
        # so before its navigator starts the mode and says how
        if command == MAV_CMD_NAV_LAND:
            c.say(MAV_SEVERITY_INFO, "Landing at current position")
            return c.user_mode_change(Mode.LAND, now_s, state)
        c.say(MAV_SEVERITY_INFO, "Returning to launch")
        return c.user_mode_change(Mode.RETURN, now_s, state)
    handler = _HANDLERS.get(command)
    return None if handler is None else handler(c, p, now_s, state, frame)


def _reposition(
    c: Commander, p: Sequence[float], now_s: float, state: StateView, frame: int | None
) -> CommandOutcome:
    """PX4: only "change mode" in param 2 is supported; the navigator flies there in Hold
    (armed only: disarmed, the mode changes and nothing flies)."""
    flags = int(p[1]) if _given(p[1]) else 0
    if flags != MAV_DO_REPOSITION_FLAGS_CHANGE_MODE:
        return _outcome(MAV_RESULT_UNSUPPORTED, f"DO_REPOSITION flags {flags} unsupported")
    if c.armed:
        speed = float(p[0]) if _given(p[0]) and p[0] > 0.0 else None
        yaw = float(p[3]) if _given(p[3]) else math.nan
        c.navigator.reposition(_target(c, p, state, frame), yaw, speed)
    return c.user_mode_change(Mode.HOLD, now_s, state)


def _change_speed(
    c: Commander, p: Sequence[float], now_s: float, state: StateView, frame: int | None
) -> CommandOutcome:
    speed = p[1]
    if not _given(speed):
        return _outcome(MAV_RESULT_DENIED, "speed not given")
    if speed == SPEED_DEFAULT:
        c.navigator.cruise_m_s = c.navigator.mission.cruise_m_s = None
    elif speed > 0.0:
        c.navigator.cruise_m_s = c.navigator.mission.cruise_m_s = float(speed)
    elif speed != SPEED_NO_CHANGE:
        return _outcome(MAV_RESULT_DENIED, f"speed {speed} is neither > 0, -1 nor -2")
    return _outcome(MAV_RESULT_ACCEPTED)


def _orbit(
    c: Commander, p: Sequence[float], now_s: float, state: StateView, frame: int | None
) -> CommandOutcome:
    if not c.armed or state.landed:
        c.reject_mode_text(Mode.ORBIT.label)
        return _outcome(MAV_RESULT_TEMPORARILY_REJECTED, "orbit needs a flying vehicle")
    radius = float(p[0]) if _given(p[0]) and p[0] != 0.0 else ORBIT_DEFAULT_RADIUS_M
    if not ORBIT_MIN_RADIUS_M <= abs(radius) <= ORBIT_MAX_RADIUS_M:
        return _outcome(MAV_RESULT_DENIED, f"orbit radius {radius} m out of range")
    speed = float(p[1]) if _given(p[1]) and p[1] > 0.0 else ORBIT_DEFAULT_SPEED_M_S
    face = not _given(p[2]) or int(p[2]) == ORBIT_YAW_FRONT_TO_CENTER
    c.navigator.orbit(Orbit(_target(c, p, state, frame), radius, speed, face))
    return c.user_mode_change(Mode.ORBIT, now_s, state)


def _mission_start(
    c: Commander, p: Sequence[float], now_s: float, state: StateView, frame: int | None
) -> CommandOutcome:
    """PX4: a valid mission and first item, then Mission mode, arming if needed."""
    items = c.mission.mission
    first = p[0]
    if not items or not (_given(first) and -1 <= first < len(items)):
        return _outcome(MAV_RESULT_TEMPORARILY_REJECTED, "no mission or first item out of range")
    if first >= 0:
        c.mission.set_current(int(first))
    outcome = c.user_mode_change(Mode.MISSION, now_s, state)
    if outcome.result != MAV_RESULT_ACCEPTED:
        return outcome
    if not c.armed:
        return c.handle_command(400, (1.0, 0.0, *(math.nan,) * 5), now_s, state)
    return outcome


def _set_mission_current(
    c: Commander, p: Sequence[float], now_s: float, state: StateView, frame: int | None
) -> CommandOutcome:
    seq = p[0]
    if not (_given(seq) and c.mission.set_current(int(seq))):
        return _outcome(MAV_RESULT_DENIED, f"mission item {seq} does not exist")
    return _outcome(MAV_RESULT_ACCEPTED)


_HANDLERS = {
    MAV_CMD_DO_REPOSITION: _reposition,
    MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    MAV_CMD_DO_ORBIT: _orbit,
    MAV_CMD_MISSION_START: _mission_start,
    MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
}
