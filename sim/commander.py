"""A PX4-like commander: modes, arming and its checks, auto-disarm, the offboard signal rule and the
offboard-loss failsafe. Pure logic: time is passed in (the vehicle's simulated time), the vehicle is an
injected :class:`Actuator`, and everything said to the ground is queued as :class:`StatusText`.

Behaviour follows PX4's commander and failsafe framework as described in ``PX4.md``:

- Boot mode HOLD. Disarmed: every supported mode is accepted. Armed: OFFBOARD only with a live
  setpoint signal (a SET_ATTITUDE_TARGET with thrust younger than COM_OF_LOSS_T). Arming needs
  that signal in OFFBOARD and is refused in LAND and RETURN (PX4's mode requirements).
- Offboard loss while OFFBOARD is the intended mode: HOLD at once (system status CRITICAL), then
  after COM_FAIL_ACT_T the fallback of COM_OBL_RC_ACT. Position/Altitude/Manual fallbacks need RC,
  which the simulator never has (COM_RC_IN_MODE 4), so they resolve to NAV_RCL_ACT (default Return),
  as PX4's ``checkModeFallback`` does. If the signal returns during the hold delay the failsafe
  clears and OFFBOARD resumes. A user mode change always wins. Disarm/Terminate fallbacks, and
  COM_FAIL_ACT_T <= 0.1 s, act at once without the Hold (as PX4's failsafe framework does).
- Auto-disarm: COM_DISARM_LAND after landing (any mode), COM_DISARM_PRFLT after arming without
  take-off. PX4's land detector only reports "landed" about a second after arming
  (:data:`LAND_DETECTOR_ARMING_DELAY_S`), which is why PX4.md measures 11 s for the 10 s default.
- STATUSTEXTs are PX4's own words, tab-terminated as PX4 sends every text that is also an event
  ("Arming denied: Resolve system health failures first", "Failsafe activated, entering Hold for
  5 seconds", ...). PX4 sends none for a mode change as such; the log here records every one.
- RETURN is flown as land-in-place (documented simplification: no climb, no flight home).
- POSCTL and MANUAL have no sticks to follow and hold position like HOLD.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from sim.params import ParamStore

# MAVLink enums (common.xml)
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
COMMANDER_COMMANDS = frozenset(
    {
        MAV_CMD_NAV_RETURN_TO_LAUNCH,
        MAV_CMD_NAV_LAND,
        MAV_CMD_NAV_TAKEOFF,
        MAV_CMD_DO_SET_MODE,
        MAV_CMD_COMPONENT_ARM_DISARM,
    }
)
ARM_FORCE_MAGIC = 21196  # COMPONENT_ARM_DISARM param2: force (PX4: disarm in the air)

MAV_SEVERITY_CRITICAL = 2
MAV_SEVERITY_WARNING = 4
MAV_SEVERITY_INFO = 6

MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
MAV_LANDED_STATE_TAKEOFF = 3
MAV_LANDED_STATE_LANDING = 4

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

# SET_ATTITUDE_TARGET type_mask bits
ATT_IGNORE_ROLL_RATE = 1
ATT_IGNORE_PITCH_RATE = 2
ATT_IGNORE_YAW_RATE = 4
ATT_IGNORE_THRUST = 64
ATT_IGNORE_ATTITUDE = 128

# PX4 ends every mavlink_log text that also goes out as an event with a tab (GCSs that speak the
# events protocol hide those STATUSTEXTs); the tab is part of the STATUSTEXT on the wire.
PX4_EVENT_MARK = "\t"
# PX4's navigation-state names (mode_util::nav_state_names), as printRejectMode words them
PX4_MODE_NAMES = {
    (2, 0): "Altitude",
    (4, 0): "Mission",
    (4, 4): "Mission",
    (4, 8): "Follow Target",
    (4, 9): "Precision Land",
    (5, 0): "Acro",
    (7, 0): "Stabilized",
}
# AUTO sub modes PX4 knows (0 is Mission); any other gets "Unsupported auto mode"
PX4_AUTO_SUB_MODES = frozenset({0, 2, 3, 4, 5, 6, 8, 9, *range(11, 19)})
FAILSAFE_MIN_DELAY_S = 0.1  # PX4: COM_FAIL_ACT_T at or below this means no Hold before the action
LAND_DETECTOR_ARMING_DELAY_S = 1.0  # PX4's land detector reports "landed" ~1 s after arming
TAKEOFF_REACHED_TOLERANCE_M = 0.2  # take-off is complete this close to the target altitude
MAX_BODY_RATE_RAD_S = 20.0  # beyond any rate controller's limits: clamp, never pass further
COMMANDER_TICK_S = 0.01  # PX4's commander runs at ~100 Hz; failsafe timing resolves to this


class Mode(Enum):
    """PX4 flight modes: (main mode, sub mode, display name, base_mode flags without armed)."""

    MANUAL = (1, 0, "Manual", 65)
    POSCTL = (3, 0, "Position", 81)
    HOLD = (4, 3, "Hold", 29)
    TAKEOFF = (4, 2, "Takeoff", 29)
    LAND = (4, 6, "Land", 29)
    RETURN = (4, 5, "Return", 29)
    OFFBOARD = (6, 0, "Offboard", 1)

    def __init__(self, main: int, sub: int, label: str, base_flags: int) -> None:
        self.main = main
        self.sub = sub
        self.label = label
        self.base_flags = base_flags

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Mode | None:
        for m in cls:
            # PX4 ignores the sub mode outside AUTO
            if m.main == main and (m.sub == sub or main != 4):
                return m
        return None


_HOLD_LIKE = (Mode.HOLD, Mode.POSCTL, Mode.MANUAL)


class Actuator(Protocol):
    """What the commander drives: :class:`sim.vehicle.SimVehicle` satisfies it."""

    def command_motors_off(self) -> None: ...

    def command_rates(
        self, rates_frd_rad_s: tuple[float, float, float], thrust_norm: float
    ) -> None: ...

    def command_attitude(
        self,
        quat_wxyz: tuple[float, float, float, float],
        thrust_norm: float,
        yaw_rate_rad_s: float | None = None,
    ) -> None: ...

    def command_position(
        self, pos_ned_m: tuple[float, float, float], yaw_rad: float | None = None
    ) -> None: ...

    def command_velocity(
        self, vel_ned_m_s: tuple[float, float, float], yaw_rad: float | None = None
    ) -> None: ...


class StateView(Protocol):
    """The part of :class:`sim.vehicle.VehicleState` the commander reads."""

    @property
    def pos_ned_m(self) -> tuple[float, float, float]: ...

    @property
    def quat_wxyz(self) -> tuple[float, float, float, float]: ...

    @property
    def landed(self) -> bool: ...


@dataclass(frozen=True)
class AttitudeTarget:
    """A validated SET_ATTITUDE_TARGET: finite, thrust present, rates or a unit quaternion."""

    time_s: float
    type_mask: int
    quat_wxyz: tuple[float, float, float, float] | None  # None: rates mode (bit 128)
    rates_frd_rad_s: tuple[float, float, float]
    thrust_norm: float
    yaw_rate_given: bool


@dataclass(frozen=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True)
class CommandOutcome:
    result: int
    reason: str = ""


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
    if not math.isfinite(thrust):
        return "nonfinite"
    use_rates = bool(type_mask & ATT_IGNORE_ATTITUDE)
    yaw_given = not (type_mask & ATT_IGNORE_YAW_RATE)
    r = [0.0, 0.0, 0.0]
    for i, bit in enumerate((ATT_IGNORE_ROLL_RATE, ATT_IGNORE_PITCH_RATE, ATT_IGNORE_YAW_RATE)):
        if not (type_mask & bit):
            v = float(rates[i])
            if not math.isfinite(v):
                return "nonfinite"
            r[i] = max(-MAX_BODY_RATE_RAD_S, min(MAX_BODY_RATE_RAD_S, v))
    thrust_norm = max(0.0, min(1.0, float(thrust)))
    if use_rates:
        if type_mask & (ATT_IGNORE_ROLL_RATE | ATT_IGNORE_PITCH_RATE):
            return "rates_incomplete"
        return AttitudeTarget(time_s, type_mask, None, (r[0], r[1], r[2]), thrust_norm, yaw_given)
    qq = [float(x) for x in q]
    if not all(math.isfinite(x) for x in qq):
        return "nonfinite"
    norm = math.sqrt(sum(x * x for x in qq))
    if not 0.5 < norm < 1.5:
        return "bad_quaternion"
    quat = (qq[0] / norm, qq[1] / norm, qq[2] / norm, qq[3] / norm)
    return AttitudeTarget(time_s, type_mask, quat, (r[0], r[1], r[2]), thrust_norm, yaw_given)


def yaw_of(quat_wxyz: Sequence[float]) -> float:
    w, x, y, z = quat_wxyz
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _absent(x: float) -> bool:
    return not math.isfinite(x)


def _lround(x: float) -> int:
    """C's lround: to the nearest integer, halves away from zero (Python's round() is to even)."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


@dataclass
class _Failsafe:
    started_s: float
    action_at_s: float


class Commander:
    """The vehicle's mode and arming state machine (one per vehicle)."""

    def __init__(
        self,
        params: ParamStore,
        actuator: Actuator,
        *,
        home_ned_m: Sequence[float] = (0.0, 0.0, 0.0),
        home_alt_amsl_m: float = 0.0,
        name: str = "vehicle 1",
        logger: logging.Logger | None = None,
    ) -> None:
        self.params = params
        self.actuator = actuator
        self.home_ned_m = tuple(float(v) for v in home_ned_m)
        self.home_alt_amsl_m = float(home_alt_amsl_m)
        self.name = name
        self.log = logger or logging.getLogger("sim.commander")
        self.armed = False
        self.user_mode = Mode.HOLD  # what the user asked for
        self.mode = Mode.HOLD  # what is in force (after failsafes)
        self.failsafe: _Failsafe | None = None
        self.setpoint: AttitudeTarget | None = None
        self.takeoff_detected = False  # since arming
        self.armed_at_s = 0.0
        self.landed_since_s: float | None = None
        self.outbox: list[StatusText] = []
        self.counters: dict[str, int] = {}
        self._hold_target: tuple[tuple[float, float, float], float] | None = None
        self._takeoff_alt_rel_m: float | None = None
        self._takeoff_target: tuple[tuple[float, float, float], float] | None = None
        self._hold_override: tuple[tuple[float, float, float], float] | None = None
        self._applied: object = None  # the actuation last sent, to send only changes
        self._last_landed = True

    # -- small helpers ------------------------------------------------------------------------
    def _say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT in PX4's words (with PX4's event mark)."""
        self.outbox.append(StatusText(severity, text + PX4_EVENT_MARK))

    def _count(self, key: str) -> None:
        self.counters[key] = self.counters.get(key, 0) + 1

    def signal_valid(self, now_s: float) -> bool:
        """PX4's offboard signal: the newest usable setpoint is younger than COM_OF_LOSS_T."""
        sp = self.setpoint
        return sp is not None and (now_s - sp.time_s) < self.params["COM_OF_LOSS_T"]

    @property
    def base_mode(self) -> int:
        return self.mode.base_flags | (MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)

    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode

    @property
    def system_status(self) -> int:
        if not self.armed:
            return MAV_STATE_STANDBY
        return MAV_STATE_CRITICAL if self.failsafe is not None else MAV_STATE_ACTIVE

    def landed_state(self, state: StateView) -> int:
        if state.landed:
            return MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.mode is Mode.TAKEOFF:
            return MAV_LANDED_STATE_TAKEOFF
        if self.armed and self.mode in (Mode.LAND, Mode.RETURN):
            return MAV_LANDED_STATE_LANDING
        return MAV_LANDED_STATE_IN_AIR

    def prearm_failure(self, now_s: float, mode: Mode | None = None) -> str | None:
        """The first failing pre-arm check, in PX4's words, or None when arming would pass.

        PX4's mode requirements: OFFBOARD needs the offboard signal; Land and Return (like Descend
        and Termination) prevent arming.
        """
        mode = mode or self.user_mode
        if mode is Mode.OFFBOARD and not self.signal_valid(now_s):
            return "No offboard signal"
        if mode in (Mode.LAND, Mode.RETURN):
            return "Mode not suitable for arming"
        return None

    # -- inputs -------------------------------------------------------------------------------
    def on_attitude_target(self, sp: AttitudeTarget, state: StateView) -> None:
        """A validated setpoint arrived: proof of life in any mode; applied only in OFFBOARD."""
        self.setpoint = sp
        if self.failsafe is not None and self.user_mode is Mode.OFFBOARD:
            self._clear_failsafe(sp.time_s, state, "offboard signal regained")
        if self.armed and self.mode is Mode.OFFBOARD:
            self._apply(state, force=True)

    def handle_command(
        self, command: int, p: Sequence[float], now_s: float, state: StateView
    ) -> CommandOutcome:
        """COMMAND_LONG/INT for the commander (arming, modes, take-off, land, return)."""
        if command == MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p, now_s, state)
        if command == MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(p, now_s, state)
        if command == MAV_CMD_NAV_TAKEOFF:
            alt_amsl = p[6]
            self._takeoff_alt_rel_m = (
                None if _absent(alt_amsl) else float(alt_amsl) - self.home_alt_amsl_m
            )
            return self._user_mode_change(Mode.TAKEOFF, now_s, state)
        if command == MAV_CMD_NAV_LAND:
            outcome = self._user_mode_change(Mode.LAND, now_s, state)
            if outcome.result == MAV_RESULT_ACCEPTED:
                self._say(MAV_SEVERITY_INFO, "Landing at current position")
            return outcome
        if command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            outcome = self._user_mode_change(Mode.RETURN, now_s, state)
            if outcome.result == MAV_RESULT_ACCEPTED:
                self._say(MAV_SEVERITY_INFO, "Returning to launch")
            return outcome
        return CommandOutcome(MAV_RESULT_UNSUPPORTED, "unsupported command")

    def _arm_disarm(self, p: Sequence[float], now_s: float, state: StateView) -> CommandOutcome:
        p1, p2 = p[0], p[1]
        # PX4 rounds both (lroundf): 0.6 arms, 21195.6 forces
        force = (not _absent(p2)) and _lround(p2) == ARM_FORCE_MAGIC
        action = None if _absent(p1) else _lround(p1)
        if action not in (0, 1):
            # PX4 says so and computes UNSUPPORTED (and then sends no ACK at all; we answer, so
            # that clients do not wait for their retries to run out)
            self._say(MAV_SEVERITY_CRITICAL, f"Unsupported ARM_DISARM param: {p1:.3f}")
            return CommandOutcome(MAV_RESULT_UNSUPPORTED, "param1 must be 0 or 1")
        if action == 1:
            if self.armed:
                return CommandOutcome(MAV_RESULT_ACCEPTED)
            failure = self.prearm_failure(now_s)
            if failure is not None:
                # PX4 names no check in the STATUSTEXT (the reasons go out as events)
                self._say(
                    MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first"
                )
                self.log.info("%s: arming denied: %s", self.name, failure)
                return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, failure)
            self.arm(now_s, state, "Armed by external command")
            return CommandOutcome(MAV_RESULT_ACCEPTED)
        if not self.armed:
            return CommandOutcome(MAV_RESULT_ACCEPTED)
        if not state.landed and not force:
            self._say(MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            self.log.info("%s: disarming denied: not landed", self.name)
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, "not landed")
        self.disarm(now_s, state, "Disarmed by external command")
        return CommandOutcome(MAV_RESULT_ACCEPTED)

    def _do_set_mode(self, p: Sequence[float], now_s: float, state: StateView) -> CommandOutcome:
        base, main, sub = p[0], p[1], p[2]
        if _absent(base) or not (int(base) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return CommandOutcome(MAV_RESULT_UNSUPPORTED, "only custom modes are supported")
        if _absent(main):
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, "no main mode")
        main_i = int(main) & 0xFF  # PX4 casts both to uint8_t
        sub_i = 0 if _absent(sub) else int(sub) & 0xFF
        mode = Mode.from_main_sub(main_i, sub_i)
        if mode is None:
            why = f"mode {main_i}/{sub_i} is not simulated"
            if main_i == 4 and sub_i not in PX4_AUTO_SUB_MODES:
                self._say(MAV_SEVERITY_CRITICAL, "Unsupported auto mode")
            elif (main_i, sub_i if main_i == 4 else 0) in PX4_MODE_NAMES:
                name = PX4_MODE_NAMES[(main_i, sub_i if main_i == 4 else 0)]
                self._say(MAV_SEVERITY_CRITICAL, f"Switching to {name} is currently not available")
            else:
                why = f"unknown mode {main_i}/{sub_i}"  # PX4 ignores it (and ACKs ACCEPTED)
            self.log.info("%s: DO_SET_MODE refused: %s", self.name, why)
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, why)
        return self._user_mode_change(mode, now_s, state)

    def _user_mode_change(self, mode: Mode, now_s: float, state: StateView) -> CommandOutcome:
        if self.armed and mode is Mode.OFFBOARD and not self.signal_valid(now_s):
            self._say(MAV_SEVERITY_CRITICAL, "Switching to Offboard is currently not available")
            self.log.info("%s: OFFBOARD refused: no offboard signal", self.name)
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, "no offboard signal")
        if self.failsafe is not None:
            self.failsafe = None
            self.log.info("%s: failsafe cleared by user mode change", self.name)
        self.user_mode = mode
        self._set_mode(mode, now_s, state, "user")
        return CommandOutcome(MAV_RESULT_ACCEPTED)

    # -- state changes --------------------------------------------------------------------------
    def arm(self, now_s: float, state: StateView, text: str, *, in_air: bool = False) -> None:
        self.armed = True
        self.armed_at_s = now_s
        self.takeoff_detected = in_air
        self._last_landed = not in_air
        self.landed_since_s = None
        self._say(MAV_SEVERITY_INFO, text)
        self.log.info("%s: %s", self.name, text.lower() if text[0].isupper() else text)
        self._enter(self.mode, state)
        self._apply(state, force=True)

    def disarm(self, now_s: float, state: StateView, text: str) -> None:
        self.armed = False
        self.failsafe = None
        self.takeoff_detected = False
        self._say(MAV_SEVERITY_INFO, text)
        self.log.info("%s: %s", self.name, text.lower())
        self._apply(state, force=True)

    def _set_mode(self, mode: Mode, now_s: float, state: StateView, why: str) -> None:
        old = self.mode
        self.mode = mode
        self._enter(mode, state)
        if old is not mode:
            # PX4 sends no STATUSTEXT of its own for a mode change (the heartbeat shows it)
            self.log.info("%s: mode %s -> %s (%s)", self.name, old.name, mode.name, why)
        self._apply(state, force=True)

    def _enter(self, mode: Mode, state: StateView) -> None:
        pos = tuple(float(v) for v in state.pos_ned_m)
        yaw = yaw_of(state.quat_wxyz)
        if mode in _HOLD_LIKE:
            if self._hold_override is not None:
                self._hold_target, self._hold_override = self._hold_override, None
            else:
                self._hold_target = ((pos[0], pos[1], pos[2]), yaw)
        elif mode is Mode.TAKEOFF:
            rel = self._takeoff_alt_rel_m
            if rel is None:
                rel = self.params["MIS_TAKEOFF_ALT"]
            z = min(pos[2], self.home_ned_m[2] - rel)
            self._takeoff_target = ((pos[0], pos[1], z), yaw)

    def _clear_failsafe(self, now_s: float, state: StateView, why: str) -> None:
        self.failsafe = None
        self.log.info("%s: failsafe cleared (%s)", self.name, why)
        self._set_mode(self.user_mode, now_s, state, why)

    def _offboard_fallback(self) -> Mode | None:
        """COM_OBL_RC_ACT resolved without RC; None means disarm/terminate."""
        act = self.params.get_int("COM_OBL_RC_ACT")
        if act in (0, 1, 2):  # Position / Altitude / Manual need RC: NAV_RCL_ACT decides
            rcl = self.params.get_int("NAV_RCL_ACT")
            return {1: Mode.HOLD, 2: Mode.RETURN, 3: Mode.LAND, 5: None, 6: None}.get(
                rcl, Mode.HOLD
            )
        return {3: Mode.RETURN, 4: Mode.LAND, 5: Mode.HOLD, 6: None, 7: None}.get(act, Mode.HOLD)

    # -- the periodic step --------------------------------------------------------------------
    def tick(self, now_s: float, state: StateView) -> None:
        """Advance timers to ``now_s`` (vehicle time): detectors, failsafes, auto-disarm."""
        landed = bool(state.landed)
        if self.armed:
            if not landed and self._last_landed:
                if not self.takeoff_detected:
                    self._say(MAV_SEVERITY_INFO, "Takeoff detected")
                    self.log.info("%s: takeoff detected", self.name)
                self.takeoff_detected = True
                self.landed_since_s = None
            elif landed and not self._last_landed and self.takeoff_detected:
                self._say(MAV_SEVERITY_INFO, "Landing detected")
                self.log.info("%s: landing detected", self.name)
                self.landed_since_s = now_s
        self._last_landed = landed

        if self.armed and self.user_mode is Mode.OFFBOARD:
            self._check_offboard(now_s, state)

        tko = self._takeoff_target
        if self.armed and self.mode is Mode.TAKEOFF and tko is not None:
            self._check_takeoff_reached(now_s, state, tko)

        if self.armed:
            self._check_auto_disarm(now_s, state, landed)

    def _check_takeoff_reached(
        self, now_s: float, state: StateView, tko: tuple[tuple[float, float, float], float]
    ) -> None:
        if abs(state.pos_ned_m[2] - tko[0][2]) < TAKEOFF_REACHED_TOLERANCE_M:
            self.user_mode = Mode.HOLD
            self._hold_override = tko  # hold the take-off point itself
            self._set_mode(Mode.HOLD, now_s, state, "takeoff complete")

    def _check_offboard(self, now_s: float, state: StateView) -> None:
        """PX4's failsafe for an OFFBOARD user mode without signal, worded as PX4's STATUSTEXTs:
        "Failsafe activated, entering Hold for N seconds", then at the action "Failsafe
        activated". Disarm/Terminate, and COM_FAIL_ACT_T <= 0.1 s, act at once (no Hold)."""
        if self.signal_valid(now_s):
            if self.failsafe is not None:
                self._clear_failsafe(now_s, state, "offboard signal regained")
            return
        fallback = self._offboard_fallback()
        what = fallback.name if fallback is not None else "DISARM"
        if self.failsafe is None:
            delay = self.params["COM_FAIL_ACT_T"]
            if fallback is None or delay <= FAILSAFE_MIN_DELAY_S:
                delay = 0.0
            self.failsafe = _Failsafe(now_s, now_s + delay)
            if delay > 0.0:
                self._say(
                    MAV_SEVERITY_CRITICAL,
                    f"Failsafe activated, entering Hold for {int(delay + 0.5)} seconds",
                )
                self.log.info(
                    "%s: failsafe: no offboard signal -> HOLD, then %s in %g s",
                    self.name,
                    what,
                    delay,
                )
                self._set_mode(Mode.HOLD, now_s, state, "offboard loss failsafe")
            else:
                self.log.info("%s: failsafe: no offboard signal -> %s", self.name, what)
        if now_s >= self.failsafe.action_at_s:
            self.failsafe = None
            self._say(MAV_SEVERITY_CRITICAL, "Failsafe activated")
            if fallback is None:
                self.disarm(now_s, state, "Disarmed by failsafe")
                return
            self.log.info("%s: failsafe action: %s", self.name, fallback.name)
            self.user_mode = fallback
            self._set_mode(fallback, now_s, state, "offboard loss failsafe action")

    def _check_auto_disarm(self, now_s: float, state: StateView, landed: bool) -> None:
        if not landed:
            return
        if self.takeoff_detected:
            limit = self.params["COM_DISARM_LAND"]
            since = self.landed_since_s
            if limit > 0 and since is not None and now_s - since >= limit:
                self.disarm(now_s, state, "Disarmed by landing")
        else:
            limit = self.params["COM_DISARM_PRFLT"]
            if limit > 0 and now_s - self.armed_at_s >= limit + LAND_DETECTOR_ARMING_DELAY_S:
                self.disarm(now_s, state, "Disarmed by auto preflight disarming")

    # -- actuation ----------------------------------------------------------------------------
    def _apply(self, state: StateView, *, force: bool = False) -> None:
        """Send the vehicle the command of the mode in force (only when it changed)."""
        a = self.actuator
        if not self.armed:
            key: object = ("off",)
            if force or key != self._applied:
                a.command_motors_off()
        elif self.mode in _HOLD_LIKE:
            if self._hold_target is None:
                self._enter(self.mode, state)
            assert self._hold_target is not None
            key = ("pos", self._hold_target)
            if force or key != self._applied:
                a.command_position(self._hold_target[0], self._hold_target[1])
        elif self.mode is Mode.TAKEOFF:
            if self._takeoff_target is None:
                self._enter(self.mode, state)
            assert self._takeoff_target is not None
            key = ("pos", self._takeoff_target)
            if force or key != self._applied:
                a.command_position(self._takeoff_target[0], self._takeoff_target[1])
        elif self.mode in (Mode.LAND, Mode.RETURN):
            speed = self.params["MPC_LAND_SPEED"]
            key = ("vel", speed)
            if force or key != self._applied:
                a.command_velocity((0.0, 0.0, speed), yaw_of(state.quat_wxyz))
        else:  # OFFBOARD
            sp = self.setpoint
            if sp is None:
                key = ("off",)
                a.command_motors_off()
            else:
                key = ("sp", sp)
                if force or key != self._applied:
                    if sp.quat_wxyz is None:
                        a.command_rates(sp.rates_frd_rad_s, sp.thrust_norm)
                    else:
                        a.command_attitude(
                            sp.quat_wxyz,
                            sp.thrust_norm,
                            sp.rates_frd_rad_s[2] if sp.yaw_rate_given else None,
                        )
        self._applied = key
