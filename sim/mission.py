"""Missions as PX4 stores them: items of the mission protocol (the fields of MISSION_ITEM_INT),
checked on upload the way PX4's mission manager checks them, kept per mission type.

:class:`MissionStore` holds the mission, the geofence and the rally points (types 0, 1, 2); the
navigator flies the mission and only reads the other two (the simulator enforces no fence and uses
no rally point: both lists are kept and served back, nothing more). Every change bumps
:attr:`MissionStore.generation`, so that a flying navigator notices a new mission.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sim.modes import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
)

# MAV_MISSION_TYPE
MAV_MISSION_TYPE_MISSION = 0
MAV_MISSION_TYPE_FENCE = 1
MAV_MISSION_TYPE_RALLY = 2
MAV_MISSION_TYPE_ALL = 255
MISSION_TYPES = (MAV_MISSION_TYPE_MISSION, MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_RALLY)

# MAV_MISSION_RESULT
MAV_MISSION_ACCEPTED = 0
MAV_MISSION_ERROR = 1
MAV_MISSION_UNSUPPORTED_FRAME = 2
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_NO_SPACE = 4
MAV_MISSION_INVALID = 5
MAV_MISSION_INVALID_PARAM1 = 6
MAV_MISSION_INVALID_SEQUENCE = 13
MAV_MISSION_DENIED = 14
MAV_MISSION_OPERATION_CANCELLED = 15

# MAV_FRAME values a mission item may use in PX4
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_LOCAL_ENU = 4
GLOBAL_FRAMES = frozenset(
    {
        MAV_FRAME_GLOBAL,
        MAV_FRAME_GLOBAL_RELATIVE_ALT,
        MAV_FRAME_GLOBAL_INT,
        MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
RELATIVE_ALT_FRAMES = frozenset({MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})

#: PX4's dataman holds this many mission items (DM_KEY_WAYPOINTS_OFFBOARD's size).
MAX_MISSION_ITEMS = 500
MAX_FENCE_ITEMS = 64
MAX_RALLY_ITEMS = 8
MAX_ITEMS = {
    MAV_MISSION_TYPE_MISSION: MAX_MISSION_ITEMS,
    MAV_MISSION_TYPE_FENCE: MAX_FENCE_ITEMS,
    MAV_MISSION_TYPE_RALLY: MAX_RALLY_ITEMS,
}

#: Navigation commands the navigator flies.
NAV_COMMANDS = frozenset(
    {
        MAV_CMD_NAV_WAYPOINT,
        MAV_CMD_NAV_LOITER_UNLIM,
        MAV_CMD_NAV_LOITER_TIME,
        MAV_CMD_NAV_RETURN_TO_LAUNCH,
        MAV_CMD_NAV_LAND,
        MAV_CMD_NAV_TAKEOFF,
    }
)
#: Commands that act at once in a mission: change speed; and those PX4 accepts for payloads the
#: simulator does not have (NAV_DELAY 93, CONDITION_DELAY 112, DO_JUMP 177, DO_SET_SERVO 183,
#: DO_MOUNT_CONTROL 205, DO_SET_CAM_TRIGG_DIST 206, DO_SET_ROI_* 195-198, DO_GIMBAL_MANAGER_*
#: 1000/1001, IMAGE_START/STOP 2000/2001, VIDEO_START/STOP 2500/2501, SET_CAMERA_MODE 530), which
#: it takes as done.
DO_COMMANDS = frozenset(
    {MAV_CMD_DO_CHANGE_SPEED, 93, 112, 177, 183, 195, 196, 197, 198, 205, 206, 530, 1000, 1001}
    | {2000, 2001, 2500, 2501}
)
#: Geofence and rally items PX4 stores (NAV_FENCE_* 5000-5004, NAV_RALLY_POINT 5100).
FENCE_COMMANDS = frozenset({5000, 5001, 5002, 5003, 5004})
RALLY_COMMANDS = frozenset({5100})


@dataclass(frozen=True)
class MissionItem:
    """One item, as MISSION_ITEM_INT carries it (x, y: latitude and longitude in 1e7 degrees in
    every global frame)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MAV_MISSION_TYPE_MISSION

    @property
    def lat_lon_e7(self) -> tuple[int, int]:
        return self.x, self.y

    @property
    def has_position(self) -> bool:
        """A navigation item with a usable position (PX4 reads lat/lon 0/0 as none for land)."""
        return self.frame in GLOBAL_FRAMES and (self.x != 0 or self.y != 0)


def from_float_item(
    seq: int,
    frame: int,
    command: int,
    current: int,
    autocontinue: int,
    params: tuple[float, float, float, float],
    xyz: tuple[float, float, float],
    mission_type: int,
) -> MissionItem:
    """A MISSION_ITEM (float x/y in degrees) as a :class:`MissionItem` (1e7 degree integers)."""
    x, y, z = xyz
    ok = frame in GLOBAL_FRAMES and math.isfinite(x) and math.isfinite(y)
    xi, yi = (round(x * 1e7), round(y * 1e7)) if ok else (0, 0)
    return MissionItem(seq, frame, command, current, autocontinue, *params, xi, yi, z, mission_type)


def check_item(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED, or the MAV_MISSION_RESULT PX4's mission manager answers for it
    (``parse_mavlink_mission_item``): local frames UNSUPPORTED_FRAME, another unknown frame
    ERROR, an unknown command UNSUPPORTED, a non-finite altitude INVALID, a negative loiter time
    INVALID_PARAM1; geofence and rally lists take only their own item kinds."""
    t = item.mission_type
    if t in (MAV_MISSION_TYPE_FENCE, MAV_MISSION_TYPE_RALLY):
        kinds = FENCE_COMMANDS if t == MAV_MISSION_TYPE_FENCE else RALLY_COMMANDS
        return MAV_MISSION_ACCEPTED if item.command in kinds else MAV_MISSION_UNSUPPORTED
    nav = item.command in NAV_COMMANDS
    rules = (
        (item.frame in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_ENU), MAV_MISSION_UNSUPPORTED_FRAME),
        (item.frame not in GLOBAL_FRAMES and item.frame != MAV_FRAME_MISSION, MAV_MISSION_ERROR),
        (not nav and item.command not in DO_COMMANDS, MAV_MISSION_UNSUPPORTED),
        (nav and item.frame in GLOBAL_FRAMES and not math.isfinite(item.z), MAV_MISSION_INVALID),
        (
            item.command == MAV_CMD_NAV_LOITER_TIME and not item.param1 >= 0.0,
            MAV_MISSION_INVALID_PARAM1,
        ),
    )
    return next((result for broken, result in rules if broken), MAV_MISSION_ACCEPTED)


@dataclass
class MissionStore:
    """The stored lists by mission type, and the mission's current item (``current_seq``)."""

    lists: dict[int, tuple[MissionItem, ...]] = field(
        default_factory=lambda: {t: () for t in MISSION_TYPES}
    )
    current_seq: int = 0
    generation: int = 0

    @property
    def mission(self) -> tuple[MissionItem, ...]:
        return self.lists[MAV_MISSION_TYPE_MISSION]

    def items(self, mission_type: int) -> tuple[MissionItem, ...]:
        return self.lists.get(mission_type, ())

    def replace(self, mission_type: int, items: tuple[MissionItem, ...]) -> None:
        self.lists[mission_type] = items
        if mission_type == MAV_MISSION_TYPE_MISSION:
            self.current_seq = 0
        self.generation += 1

    def replace_range(self, mission_type: int, start: int, items: tuple[MissionItem, ...]) -> None:
        """A partial upload: items ``start ..`` replaced (the list keeps its length)."""
        old = list(self.lists[mission_type])
        old[start : start + len(items)] = items
        self.lists[mission_type] = tuple(old)
        self.generation += 1

    def clear(self, mission_type: int) -> None:
        types = MISSION_TYPES if mission_type == MAV_MISSION_TYPE_ALL else (mission_type,)
        for t in types:
            if t in self.lists:
                self.replace(t, ())

    def set_current(self, seq: int) -> bool:
        if not 0 <= seq < len(self.mission):
            return False
        self.current_seq = seq
        self.generation += 1
        return True
