"""The flight state machine of one vehicle: phases and their transitions.

Pure: :meth:`FlightStateMachine.step` takes an :class:`~etmav.companion.observation.Observation`
(what the shell saw: the autopilot, the estimate, the command in flight, a stop request) and
returns the :mod:`~etmav.companion.actions` the shell carries out (streams, commands, plans,
records). It keeps its phase and what the rules need to remember; it reads no clock and touches
no socket, so every rule is a table of observation -> actions in the tests. The failsafe rules
(:mod:`etmav.companion.failsafes`) are checked before the phase's own transition on every step.

Phases: ``connect`` (wait for the autopilot's heartbeat) -> ``configure`` (telemetry rates,
MPC_THR_HOVER, first estimate) -> ``prestream`` (setpoints for ``session.prestream_s``, PX4's
rule) -> ``arming`` (if disarmed) -> ``engaging`` (DO_SET_MODE OFFBOARD) -> ``takeoff`` (ground
spawns fly to the start point) -> ``launch`` (a moving initial state is flown into) ->
``flying`` (the scenario) -> ``ending`` (HOLD or LAND) -> ``done``; a failsafe ends in
``failed``. An autopilot that goes quiet while the controller flies is waited for
(``waiting``, ``session.reconnect_window_s``); when it is back the daemon configures it again
and joins the flight from the current state. A daemon started with ``resume`` (a flight of
its own was in progress) joins the same way: no take-off, no second launch. It never engages
OFFBOARD out of PX4's own RETURN or LAND, and joins out of anything but HOLD (or the OFFBOARD
its own setpoints brought back) only with ``take_over``.

Before it arms or engages, the preflight checklist (:mod:`etmav.companion.preflight`) must pass
(its lines not known yet are waited for up to ``PREFLIGHT_WAIT_S``); with ``preflight_only`` the
flight ends there (``etmav fly --preflight``), nothing armed, no mode commanded.

Exit codes (:data:`EXIT_CODES`): 0 flown and within the scenario's tolerance at its end (or the
preflight passed); 1 a failsafe ended it; 3 flown to the end, outside the tolerance; 4
interrupted by a stop request; 5 the preflight checklist failed (nothing armed).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from etmav.companion.actions import (
    Action,
    Arm,
    ConfirmHeartbeat,
    Failsafe,
    FlyTo,
    Launch,
    RecordFinal,
    RequestParam,
    RequestStreams,
    SetMode,
    StartScenario,
    StartStream,
    StopStream,
)
from etmav.companion.failsafes import FailsafeMemory, FailsafeRule, failsafe, internal_error
from etmav.companion.observation import CommandState, Observation, Phase
from etmav.companion.preflight import PREFLIGHT_WAIT_S
from etmav.core.daemon_config import DaemonConfig
from etmav.core.exits import (  # noqa: F401 - the flight's verdicts, named where they are made
    EXIT_CODES,
    EXIT_FAILSAFE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_OUT_OF_TOLERANCE,
    EXIT_PREFLIGHT,
)
from etmav.core.scenario import DaemonTarget

log = logging.getLogger("etmav.companion.flight")

#: Below this height (NED down, m) a vehicle with a start point counts as on the ground.
GROUND_HEIGHT_M = -0.3
#: MAVSDK's parameter read retry, used for MPC_THR_HOVER.
PARAM_RETRY_S = 0.5
#: A signing key that does not match the autopilot's is said after this long (s): frames that
#: fail their signature, or an autopilot that signs while this daemon has no key.
SIGNING_DIAGNOSIS_S = 5.0
#: PX4's own failsafe modes: the daemon never takes the vehicle out of them.
AUTOPILOT_FAILSAFE_MODES = ("RETURN", "LAND")


@dataclass
class _Memory:
    """What the phases remember between steps."""

    phase_t: float = 0.0
    param_next: float = float("-inf")
    launch_t0: float | None = None
    scenario_t0: float | None = None
    joining: bool = False  # the next engagement joins the flight in progress
    lost_at: float | None = None
    #: the take-off's points still to reach after the current one (NED)
    takeoff_points: list[tuple[float, float, float]] = field(default_factory=list)


@dataclass
class FlightStateMachine:
    """One vehicle's flight, from the first heartbeat to HOLD. ``exit_code`` and ``message`` say
    how it ended; ``outages`` the times the autopilot was waited for."""

    cfg: DaemonConfig
    target: DaemonTarget
    #: end once the preflight checklist passed, before arming or engaging (etmav fly --preflight)
    preflight_only: bool = False
    phase: Phase = Phase.CONNECT
    exit_code: int = EXIT_OK
    message: str = ""
    stop_reason: str | None = None
    failsafes: list[Failsafe] = field(default_factory=list)
    outages: list[tuple[float, float]] = field(default_factory=list)  # (lost, back), local s
    _m: _Memory = field(default_factory=_Memory)
    _fs: FailsafeMemory = field(default_factory=FailsafeMemory)
    _confirming: int | None = None  # the doubt a heartbeat was asked for

    def __post_init__(self) -> None:
        self._m.joining = self.target.resume

    @property
    def scenario_t0(self) -> float | None:
        """Vehicle time of the scenario's t = 0 (None before it starts)."""
        return self._m.scenario_t0

    @property
    def min_height_m(self) -> float | None:
        """The lowest height above the take-off point in the launch and the scenario (None:
        neither was flown)."""
        h = self._fs.min_height_m
        return None if h == math.inf else h

    @property
    def launch_t0(self) -> float | None:
        return self._m.launch_t0

    def start(self, now: float) -> None:
        self._m.phase_t = now

    # -- the transition function ----------------------------------------------------------------
    def _to(self, phase: Phase, now: float, why: str = "") -> None:
        old = self.phase.value
        log.info(
            "%s: phase %s -> %s%s", self.target.name, old, phase.value, f" ({why})" * bool(why)
        )
        self.phase = phase
        self._m.phase_t = now

    def step(self, obs: Observation) -> list[Action]:
        """The actions for this observation, in order."""
        if obs.stop_requested is not None and self.stop_reason is None:
            self.stop_reason = obs.stop_requested
        if self.phase in (Phase.FAILED, Phase.DONE):
            return []
        rule = failsafe(self.phase, obs, self.cfg, self._fs)
        doubt = self._fs.doubted_at
        if obs.mode is not None and doubt is None:  # (a doubted mode is not the mode yet)
            self._fs.last_mode = obs.mode
        if rule is not None:
            if rule.kind == "autopilot_lost" and self.cfg.reconnect_window_s > 0:
                return self._wait(obs)
            return self._fail(obs, rule)
        if doubt is not None and self._confirming != doubt:
            self._confirming = doubt
            log.warning(
                "%s: one heartbeat says %s, disarmed %s: asking the autopilot again",
                self.target.name,
                obs.mode,
                not obs.armed,
            )
            return [ConfirmHeartbeat(), *self._phase_step(obs)]
        return self._phase_step(obs)

    def _phase_step(self, obs: Observation) -> list[Action]:
        if self.stop_reason is not None and self.phase != Phase.ENDING:
            self.exit_code = EXIT_INTERRUPTED
            return self._end(obs, self.cfg.signal_action, f"stop requested ({self.stop_reason})")
        if self.phase == Phase.ENDING and obs.autopilot_age_s > self.cfg.heartbeat_timeout_s:
            self._to(Phase.DONE, obs.now, "the autopilot went quiet while ending")
            return []
        return _HANDLERS[self.phase](self, obs)

    def internal_error(self, obs: Observation, detail: str) -> list[Action]:
        """The failsafe's actions for a failure of the daemon itself (nothing, once failed)."""
        if self.phase in (Phase.FAILED, Phase.DONE):
            return []
        return self._fail(obs, internal_error(self.cfg, detail))

    def _fail(self, obs: Observation, rule: FailsafeRule) -> list[Action]:
        log.error("%s: failsafe %s: %s", self.target.name, rule.kind, rule.detail)
        record = Failsafe(rule.kind, rule.detail, self.phase.value)
        self.failsafes.append(record)
        out: list[Action] = [record, StopStream(), RecordFinal()]
        if rule.mode is not None and obs.autopilot:
            self._fs.leaving = True
            out.append(SetMode(rule.mode, final=True))
        self.exit_code = EXIT_FAILSAFE
        self.message = f"{rule.kind}: {rule.detail}"
        self._to(Phase.FAILED, obs.now, rule.kind)
        return out

    def _refused(self, obs: Observation, kind: str, detail: str | None = None) -> list[Action]:
        return self._fail(obs, FailsafeRule(kind, detail or obs.command_text, None))

    def _end(self, obs: Observation, action: str, why: str) -> list[Action]:
        log.info("%s: %s: commanding %s", self.target.name, why, action.upper())
        out: list[Action] = [RecordFinal(), StopStream()]
        if not obs.autopilot or self.phase in (Phase.CONNECT, Phase.CONFIGURE, Phase.WAITING):
            self._to(Phase.DONE, obs.now, why)
            return out
        # The stream stops with the mode command: no setpoint follows a HOLD or LAND (should the
        # autopilot refuse it, PX4's offboard-loss failsafe takes over within COM_OF_LOSS_T).
        self._fs.leaving = True
        out.append(SetMode("HOLD" if action == "hold" else "LAND", final=True))
        self._to(Phase.ENDING, obs.now, why)
        return out

    def _wait(self, obs: Observation) -> list[Action]:
        """The autopilot went quiet: stop streaming and wait for it (``reconnect_window_s``)."""
        log.warning("%s: no frame from the autopilot: waiting for it", self.target.name)
        self._m.lost_at = obs.now
        self._to(Phase.WAITING, obs.now, "autopilot lost")
        return [StopStream()]

    # -- the phases ------------------------------------------------------------------------------
    def _connect(self, obs: Observation) -> list[Action]:
        if obs.autopilot:
            self._to(Phase.CONFIGURE, obs.now, "autopilot found")
            return [RequestStreams()]
        waited = obs.now - self._m.phase_t
        if obs.bad_signatures and waited > SIGNING_DIAGNOSIS_S:
            who = "" if obs.bad_signature_from is None else f" from system {obs.bad_signature_from}"
            detail = (
                f"frames arrive{who} but fail their signature ({obs.bad_signatures} refused): "
                "wrong key? (session.signing.key_file or --signing-key must hold the "
                "autopilot's key)"
            )
            return self._refused(obs, "bad_key", detail)
        if waited > self.cfg.connect_timeout_s:
            detail = (
                f"no PX4 heartbeat within {self.cfg.connect_timeout_s:g} s (is the autopilot "
                "running, is this its port, does --system-id match?)"
            )
            return self._refused(obs, "no_autopilot", detail)
        return []

    def _configure(self, obs: Observation) -> list[Action]:
        waited = obs.now - self._m.phase_t
        if (
            not obs.signing
            and obs.signed_in
            and not obs.hover_thrust_known
            and waited > SIGNING_DIAGNOSIS_S
        ):
            detail = (
                f"the autopilot signs its frames ({obs.signed_in} signed) and answers nothing "
                "this daemon sends unsigned: no signing key? (session.signing.key_file or "
                "--signing-key)"
            )
            return self._refused(obs, "no_key", detail)
        out: list[Action] = []
        if not obs.hover_thrust_known and obs.now >= self._m.param_next:
            self._m.param_next = obs.now + PARAM_RETRY_S
            out.append(RequestParam("MPC_THR_HOVER"))
        if obs.estimate_ready:
            self._to(Phase.PRESTREAM, obs.now, "telemetry in")
            return [*out, StartStream()]
        if obs.now - self._m.phase_t > self.cfg.connect_timeout_s:
            what = (
                "MPC_THR_HOVER" if not obs.hover_thrust_known else "position and attitude telemetry"
            )
            return self._refused(
                obs, "no_telemetry", f"no {what} within {self.cfg.connect_timeout_s:g} s"
            )
        return out

    def _prestream(self, obs: Observation) -> list[Action]:
        if obs.now - self._m.phase_t < self.cfg.prestream_s or obs.setpoints_sent < 2:
            return []
        refusal = self._may_engage(obs)
        if refusal is not None:
            return self._refused(obs, *refusal)
        checked = self._preflight(obs)
        if checked is not None:
            return checked
        if obs.mode == "OFFBOARD" and obs.armed:
            return self._engaged(obs)
        if not obs.armed:
            self._to(Phase.ARMING, obs.now)
            return [Arm()]
        self._to(Phase.ENGAGING, obs.now)
        return [SetMode("OFFBOARD")]

    def _preflight(self, obs: Observation) -> list[Action] | None:
        """The preflight checklist's verdict: wait, refuse, or end (preflight only); None: go on
        and arm or engage."""
        waited = obs.now - self._m.phase_t - self.cfg.prestream_s
        failed, waiting = obs.preflight_failed, obs.preflight_waiting
        if waiting and not failed and waited < PREFLIGHT_WAIT_S:
            return []
        if failed or waiting:
            unknown = f"not known after {PREFLIGHT_WAIT_S:g} s: {waiting}" if waiting else ""
            detail = "; ".join(x for x in (failed, unknown) if x)
            out = self._fail(obs, FailsafeRule("preflight", detail, None))
            self.exit_code = EXIT_PREFLIGHT
            return out
        if self.preflight_only:
            self.message = "preflight passed"
            self._to(Phase.DONE, obs.now, "preflight passed")
            return [StopStream(), RecordFinal()]
        return None

    def _may_engage(self, obs: Observation) -> tuple[str, str] | None:
        """Why the daemon must not take the vehicle, if it must not."""
        if obs.armed and obs.mode in AUTOPILOT_FAILSAFE_MODES:
            return "autopilot_failsafe", f"the autopilot is in {obs.mode}: not taken out of it"
        # HOLD, or the OFFBOARD a daemon of ours engaged (PX4 returns to it when the setpoints
        # come back after its offboard-loss failsafe): anything else is someone else's choice
        ours = ("HOLD", "OFFBOARD")
        if self._m.joining and obs.armed and obs.mode not in ours and not self.target.take_over:
            return "not_in_hold", f"the vehicle is in {obs.mode}: joining it needs --take-over"
        low = self._below_floor(obs)
        if low is not None:
            return "below_floor", low
        if obs.target_error_m > self.target.max_range_m and obs.target_error_m != float("inf"):
            return (
                "out_of_range",
                f"the target is {obs.target_error_m:.1f} m away, beyond scenario.max_range_m = "
                f"{self.target.max_range_m:g} m",
            )
        return None

    def _below_floor(self, obs: Observation) -> str | None:
        """For a vehicle on the ground: the first point of the flight lower above the take-off
        point than the floor failsafe allows (it would fire there), said; None if none is."""
        if not (obs.on_ground or obs.down_m > GROUND_HEIGHT_M) or obs.speed_m_s == math.inf:
            return None
        tgt, floor = self.target, self.cfg.failsafes.floor_m
        initial = tgt.initial_state[0] if tgt.initial_state is not None else None
        points = (
            ("the start point", tgt.start_ned_m),
            ("the launch's start", tgt.launch_from_ned_m if tgt.start_ned_m is None else None),
            ("the initial state", initial),
            ("the target", tgt.target_ned_m),
        )
        for what, p in points:
            if p is not None and obs.down_m - p[2] < floor:
                return (
                    f"{what} is {obs.down_m - p[2]:.2f} m above the take-off point, below "
                    f"failsafes.floor_m = {floor:g} m: not flown from here"
                )
        return None

    def _heard_since_phase(self, obs: Observation) -> bool:
        """A heartbeat heard after this phase's command went out: the state in force (PX4
        switches before it acknowledges; on a lossy link the ACK may never come)."""
        return obs.now - obs.heartbeat_age_s > self._m.phase_t

    def _arming(self, obs: Observation) -> list[Action]:
        armed = obs.armed and self._heard_since_phase(obs)
        if obs.command == CommandState.PENDING and not armed:
            return []
        if obs.command != CommandState.ACCEPTED and not armed:
            return self._refused(obs, "arm_refused")
        self._to(Phase.ENGAGING, obs.now, "armed")
        return [SetMode("OFFBOARD")]

    def _engaging(self, obs: Observation) -> list[Action]:
        if obs.mode == "OFFBOARD" and obs.armed and self._heard_since_phase(obs):
            return self._engaged(obs)
        if obs.command == CommandState.PENDING:
            return []
        if obs.command != CommandState.ACCEPTED:
            return self._refused(obs, "offboard_refused")
        return self._engaged(obs)

    def _engaged(self, obs: Observation) -> list[Action]:
        self._fs.engaged_at = obs.now
        if self._m.joining:  # a flight in progress: from where the vehicle is, to the target
            self._m.joining = False
            return self._start_scenario(obs)
        if obs.on_ground or obs.down_m > GROUND_HEIGHT_M:
            points = self.takeoff_points(obs)
            if points:
                self._m.takeoff_points = points[1:]
                self._to(Phase.TAKEOFF, obs.now, "on the ground")
                return [FlyTo(points[0])]
        return self._after_takeoff(obs)

    def takeoff_points(self, obs: Observation) -> list[tuple[float, float, float]]:
        """Where a vehicle on the ground at ``obs`` flies before the launch: the scenario's
        start point; else straight up ``takeoff_height_m`` above the take-off point, then to
        where the launch starts (none: the target itself, as the first leg)."""
        tgt = self.target
        if tgt.start_ned_m is not None:
            return [tgt.start_ned_m]
        n, e, d = obs.pos_ned_m
        climb = (n, e, d - tgt.takeoff_height_m)
        after = tgt.launch_from_ned_m if tgt.initial_state is not None else None
        return [climb] if after is None else [climb, after]

    def _after_takeoff(self, obs: Observation) -> list[Action]:
        if self.target.initial_state is None:
            return self._start_scenario(obs)
        self._m.launch_t0 = obs.vehicle_t
        self._to(Phase.LAUNCH, obs.now)
        return [Launch()]

    def _start_scenario(self, obs: Observation) -> list[Action]:
        self._m.scenario_t0 = obs.vehicle_t
        self._to(Phase.FLYING, obs.now, "t = 0")
        return [StartScenario()]

    def _takeoff(self, obs: Observation) -> list[Action]:
        tol = self.cfg.takeoff_tolerance_m
        if obs.target_error_m < tol and obs.speed_m_s < tol:
            if self._m.takeoff_points:
                point = self._m.takeoff_points.pop(0)
                self._m.phase_t = obs.now
                log.info("%s: take-off: on to %s", self.target.name, point)
                return [FlyTo(point)]
            return self._after_takeoff(obs)
        if obs.now - self._m.phase_t > self.cfg.takeoff_timeout_s:
            detail = (
                f"start point not reached in {self.cfg.takeoff_timeout_s:g} s "
                f"({obs.target_error_m:.2f} m off)"
            )
            return self._fail(obs, FailsafeRule("takeoff_timeout", detail, "HOLD"))
        return []

    def _launch(self, obs: Observation) -> list[Action]:
        t0, vt = self._m.launch_t0, obs.vehicle_t
        if t0 is not None and vt is not None and vt - t0 >= self.target.launch_s:
            return self._start_scenario(obs)
        return []

    def _flying(self, obs: Observation) -> list[Action]:
        t0, vt = self._m.scenario_t0, obs.vehicle_t
        if t0 is None or vt is None or vt - t0 < self.target.duration_s:
            return []
        tgt = self.target
        if obs.target_error_m > tgt.tolerance_m or obs.speed_m_s > tgt.tolerance_m_s:
            self.exit_code = EXIT_OUT_OF_TOLERANCE
            self.message = (
                f"outside the tolerance at the end: {obs.target_error_m * 100:.1f} cm, "
                f"{obs.speed_m_s * 100:.1f} cm/s (tolerance {tgt.tolerance_m * 100:g} cm, "
                f"{tgt.tolerance_m_s * 100:g} cm/s)"
            )
        return self._end(obs, self.cfg.end_action, "end of scenario")

    def _ending(self, obs: Observation) -> list[Action]:
        left = not obs.autopilot or obs.mode != "OFFBOARD" or not obs.armed
        if obs.command == CommandState.ACCEPTED or left:
            self._to(Phase.DONE, obs.now, "left OFFBOARD")
        elif obs.command == CommandState.REFUSED:
            self.exit_code = EXIT_FAILSAFE
            self.message = f"could not leave OFFBOARD: {obs.command_text}"
            self._to(Phase.DONE, obs.now, self.message)
        return []

    def _waiting(self, obs: Observation) -> list[Action]:
        lost = self._m.lost_at if self._m.lost_at is not None else obs.now
        heard_since = obs.now - obs.heartbeat_age_s > lost  # a heartbeat after the loss
        if heard_since and obs.autopilot_age_s < self.cfg.stale_after_s:
            self.outages.append((lost, obs.now))
            # configure it again (it may have restarted), then join the flight, if it had begun
            self._m.joining = self._m.joining or self._fs.engaged_at < math.inf
            # its mode and arming are news, not someone's change; the ground stays where it was
            fs = self._fs
            self._fs = FailsafeMemory(
                ground_down_m=fs.ground_down_m,
                floor_armed=fs.floor_armed,
                min_height_m=fs.min_height_m,
            )
            self._to(Phase.CONFIGURE, obs.now, "the autopilot is back")
            return [RequestStreams()]
        if obs.now - lost > self.cfg.reconnect_window_s:
            detail = f"no frame from the autopilot for {obs.now - lost:.1f} s (reconnect window)"
            return self._fail(obs, FailsafeRule("autopilot_lost", detail, "HOLD"))
        return []

    def _idle(self, obs: Observation) -> list[Action]:
        return []


_HANDLERS = {
    Phase.CONNECT: FlightStateMachine._connect,
    Phase.CONFIGURE: FlightStateMachine._configure,
    Phase.PRESTREAM: FlightStateMachine._prestream,
    Phase.ARMING: FlightStateMachine._arming,
    Phase.ENGAGING: FlightStateMachine._engaging,
    Phase.TAKEOFF: FlightStateMachine._takeoff,
    Phase.LAUNCH: FlightStateMachine._launch,
    Phase.FLYING: FlightStateMachine._flying,
    Phase.ENDING: FlightStateMachine._ending,
    Phase.WAITING: FlightStateMachine._waiting,
    Phase.DONE: FlightStateMachine._idle,
    Phase.FAILED: FlightStateMachine._idle,
}
