"""A PX4-like commander: modes, arming and its checks, auto-disarm, the offboard signal rule and the
offboard-loss failsafe. Pure logic: time is passed in (the vehicle's simulated time), the vehicle
is an injected :class:`~sim.actuator.Actuator`, and everything said to the ground is queued as
:class:`StatusText`. What the vehicle flies outside OFFBOARD is the
:class:`~sim.navigator.Navigator`'s.

Behaviour follows PX4's commander and failsafe framework, as in PX4's own source:

- Boot mode HOLD. Disarmed: every supported mode is accepted. Armed: OFFBOARD only with a live
  setpoint signal (a SET_ATTITUDE_TARGET with thrust, or an accepted SET_POSITION_TARGET_*,
  younger than COM_OF_LOSS_T), Mission only with a mission. Arming needs that signal in OFFBOARD
  and is refused in LAND and RETURN (PX4's mode requirements).
- Disarming puts the user's intention back to the last mode chosen that allows arming (Hold at
  boot), as PX4's ``UserModeIntention::onDisarm``: a vehicle that landed in Land or Return can be
  armed again at once.
- Offboard loss while OFFBOARD is the intended mode: HOLD at once (system status CRITICAL), then
  after COM_FAIL_ACT_T the fallback of COM_OBL_RC_ACT. Position/Altitude/Manual fallbacks need RC,
  which the simulator never has (COM_RC_IN_MODE 4), so they resolve to NAV_RCL_ACT (default Return),
  as PX4's ``checkModeFallback`` does. If the signal returns during the hold delay the failsafe
  clears and OFFBOARD resumes. A user mode change always wins. Disarm/Terminate fallbacks, and
  COM_FAIL_ACT_T <= 0.1 s, act at once without the Hold (as PX4's failsafe framework does).
- Auto-disarm: COM_DISARM_LAND after landing (any mode), COM_DISARM_PRFLT after arming without
  take-off. PX4's land detector only reports "landed" about a second after arming
  (:data:`LAND_DETECTOR_ARMING_DELAY_S`), so a real PX4 disarms after 11 s with the 10 s default.
- STATUSTEXTs are PX4's own words, tab-terminated as PX4 sends every text that is also an event
  ("Arming denied: Resolve system health failures first", "Failsafe activated, entering Hold for
  5 seconds", ...). PX4 sends none for a mode change as such; the log here records every one.
- The navigation commands (take-off, land, return, reposition, orbit, change speed, mission start)
  are :mod:`sim.nav_commands`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass

from sim.actuator import Actuator, StateView
from sim.flight_context import FlightContext
from sim.flight_limits import offboard_limits
from sim.geo import GeoReference, Home
from sim.mission import MissionStore
from sim.modes import (
    ARM_FORCE_MAGIC,
    MAV_CMD_COMPONENT_ARM_DISARM,
    MAV_CMD_DO_SET_MODE,
    MAV_LANDED_STATE_IN_AIR,
    MAV_LANDED_STATE_LANDING,
    MAV_LANDED_STATE_ON_GROUND,
    MAV_LANDED_STATE_TAKEOFF,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    MAV_SEVERITY_CRITICAL,
    MAV_SEVERITY_INFO,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    PX4_AUTO_SUB_MODES,
    PX4_MAIN_AUTO,
    PX4_MODE_NAMES,
    CommandOutcome,
    Mode,
    StatusText,
)
from sim.nav_commands import handle_nav_command
from sim.navigator import Navigator, ReturnPhase
from sim.params import ParamStore
from sim.setpoints import AttitudeTarget, OffboardSetpoint

# PX4 ends every mavlink_log text that also goes out as an event with a tab (GCSs that speak the
# events protocol hide those STATUSTEXTs); the tab is part of the STATUSTEXT on the wire.
PX4_EVENT_MARK = "\t"
FAILSAFE_MIN_DELAY_S = 0.1  # PX4: COM_FAIL_ACT_T at or below this means no Hold before the action
LAND_DETECTOR_ARMING_DELAY_S = 1.0  # PX4's land detector reports "landed" ~1 s after arming
COMMANDER_TICK_S = 0.01  # PX4's commander runs at ~100 Hz; failsafe timing resolves to this


@dataclass
class _Failsafe:
    started_s: float
    action_at_s: float


def absent(x: float) -> bool:
    """A command parameter that is not given (MAVLink: NaN; anything non-finite here)."""
    return not math.isfinite(x)


def lround(x: float) -> int:
    """C's lround: to the nearest integer, halves away from zero (Python's round() is to even)."""
    return int(math.copysign(math.floor(abs(x) + 0.5), x))


class Commander:
    """The vehicle's mode and arming state machine (one per vehicle)."""

    def __init__(
        self,
        params: ParamStore,
        actuator: Actuator,
        *,
        home: Home | None = None,
        geo: GeoReference | None = None,
        mission: MissionStore | None = None,
        name: str = "vehicle 1",
        logger: logging.Logger | None = None,
    ) -> None:
        self.params = params
        self.actuator = actuator
        self.geo = geo or GeoReference()
        self.home = home or Home((0.0, 0.0, 0.0), self.geo.alt_amsl_m)
        self.mission = mission or MissionStore()
        self.name = name
        self.log = logger or logging.getLogger("sim.commander")
        self.outbox: list[StatusText] = []
        self.navigator = Navigator(
            FlightContext(params, self.geo, self.home, self.say),
            actuator,
            self.mission,
            name=name,
            logger=self.log,
        )
        self.armed = False
        self.user_mode = Mode.HOLD  # what the user asked for
        self.mode = Mode.HOLD  # what is in force (after failsafes)
        self.mode_after_disarm = Mode.HOLD  # PX4's _nav_state_after_disarming
        self.failsafe: _Failsafe | None = None
        self.setpoint: OffboardSetpoint | None = None
        self.takeoff_detected = False  # since arming
        self.armed_at_s = 0.0
        self.landed_since_s: float | None = None
        self.counters: dict[str, int] = {}
        self._applied: object = None  # the offboard actuation last sent, to send only changes
        self._last_landed = True

    # -- small helpers ------------------------------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        """Queue a STATUSTEXT in PX4's words (with PX4's event mark)."""
        self.outbox.append(StatusText(severity, text + PX4_EVENT_MARK))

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
        if not self.armed:
            return MAV_LANDED_STATE_IN_AIR
        nav = self.navigator
        if self.mode is Mode.TAKEOFF or (self.mode is Mode.MISSION and nav.leg_kind == "takeoff"):
            return MAV_LANDED_STATE_TAKEOFF
        landing = self.mode is Mode.LAND or (self.mode is Mode.MISSION and nav.leg_kind == "land")
        if landing or (self.mode is Mode.RETURN and nav.return_phase is ReturnPhase.LAND):
            return MAV_LANDED_STATE_LANDING
        return MAV_LANDED_STATE_IN_AIR

    def prearm_failure(self, now_s: float, mode: Mode | None = None) -> str | None:
        """The first failing pre-arm check, in PX4's words, or None when arming would pass.

        PX4's mode requirements: OFFBOARD needs the offboard signal, Mission a mission; Land and
        Return (like Descend and Termination) prevent arming.
        """
        mode = mode or self.user_mode
        if mode is Mode.OFFBOARD and not self.signal_valid(now_s):
            return "No offboard signal"
        if mode.prevents_arming:
            return "Mode not suitable for arming"
        if mode is Mode.MISSION and not self.mission.mission:
            return "No valid mission available"
        return None

    # -- inputs -------------------------------------------------------------------------------
    def on_setpoint(self, sp: OffboardSetpoint, state: StateView) -> None:
        """A validated offboard setpoint arrived: proof of life in any mode; flown only in
        OFFBOARD."""
        self.setpoint = sp
        if self.failsafe is not None and self.user_mode is Mode.OFFBOARD:
            self._clear_failsafe(sp.time_s, state, "offboard signal regained")
        if self.armed and self.mode is Mode.OFFBOARD:
            self._apply(sp.time_s, state, force=True)

    def handle_command(
        self,
        command: int,
        p: Sequence[float],
        now_s: float,
        state: StateView,
        *,
        frame: int | None = None,
    ) -> CommandOutcome:
        """COMMAND_LONG/INT for the commander and navigator (``frame``: COMMAND_INT's)."""
        if command == MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p, now_s, state)
        if command == MAV_CMD_DO_SET_MODE:
            return self._do_set_mode(p, now_s, state)
        outcome = handle_nav_command(self, command, p, now_s, state, frame)
        return outcome or CommandOutcome(MAV_RESULT_UNSUPPORTED, "unsupported command")

    def _arm_disarm(self, p: Sequence[float], now_s: float, state: StateView) -> CommandOutcome:
        p1, p2 = p[0], p[1]
        # PX4 rounds both (lroundf): 0.6 arms, 21195.6 forces
        force = (not absent(p2)) and lround(p2) == ARM_FORCE_MAGIC
        action = None if absent(p1) else lround(p1)
        if action not in (0, 1):
            # PX4 says so and computes UNSUPPORTED (and then sends no ACK at all; we answer, so
            # that clients do not wait for their retries to run out)
            self.say(MAV_SEVERITY_CRITICAL, f"Unsupported ARM_DISARM param: {p1:.3f}")
            return CommandOutcome(MAV_RESULT_UNSUPPORTED, "param1 must be 0 or 1")
        if action == 1:
            return self._arm_request(now_s, state)
        return self._disarm_request(now_s, state, force)

    def _arm_request(self, now_s: float, state: StateView) -> CommandOutcome:
        if self.armed:
            return CommandOutcome(MAV_RESULT_ACCEPTED)
        failure = self.prearm_failure(now_s)
        if failure is not None:
            # PX4 names no check in the STATUSTEXT (the reasons go out as events)
            self.say(MAV_SEVERITY_CRITICAL, "Arming denied: Resolve system health failures first")
            self.log.info("%s: arming denied: %s", self.name, failure)
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, failure)
        self.arm(now_s, state, "Armed by external command")
        return CommandOutcome(MAV_RESULT_ACCEPTED)

    def _disarm_request(self, now_s: float, state: StateView, force: bool) -> CommandOutcome:
        if not self.armed:
            return CommandOutcome(MAV_RESULT_ACCEPTED)
        if not state.landed and not force:
            self.say(MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
            self.log.info("%s: disarming denied: not landed", self.name)
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, "not landed")
        self.disarm(now_s, state, "Disarmed by external command")
        return CommandOutcome(MAV_RESULT_ACCEPTED)

    def _do_set_mode(self, p: Sequence[float], now_s: float, state: StateView) -> CommandOutcome:
        base, main, sub = p[0], p[1], p[2]
        if absent(base) or not (int(base) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return CommandOutcome(MAV_RESULT_UNSUPPORTED, "only custom modes are supported")
        if absent(main):
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, "no main mode")
        main_i = int(main) & 0xFF  # PX4 casts both to uint8_t
        sub_i = 0 if absent(sub) else int(sub) & 0xFF
        mode = Mode.from_main_sub(main_i, sub_i)
        if mode is None:
            why = f"mode {main_i}/{sub_i} is not simulated"
            key = (main_i, sub_i if main_i == PX4_MAIN_AUTO else 0)
            if main_i == PX4_MAIN_AUTO and sub_i not in PX4_AUTO_SUB_MODES:
                self.say(MAV_SEVERITY_CRITICAL, "Unsupported auto mode")
            elif key in PX4_MODE_NAMES:
                self.reject_mode_text(PX4_MODE_NAMES[key])
            else:
                why = f"unknown mode {main_i}/{sub_i}"  # PX4 ignores it (and ACKs ACCEPTED)
            self.log.info("%s: DO_SET_MODE refused: %s", self.name, why)
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, why)
        return self.user_mode_change(mode, now_s, state)

    def reject_mode_text(self, label: str) -> None:
        """PX4's printRejectMode."""
        self.say(MAV_SEVERITY_CRITICAL, f"Switching to {label} is currently not available")

    def user_mode_change(self, mode: Mode, now_s: float, state: StateView) -> CommandOutcome:
        """A mode the user asked for: PX4's ``UserModeIntention::change`` (any mode while
        disarmed; armed, only a mode whose requirements hold)."""
        if self.armed and mode is Mode.OFFBOARD and not self.signal_valid(now_s):
            self.reject_mode_text("Offboard")
            self.log.info("%s: OFFBOARD refused: no offboard signal", self.name)
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, "no offboard signal")
        if self.armed and mode is Mode.MISSION and not self.mission.mission:
            self.reject_mode_text("Mission")
            return CommandOutcome(MAV_RESULT_TEMPORARILY_REJECTED, "no mission")
        if self.failsafe is not None:
            self.failsafe = None
            self.log.info("%s: failsafe cleared by user mode change", self.name)
        self.user_mode = mode
        if not mode.prevents_arming and mode is not Mode.ORBIT:  # Orbit is entered, not chosen
            self.mode_after_disarm = mode
        self._set_mode(mode, now_s, state, "user")
        return CommandOutcome(MAV_RESULT_ACCEPTED)

    # -- state changes --------------------------------------------------------------------------
    def arm(self, now_s: float, state: StateView, text: str, *, in_air: bool = False) -> None:
        self.armed = True
        self.armed_at_s = now_s
        self.takeoff_detected = in_air
        self._last_landed = not in_air
        self.landed_since_s = None
        self.say(MAV_SEVERITY_INFO, text)
        self.log.info("%s: %s", self.name, text.lower() if text[0].isupper() else text)
        self.navigator.enter(self.mode, now_s, state)
        self._apply(now_s, state, force=True)

    def disarm(self, now_s: float, state: StateView, text: str) -> None:
        self.armed = False
        self.failsafe = None
        self.takeoff_detected = False
        self.say(MAV_SEVERITY_INFO, text)
        self.log.info("%s: %s", self.name, text.lower())
        self.user_mode = self.mode_after_disarm  # PX4's UserModeIntention::onDisarm
        self._set_mode(self.user_mode, now_s, state, "disarmed")

    def _set_mode(self, mode: Mode, now_s: float, state: StateView, why: str) -> None:
        old = self.mode
        if old is Mode.RETURN and mode is not Mode.RETURN:
            self.navigator.leave_return()
        self.mode = mode
        self.navigator.enter(mode, now_s, state)
        if old is not mode:
            # PX4 sends no STATUSTEXT of its own for a mode change (the heartbeat shows it)
            self.log.info("%s: mode %s -> %s (%s)", self.name, old.name, mode.name, why)
        self._apply(now_s, state, force=True)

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
        """Advance timers to ``now_s`` (vehicle time): detectors, failsafes, auto-disarm, and the
        navigator's step."""
        landed = bool(state.landed)
        if self.armed:
            self._detect_takeoff_and_landing(now_s, landed)
        self._last_landed = landed
        if self.armed and self.user_mode is Mode.OFFBOARD:
            self._check_offboard(now_s, state)
        if self.armed and self.mode is not Mode.OFFBOARD:
            handover = self.navigator.update(self.mode, now_s, state, COMMANDER_TICK_S)
            if handover is not None and handover is not self.mode:
                self.log.info("%s: navigator hands over to %s", self.name, handover.name)
                self.user_mode_change(handover, now_s, state)
        if self.armed:
            self._check_auto_disarm(now_s, state, landed)

    def _detect_takeoff_and_landing(self, now_s: float, landed: bool) -> None:
        if not landed and self._last_landed:
            if not self.takeoff_detected:
                self.say(MAV_SEVERITY_INFO, "Takeoff detected")
                self.log.info("%s: takeoff detected", self.name)
            self.takeoff_detected = True
            self.landed_since_s = None
        elif landed and not self._last_landed and self.takeoff_detected:
            self.say(MAV_SEVERITY_INFO, "Landing detected")
            self.log.info("%s: landing detected", self.name)
            self.landed_since_s = now_s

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
                self.say(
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
            self.say(MAV_SEVERITY_CRITICAL, "Failsafe activated")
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
    def _apply(self, now_s: float, state: StateView, *, force: bool = False) -> None:
        """Send the vehicle the command of the mode in force (offboard: only when it changed)."""
        a = self.actuator
        if not self.armed:
            self.navigator.invalidate()
            if force or self._applied != ("off",):
                a.command_motors_off()
            self._applied = ("off",)
            return
        if self.mode is not Mode.OFFBOARD:
            if force:
                self.navigator.invalidate()
            self._applied = None
            self.navigator.update(self.mode, now_s, state, 0.0)
            return
        self.navigator.invalidate()
        sp = self.setpoint
        if sp is None:
            a.command_motors_off()
            self._applied = ("off",)
            return
        key = ("sp", sp)
        if force or key != self._applied:
            if not isinstance(sp, AttitudeTarget):
                a.command_trajectory(sp.trajectory, offboard_limits(self.params))
            elif sp.quat_wxyz is None:
                a.command_rates(sp.rates_frd_rad_s, sp.thrust_norm)
            else:
                yaw_rate = sp.rates_frd_rad_s[2] if sp.yaw_rate_given else None
                a.command_attitude(sp.quat_wxyz, sp.thrust_norm, yaw_rate)
        self._applied = key
