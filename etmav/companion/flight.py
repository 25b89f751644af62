"""The flight state machine of one vehicle: phases, their transitions and the failsafe rules.

Pure: :meth:`FlightStateMachine.step` takes an :class:`Observation` (what the shell saw: the
autopilot's heartbeat, mode and arming, the estimate, the command in flight, a stop request)
and returns the :data:`Action` values the shell carries out (streams, commands, plans,
records). It keeps only its phase and what the rules need to remember; it reads no clock and
touches no socket, so every rule is a table of observation -> actions in the tests.

Phases: ``connect`` (wait for the autopilot's heartbeat) -> ``configure`` (telemetry rates,
MPC_THR_HOVER, first estimate) -> ``prestream`` (setpoints for ``session.prestream_s``, PX4's
rule) -> ``arming`` (if disarmed) -> ``engaging`` (DO_SET_MODE OFFBOARD) -> ``takeoff`` (ground
spawns fly to the start point) -> ``launch`` (a moving initial state is flown into) ->
``flying`` (the scenario) -> ``ending`` (HOLD or LAND) -> ``done``; a failsafe ends in
``failed``.

Failsafes (:func:`failsafe`, checked before the phase's own rule on every step): stale
telemetry and a lost heartbeat stop the stream and command HOLD; the mode changed away from
OFFBOARD by someone else (a pilot, a ground station, PX4's own failsafe) means let go: stop
streaming, command nothing; three rejected setpoints in a row command HOLD. Every one of them
exits 1. A stop request (SIGINT/SIGTERM) ends the flight with ``session.signal_action``, exit 0.
Every mode command that ends the flight stops the setpoint stream first.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget

log = logging.getLogger("etmav.companion.flight")

#: Below this height (NED down, m) a vehicle with a start point counts as on the ground.
GROUND_HEIGHT_M = -0.3
#: MAVSDK's parameter read retry, used for MPC_THR_HOVER.
PARAM_RETRY_S = 0.5
#: Rejected setpoints in a row that end the flight.
REJECTED_IN_A_ROW_LIMIT = 3


class Phase(enum.Enum):
    CONNECT = "connect"
    CONFIGURE = "configure"
    PRESTREAM = "prestream"
    ARMING = "arming"
    ENGAGING = "engaging"
    TAKEOFF = "takeoff"
    LAUNCH = "launch"
    FLYING = "flying"
    ENDING = "ending"
    DONE = "done"
    FAILED = "failed"

    @property
    def controlled(self) -> bool:
        """The controller's reference drives the setpoints (else: hover, level)."""
        return self in _CONTROLLED

    @property
    def streaming(self) -> bool:
        """Phases in which the setpoint stream runs (or has just been stopped, ``ending``)."""
        return self in _STREAMING


_CONTROLLED = frozenset({Phase.TAKEOFF, Phase.LAUNCH, Phase.FLYING})
_STREAMING = frozenset(
    {
        Phase.PRESTREAM,
        Phase.ARMING,
        Phase.ENGAGING,
        Phase.TAKEOFF,
        Phase.LAUNCH,
        Phase.FLYING,
        Phase.ENDING,
    }
)


class CommandState(enum.Enum):
    NONE = "none"
    PENDING = "pending"
    ACCEPTED = "accepted"
    REFUSED = "refused"  # refused, failed or timed out


@dataclass(frozen=True)
class Observation:
    """What the shell knows at one step. Times: ``now`` local seconds, ``vehicle_t`` the
    vehicle's clock (None before the first sample)."""

    now: float
    vehicle_t: float | None = None
    autopilot: bool = False
    heartbeat_age_s: float = math.inf
    mode: str | None = None
    armed: bool = False
    on_ground: bool = False
    hover_thrust_known: bool = False
    estimate_ready: bool = False
    telemetry_stale: bool = False
    position_age_s: float = math.inf
    setpoints_sent: int = 0
    rejected_in_row: int = 0
    rejection: str = ""
    command: CommandState = CommandState.NONE
    command_text: str = ""
    stop_requested: str | None = None
    #: distance (m) to the current leg's target and speed (m/s), for the take-off leg
    target_error_m: float = math.inf
    speed_m_s: float = math.inf
    down_m: float = 0.0


# -- actions ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RequestStreams:
    """Ask for the telemetry rates the daemon needs (and turn unused streams off)."""


@dataclass(frozen=True)
class RequestParam:
    name: str


@dataclass(frozen=True)
class StartStream:
    """Start the setpoint stream (and take the current heading as the one to hold)."""


@dataclass(frozen=True)
class StopStream:
    pass


@dataclass(frozen=True)
class Arm:
    pass


@dataclass(frozen=True)
class SetMode:
    mode: str
    #: the command that ends the flight: the shell retries it until answered
    final: bool = False


@dataclass(frozen=True)
class FlyTo:
    """Plan from the current state to ``target_ned_m`` (the take-off leg)."""

    target_ned_m: tuple[float, float, float]


@dataclass(frozen=True)
class Launch:
    """Fly into the scenario's initial state along the launch quintic."""


@dataclass(frozen=True)
class StartScenario:
    """t = 0 of the scenario: plan to the target from the state now."""


@dataclass(frozen=True)
class RecordFinal:
    """Record the final state (once)."""


@dataclass(frozen=True)
class Failsafe:
    kind: str
    detail: str
    phase: str


Action = (
    RequestStreams
    | RequestParam
    | StartStream
    | StopStream
    | Arm
    | SetMode
    | FlyTo
    | Launch
    | StartScenario
    | RecordFinal
    | Failsafe
)


@dataclass(frozen=True)
class FailsafeRule:
    """A failsafe's verdict: which, why, and whether to command HOLD."""

    kind: str
    detail: str
    hold: bool


def failsafe(
    phase: Phase,
    obs: Observation,
    cfg: DaemonConfig,
    *,
    last_mode: str | None,
    leaving: bool,
    engaged_at: float = math.inf,
) -> FailsafeRule | None:
    """The first failsafe rule that ``obs`` breaks in ``phase``, None if none does.

    ``engaged_at``: local time at which OFFBOARD was accepted; any heartbeat heard after it must
    show OFFBOARD (PX4 switches before it acknowledges), so a change within the first second
    is caught as well as one seen as OFFBOARD -> other."""
    if phase in (Phase.FAILED, Phase.DONE, Phase.CONNECT, Phase.ENDING):
        return None
    if obs.autopilot and obs.heartbeat_age_s > cfg.heartbeat_timeout_s:
        return FailsafeRule("heartbeat_lost", f"no heartbeat for {obs.heartbeat_age_s:.1f} s", True)
    away = obs.mode is not None and obs.mode != "OFFBOARD"
    heard_since_engaged = obs.now - obs.heartbeat_age_s > engaged_at
    if (
        phase.streaming
        and not leaving
        and away
        and (last_mode == "OFFBOARD" or (phase.controlled and heard_since_engaged))
    ):
        return FailsafeRule(
            "mode_changed",
            f"mode changed to {obs.mode} by someone else: control relinquished",
            False,
        )
    if phase.streaming and obs.hover_thrust_known and obs.telemetry_stale:
        return FailsafeRule(
            "telemetry_stale", f"newest position sample {obs.position_age_s:.2f} s old", True
        )
    if obs.rejected_in_row >= REJECTED_IN_A_ROW_LIMIT:
        return FailsafeRule("bad_setpoint", obs.rejection, True)
    return None


@dataclass
class _Memory:
    """What the rules remember between steps."""

    phase_t: float = 0.0
    last_mode: str | None = None
    leaving: bool = False
    param_next: float = -math.inf
    launch_t0: float | None = None
    scenario_t0: float | None = None
    engaged_at: float = math.inf


@dataclass
class FlightStateMachine:
    """One vehicle's flight, from the first heartbeat to HOLD. ``exit_code`` and ``message`` say
    how it ended."""

    cfg: DaemonConfig
    target: DaemonTarget
    phase: Phase = Phase.CONNECT
    exit_code: int = 0
    message: str = ""
    stop_reason: str | None = None
    failsafes: list[Failsafe] = field(default_factory=list)
    _m: _Memory = field(default_factory=_Memory)

    @property
    def scenario_t0(self) -> float | None:
        """Vehicle time of the scenario's t = 0 (None before it starts)."""
        return self._m.scenario_t0

    @property
    def launch_t0(self) -> float | None:
        return self._m.launch_t0

    @property
    def leaving(self) -> bool:
        """Whether the daemon itself has commanded the vehicle out of OFFBOARD."""
        return self._m.leaving

    def start(self, now: float) -> None:
        self._m.phase_t = now

    # -- the transition function ----------------------------------------------------------------
    def _to(self, phase: Phase, now: float, why: str = "") -> None:
        log.info(
            "%s: phase %s -> %s%s",
            self.target.name,
            self.phase.value,
            phase.value,
            f" ({why})" if why else "",
        )
        self.phase = phase
        self._m.phase_t = now

    def step(self, obs: Observation) -> list[Action]:
        """The actions for this observation, in order."""
        out: list[Action] = []
        if obs.stop_requested is not None and self.stop_reason is None:
            self.stop_reason = obs.stop_requested
        if self.phase not in (Phase.FAILED, Phase.DONE):
            rule = failsafe(
                self.phase,
                obs,
                self.cfg,
                last_mode=self._m.last_mode,
                leaving=self._m.leaving,
                engaged_at=self._m.engaged_at,
            )
            if obs.mode is not None:
                self._m.last_mode = obs.mode
            if rule is not None:
                return self._fail(obs, rule)
            if self.stop_reason is not None and self.phase != Phase.ENDING:
                return self._end(
                    obs, self.cfg.signal_action, f"stop requested ({self.stop_reason})"
                )
            if (
                self.phase == Phase.ENDING
                and obs.autopilot
                and (obs.heartbeat_age_s > self.cfg.heartbeat_timeout_s)
            ):
                self._to(Phase.DONE, obs.now, "the autopilot went quiet while ending")
                return out
        handler = _HANDLERS[self.phase]
        out.extend(handler(self, obs))
        return out

    def _fail(self, obs: Observation, rule: FailsafeRule) -> list[Action]:
        log.error("%s: failsafe %s: %s", self.target.name, rule.kind, rule.detail)
        record = Failsafe(rule.kind, rule.detail, self.phase.value)
        self.failsafes.append(record)
        out: list[Action] = [record, StopStream(), RecordFinal()]
        if rule.hold and obs.autopilot:
            self._m.leaving = True
            out.append(SetMode("HOLD", final=True))
        self.exit_code = 1
        self.message = f"{rule.kind}: {rule.detail}"
        self._to(Phase.FAILED, obs.now, rule.kind)
        return out

    def _refused(self, obs: Observation, kind: str) -> list[Action]:
        return self._fail(obs, FailsafeRule(kind, obs.command_text, False))

    def _end(self, obs: Observation, action: str, why: str) -> list[Action]:
        log.info("%s: %s: commanding %s", self.target.name, why, action.upper())
        out: list[Action] = [RecordFinal(), StopStream()]
        if not obs.autopilot or self.phase in (Phase.CONNECT, Phase.CONFIGURE):
            self._to(Phase.DONE, obs.now, why)
            return out
        # The stream stops with the mode command: no setpoint follows a HOLD or LAND (should the
        # autopilot refuse it, PX4's offboard-loss failsafe takes over within COM_OF_LOSS_T).
        self._m.leaving = True
        out.append(SetMode("HOLD" if action == "hold" else "LAND", final=True))
        self._to(Phase.ENDING, obs.now, why)
        return out

    # -- the phases ------------------------------------------------------------------------------
    def _connect(self, obs: Observation) -> list[Action]:
        if obs.autopilot:
            self._to(Phase.CONFIGURE, obs.now, "autopilot found")
            return [RequestStreams()]
        if obs.now - self._m.phase_t > self.cfg.connect_timeout_s:
            return self._fail(
                obs,
                FailsafeRule(
                    "no_autopilot",
                    f"no PX4 heartbeat within {self.cfg.connect_timeout_s:g} s (is the autopilot "
                    "running, is this its port, does --system-id match?)",
                    False,
                ),
            )
        return []

    def _configure(self, obs: Observation) -> list[Action]:
        out: list[Action] = []
        if not obs.hover_thrust_known and obs.now >= self._m.param_next:
            self._m.param_next = obs.now + PARAM_RETRY_S
            out.append(RequestParam("MPC_THR_HOVER"))
        if obs.estimate_ready:
            self._to(Phase.PRESTREAM, obs.now, "telemetry in")
            return [*out, StartStream()]
        if obs.now - self._m.phase_t > self.cfg.connect_timeout_s:
            missing = (
                "MPC_THR_HOVER" if not obs.hover_thrust_known else "position and attitude telemetry"
            )
            detail = f"no {missing} within {self.cfg.connect_timeout_s:g} s"
            return self._fail(obs, FailsafeRule("no_telemetry", detail, False))
        return out

    def _prestream(self, obs: Observation) -> list[Action]:
        if obs.now - self._m.phase_t < self.cfg.prestream_s or obs.setpoints_sent < 2:
            return []
        if obs.mode == "OFFBOARD" and obs.armed:
            return self._engaged(obs)
        if not obs.armed:
            self._to(Phase.ARMING, obs.now)
            return [Arm()]
        self._to(Phase.ENGAGING, obs.now)
        return [SetMode("OFFBOARD")]

    def _arming(self, obs: Observation) -> list[Action]:
        if obs.command == CommandState.PENDING:
            return []
        if obs.command != CommandState.ACCEPTED:
            return self._refused(obs, "arm_refused")
        self._to(Phase.ENGAGING, obs.now, "armed")
        return [SetMode("OFFBOARD")]

    def _engaging(self, obs: Observation) -> list[Action]:
        if obs.command == CommandState.PENDING:
            return []
        if obs.command != CommandState.ACCEPTED:
            return self._refused(obs, "offboard_refused")
        return self._engaged(obs)

    def _engaged(self, obs: Observation) -> list[Action]:
        self._m.engaged_at = obs.now
        start = self.target.start_ned_m
        if start is not None and (obs.on_ground or obs.down_m > GROUND_HEIGHT_M):
            self._to(Phase.TAKEOFF, obs.now, "on the ground")
            return [FlyTo(start)]
        return self._after_takeoff(obs)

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
            return self._after_takeoff(obs)
        if obs.now - self._m.phase_t > self.cfg.takeoff_timeout_s:
            detail = (
                f"start point not reached in {self.cfg.takeoff_timeout_s:g} s "
                f"({obs.target_error_m:.2f} m off)"
            )
            return self._fail(obs, FailsafeRule("takeoff_timeout", detail, True))
        return []

    def _launch(self, obs: Observation) -> list[Action]:
        t0 = self._m.launch_t0
        vt = obs.vehicle_t
        if t0 is not None and vt is not None and vt - t0 >= self.target.launch_s:
            return self._start_scenario(obs)
        return []

    def _flying(self, obs: Observation) -> list[Action]:
        t0 = self._m.scenario_t0
        vt = obs.vehicle_t
        if t0 is not None and vt is not None and vt - t0 >= self.target.duration_s:
            return self._end(obs, self.cfg.end_action, "end of scenario")
        return []

    def _ending(self, obs: Observation) -> list[Action]:
        left = not obs.autopilot or obs.mode != "OFFBOARD" or not obs.armed
        if obs.command == CommandState.ACCEPTED or left:
            self._to(Phase.DONE, obs.now, "left OFFBOARD")
        elif obs.command == CommandState.REFUSED:
            self.exit_code = 1
            self.message = f"could not leave OFFBOARD: {obs.command_text}"
            self._to(Phase.DONE, obs.now, self.message)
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
    Phase.DONE: FlightStateMachine._idle,
    Phase.FAILED: FlightStateMachine._idle,
}
