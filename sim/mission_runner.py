"""Flying a mission in Mission mode, as PX4's navigator does for a multicopter (mission.cpp,
mission_block.cpp), written from scratch.

The runner walks the stored items from the current one and gives the navigator a :class:`Leg` to
fly (a position to go to, with the take-off / land flavour), or asks for a mode change (an RTL
item ends the mission in Return). An item is reached when the vehicle is within its acceptance
radius (param2 of a waypoint when positive, else NAV_ACC_RAD) horizontally and NAV_MC_ALT_RAD
vertically; its hold time (param1 of a waypoint or loiter-time item) then runs, and only then is
it reported reached (MISSION_ITEM_REACHED, as PX4's ``set_mission_item_reached``). Take-off items
climb at the current position; land items fly to their position at the current altitude, then
land there; DO_CHANGE_SPEED sets the cruise speed for the rest of the mission; other DO items
the simulator has no payload for count as done at once. Armed on the ground, a mission whose
current item is not a take-off starts with one (to the item's altitude, at least MIS_TAKEOFF_ALT),
as PX4 inserts it. After the last item the vehicle holds there ("Mission finished, loitering").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.actuator import StateView
from sim.flight_context import FlightContext
from sim.mission import (
    RELATIVE_ALT_FRAMES,
    MissionItem,
    MissionStore,
)
from sim.modes import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    MAV_SEVERITY_INFO,
)
from sim.rotation import Vec3

# MISSION_STATE (MISSION_CURRENT.mission_state)
MISSION_STATE_NO_MISSION = 1
MISSION_STATE_NOT_STARTED = 2
MISSION_STATE_ACTIVE = 3
MISSION_STATE_PAUSED = 4
MISSION_STATE_COMPLETE = 5


@dataclass(frozen=True)
class Leg:
    """What to fly now: ``goto`` a position (NaN yaw: face the way), ``takeoff`` straight up to
    its altitude, ``land`` at its position."""

    kind: str
    target_ned_m: Vec3
    yaw_rad: float = math.nan
    cruise_m_s: float | None = None


class MissionRunner:
    """The mission's progress: current item, hold timer, reached reports."""

    def __init__(self, store: MissionStore, ctx: FlightContext) -> None:
        self.store = store
        self.params, self.geo, self.home, self.say = ctx.params, ctx.geo, ctx.home, ctx.say
        self.reached: list[int] = []  # MISSION_ITEM_REACHED outbox (seq)
        self.finished = False
        self.active = False
        self.cruise_m_s: float | None = None
        self._generation = -1
        self._leg: Leg | None = None
        self._arrived_at: float | None = None
        self._takeoff_first: Leg | None = None

    # -- state for MISSION_CURRENT ------------------------------------------------------------
    @property
    def current_seq(self) -> int:
        return self.store.current_seq

    def mission_state(self, in_mission_mode: bool) -> int:
        if not self.store.mission:
            return MISSION_STATE_NO_MISSION
        if self.finished:
            return MISSION_STATE_COMPLETE
        if not self.active and self.current_seq == 0:
            return MISSION_STATE_NOT_STARTED
        return MISSION_STATE_ACTIVE if in_mission_mode else MISSION_STATE_PAUSED

    # -- flying -------------------------------------------------------------------------------
    def start(self, now: float, state: StateView) -> None:
        """Entering Mission mode: resume at the current item (from the start after a finished
        mission or a new upload)."""
        if self.finished or self._generation != self.store.generation:
            if self.finished:
                self.store.current_seq = 0
            self.finished = False
            self._generation = self.store.generation
            self.cruise_m_s = None
        self.active = True
        self._leg = None
        self._arrived_at = None
        self._takeoff_first = None
        items = self.store.mission
        seq = self.current_seq
        if state.landed and seq < len(items) and items[seq].command != MAV_CMD_NAV_TAKEOFF:
            alt = self._down_of(items[seq], state) if items[seq].has_position else math.inf
            floor = self.home.pos_ned_m[2] - self.params["MIS_TAKEOFF_ALT"]
            p = state.pos_ned_m
            self._takeoff_first = Leg("takeoff", (p[0], p[1], min(alt, floor)))

    def update(self, now: float, state: StateView) -> Leg | str | None:
        """The leg to fly, ``"return"`` for an RTL item, or None (nothing left: hold)."""
        if self._generation != self.store.generation:
            self._generation = self.store.generation  # a new mission (or current) while flying
            self.finished = False
            self._leg = None
            self._arrived_at = None
        if self._takeoff_first is not None:
            if abs(state.pos_ned_m[2] - self._takeoff_first.target_ned_m[2]) > self._alt_rad():
                return self._takeoff_first
            self._takeoff_first = None
        for _ in range(len(self.store.mission) + 1):  # DO items complete at once: walk on
            outcome = self._step(now, state)
            if outcome != "next":
                return outcome
        return None

    def _step(self, now: float, state: StateView) -> Leg | str | None:
        items = self.store.mission
        seq = self.current_seq
        if self.finished or seq >= len(items):
            return None
        item = items[seq]
        if item.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._reach(seq)
            self.finished = True
            return "return"
        if item.command not in (
            MAV_CMD_NAV_WAYPOINT,
            MAV_CMD_NAV_LOITER_TIME,
            MAV_CMD_NAV_LOITER_UNLIM,
            MAV_CMD_NAV_TAKEOFF,
            MAV_CMD_NAV_LAND,
        ):
            if item.command == MAV_CMD_DO_CHANGE_SPEED and item.param2 > 0.0:
                self.cruise_m_s = float(item.param2)
            self._advance(seq)
            return "next"
        if self._leg is None:
            self._leg = self._leg_of(item, state)
        return self._fly_item(now, state, item, self._leg)

    def _fly_item(self, now: float, state: StateView, item: MissionItem, leg: Leg) -> Leg | str:
        if item.command == MAV_CMD_NAV_LAND:
            if state.landed:
                self._reach(item.seq)
                self.finished = True
            return leg if self._horizontal_to(leg, state) > self._acc_rad(item) else self._land(leg)
        if not self._arrived(item, leg, state):
            return leg
        if self._arrived_at is None:
            self._arrived_at = now
        if item.command == MAV_CMD_NAV_LOITER_UNLIM:
            return leg
        hold = item.param1 if item.command in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_TIME) else 0
        if not (math.isfinite(hold) and hold > 0.0) or now - self._arrived_at >= hold:
            self._advance(item.seq)
            return "next" if self.current_seq < len(self.store.mission) else leg
        return leg

    def _advance(self, seq: int) -> None:
        self._reach(seq)
        self._leg = None
        self._arrived_at = None
        if seq + 1 < len(self.store.mission):
            self.store.current_seq = seq + 1
        else:
            self.finished = True
            self.say(MAV_SEVERITY_INFO, "Mission finished, loitering")

    def _reach(self, seq: int) -> None:
        self.reached.append(seq)

    # -- geometry ------------------------------------------------------------------------------
    def _alt_rad(self) -> float:
        return self.params["NAV_MC_ALT_RAD"]

    def _acc_rad(self, item: MissionItem) -> float:
        if item.command == MAV_CMD_NAV_WAYPOINT and math.isfinite(item.param2) and item.param2 > 0:
            return float(item.param2)
        return self.params["NAV_ACC_RAD"]

    def _down_of(self, item: MissionItem, state: StateView) -> float:
        """The item's altitude as world NED down (NaN altitude: the current one)."""
        if not math.isfinite(item.z):
            return state.pos_ned_m[2]
        if item.frame in RELATIVE_ALT_FRAMES:
            return self.home.pos_ned_m[2] - item.z
        return self.geo.alt_amsl_m - item.z

    def _leg_of(self, item: MissionItem, state: StateView) -> Leg:
        p = state.pos_ned_m
        down = self._down_of(item, state)
        yaw = float(item.param4) if math.isfinite(item.param4) else math.nan
        if item.command == MAV_CMD_NAV_TAKEOFF:
            return Leg("takeoff", (p[0], p[1], min(down, p[2])), yaw)
        if item.has_position:
            n, e, _ = self.geo.to_ned_e7(item.x, item.y, 0.0)
        else:
            n, e = p[0], p[1]
        if item.command == MAV_CMD_NAV_LAND:
            down = p[2]  # fly there at the current altitude first
        return Leg("goto", (n, e, down), yaw, self.cruise_m_s)

    def _land(self, leg: Leg) -> Leg:
        return Leg("land", leg.target_ned_m, leg.yaw_rad)

    @staticmethod
    def _horizontal_to(leg: Leg, state: StateView) -> float:
        p, t = state.pos_ned_m, leg.target_ned_m
        return math.hypot(t[0] - p[0], t[1] - p[1])

    def _arrived(self, item: MissionItem, leg: Leg, state: StateView) -> bool:
        vertical = abs(leg.target_ned_m[2] - state.pos_ned_m[2])
        if item.command == MAV_CMD_NAV_TAKEOFF:
            return vertical <= self._alt_rad()
        return (
            self._horizontal_to(leg, state) <= self._acc_rad(item) and vertical <= self._alt_rad()
        )
