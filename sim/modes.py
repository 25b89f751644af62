"""PX4's flight modes as they show on the wire, the MAVLink numbers the commander speaks, and the
values it answers with (:class:`CommandOutcome`, :class:`StatusText`).

``custom_mode = main << 16 | sub << 24`` (PX4's ``px4_custom_mode`` union). ``base_mode`` carries
CUSTOM_MODE_ENABLED always, SAFETY_ARMED while armed, and the flags PX4's mavlink module sets per
navigation state (``get_mavlink_mode_and_state`` in mavlink_main.cpp / mavlink_messages.cpp):
MANUAL on a multicopter MANUAL_INPUT | STABILIZE, POSCTL (and Orbit) MANUAL_INPUT | STABILIZE |
GUIDED, every AUTO mode and OFFBOARD AUTO | STABILIZE | GUIDED.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

# MAV_RESULT (common.xml)
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

# MAV_CMD (common.xml) the commander and navigator act on
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_NAV_LOITER_TIME = 19
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_ORBIT = 34
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_REPOSITION = 192
MAV_CMD_MISSION_START = 300
MAV_CMD_COMPONENT_ARM_DISARM = 400
ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force (PX4: disarm in the air)

# MAV_SEVERITY
MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6

# MAV_STATE
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

# MAV_LANDED_STATE
MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4

# MAV_MODE_FLAG
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_AUTO_ENABLED = 4
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

_MANUAL_FLAGS = (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | MAV_MODE_FLAG_STABILIZE_ENABLED
)
_POSCTL_FLAGS = _MANUAL_FLAGS | MAV_MODE_FLAG_GUIDED_ENABLED
_AUTO_FLAGS = (
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    | MAV_MODE_FLAG_AUTO_ENABLED
    | MAV_MODE_FLAG_GUIDED_ENABLED
    | MAV_MODE_FLAG_STABILIZE_ENABLED
)

# PX4_CUSTOM_MAIN_MODE / PX4_CUSTOM_SUB_MODE_AUTO (px4_custom_mode.h)
PX4_MAIN_AUTO = 4
PX4_MAIN_POSCTL = 3


class Mode(Enum):
    """PX4 flight modes: (main mode, sub mode, display name, base_mode flags without armed)."""

    MANUAL = (1, 0, "Manual", _MANUAL_FLAGS)
    POSCTL = (3, 0, "Position", _POSCTL_FLAGS)
    ORBIT = (3, 1, "Orbit", _POSCTL_FLAGS)
    MISSION = (4, 4, "Mission", _AUTO_FLAGS)
    HOLD = (4, 3, "Hold", _AUTO_FLAGS)
    TAKEOFF = (4, 2, "Takeoff", _AUTO_FLAGS)
    LAND = (4, 6, "Land", _AUTO_FLAGS)
    RETURN = (4, 5, "Return", _AUTO_FLAGS)
    OFFBOARD = (6, 0, "Offboard", _AUTO_FLAGS)

    def __init__(self, main: int, sub: int, label: str, base_flags: int) -> None:
        self.main = main
        self.sub = sub
        self.label = label
        self.base_flags = base_flags

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @property
    def prevents_arming(self) -> bool:
        """PX4's ``mode_req_prevent_arming``: Land and Return (like Descend and Termination)."""
        return self in (Mode.LAND, Mode.RETURN)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Mode | None:
        """The mode DO_SET_MODE selects: PX4 reads the sub mode only in AUTO (Orbit is entered
        by DO_ORBIT, never by a mode change)."""
        for m in cls:
            if m is Mode.ORBIT:
                continue
            if m.main == main and (m.sub == sub or main != PX4_MAIN_AUTO):
                return m
        return None


#: Modes in which the vehicle holds its position when nothing else is asked of it (the simulator
#: has no sticks for Position and Manual).
HOLD_LIKE = (Mode.HOLD, Mode.POSCTL, Mode.MANUAL)

# PX4's navigation-state names (mode_util::nav_state_names), as printRejectMode words them
PX4_MODE_NAMES = {
    (2, 0): "Altitude",
    (4, 4): "Mission",
    (4, 8): "Follow Target",
    (4, 9): "Precision Land",
    (5, 0): "Acro",
    (7, 0): "Stabilized",
}
# AUTO sub modes PX4 knows (0 is Mission); any other gets "Unsupported auto mode"
PX4_AUTO_SUB_MODES = frozenset({0, 2, 3, 4, 5, 6, 8, 9, *range(11, 19)})


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True)
class CommandOutcome:
    result: int
    reason: str = ""
