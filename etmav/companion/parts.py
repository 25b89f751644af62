"""One vehicle's pure parts, made and wired together once (:meth:`VehicleParts.build`), and what
they say together: the flight state machine's observation, the preflight checklist, the flight's
result, and the actions that concern only them (:meth:`VehicleParts.carry_out`; the session's
are the shell's). Pure: the shell (:mod:`etmav.companion.daemon`) brings the session, the link's
counters and the clock's readings."""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

from etmav.companion import actions as act
from etmav.companion.executor import AxisExecutor
from etmav.companion.flight import FlightStateMachine
from etmav.companion.mission import Mission
from etmav.companion.observation import NEEDS_POSITION, Observation, Phase, observe
from etmav.companion.outputs import OutputsWriter
from etmav.companion.pacer import StreamPacer
from etmav.companion.plan_delay import NOTHING_COMMITTED
from etmav.companion.planner import AxisPlanner
from etmav.companion.preflight import Checklist
from etmav.companion.preflight_feed import Preflight
from etmav.companion.recorder import FlightResult, Recorder
from etmav.companion.results import flight_result
from etmav.companion.setpoint import SetpointCounters
from etmav.companion.stream import SetpointStream
from etmav.companion.telemetry import SAMPLE_IDS, TELEMETRY, VehicleTelemetry
from etmav.companion.timebase import TimeBaseMonitor
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget
from etmav.mav import wire
from etmav.mav.counters import LinkCounters
from etmav.mav.session import Command, Px4Session
from etmav.scheduler.plan_link import InProcessPlanLink, PlanLink

log = logging.getLogger("etmav.companion.parts")


@dataclass
class VehicleParts:
    target: DaemonTarget
    flight: FlightStateMachine
    preflight: Preflight
    pacer: StreamPacer
    timebase: TimeBaseMonitor
    telemetry: VehicleTelemetry
    recorder: Recorder
    executor: AxisExecutor
    plan_link: PlanLink
    mission: Mission
    setpoints: SetpointCounters
    stream: SetpointStream

    @classmethod
    def build(
        cls,
        cfg: DaemonConfig,
        target: DaemonTarget,
        *,
        executor: AxisExecutor,
        planner: AxisPlanner | None,
        plan_link: PlanLink | None = None,
        outputs: OutputsWriter | None = None,
        signed: bool = False,
        preflight_only: bool = False,
        expected_uid: int | None = None,
    ) -> VehicleParts:
        """``planner``: the in-process planner (None: ``plan_link`` is served elsewhere)."""
        link = plan_link or InProcessPlanLink()
        flight = FlightStateMachine(cfg, target, preflight_only=preflight_only)
        pacer, tel = (
            StreamPacer(cfg.setpoint_rate_hz),
            VehicleTelemetry(cfg, target.target_ned_m, target.frame),
        )
        recorder, setpoints = Recorder(target, sink=outputs), SetpointCounters()
        stream = SetpointStream(tel, flight, executor, pacer, recorder, setpoints, target.name)
        return cls(
            target=target,
            flight=flight,
            preflight=Preflight(
                cfg,
                TELEMETRY,
                signed=signed,
                expected_uid=expected_uid,
                tolerance_m=target.tolerance_m,
            ),
            pacer=pacer,
            timebase=TimeBaseMonitor(),
            telemetry=tel,
            recorder=recorder,
            executor=executor,
            plan_link=link,
            mission=Mission(cfg, target, executor, planner, link, recorder),
            setpoints=setpoints,
            stream=stream,
        )

    # -- what they say together -----------------------------------------------------------------
    def vehicle_now(self, now: float) -> float:
        """The vehicle's clock at local ``now``: the controller's time base."""
        return self.telemetry.vehicle_now(now)

    def rtt_s(self) -> float:
        """The link's measured round trip (TIMESYNC; 0 until it is known, three replies in)."""
        one_way = self.timebase.one_way_delay_s
        return 0.0 if one_way is None else 2.0 * one_way

    def observe(
        self,
        now: float,
        session: Px4Session,
        command: Command | None,
        stop: str | None,
        link: LinkCounters,
    ) -> Observation:
        """The flight state machine's view at local ``now`` (in prestream with the checklist)."""
        tel, phase = self.telemetry, self.flight.phase
        if tel.take_hover_thrust(session.params):
            log.info("%s: hover thrust %.4f from MPC_THR_HOVER", self.target.name, tel.hover_thrust)
        return observe(
            now,
            session,
            tel,
            self.setpoints,
            command,
            stop,
            with_position=phase in NEEDS_POSITION,
            divergence_m=self.executor.divergence_m,
            latency_s=self.timebase.one_way_delay_s,
            checklist=self.check(now, session, link) if phase == Phase.PRESTREAM else None,
            link=link,
        )

    def check(self, now: float, session: Px4Session, link: LinkCounters) -> Checklist:
        """The preflight checklist as things stand at local ``now``."""
        tel, tb = self.telemetry, self.timebase
        return self.preflight.check(now, session, tel, tb, link, self.setpoints)

    def result(self, link: LinkCounters, statustexts: list[str]) -> FlightResult:
        return flight_result(
            self.recorder,
            self.flight,
            self.setpoints,
            self.plan_link,
            self.telemetry,
            self.timebase,
            dataclasses.asdict(link),
            statustexts,
            self.executor,
        )

    # -- as it happens --------------------------------------------------------------------------
    def after_sample(self) -> None:
        """A state sample, once its setpoint (if one was due) is out: the trace and the trigger,
        over what the setpoints sent commit the vehicle to."""
        est, comp = self.telemetry.estimator, self.telemetry.composer
        assert est is not None
        committed = NOTHING_COMMITTED if comp is None else comp.commitment(self.rtt_s())
        self.mission.after_sample(est.state(), committed)

    def sample_done(self, m: wire.Sample, now: float, *, taken: bool) -> None:
        """A sample from the autopilot, once its setpoint is out (``taken``: by the estimate,
        which is ready): the tilt for the record, the preflight's frame count."""
        phase = self.flight.phase
        if taken and isinstance(m, wire.AttitudeQuaternion) and phase.streaming:
            est = self.telemetry.estimator
            assert est is not None
            self.recorder.on_tilt(est.rot_rows[2][2], phase == Phase.FLYING)
        self.preflight.on_frame(SAMPLE_IDS[type(m)], now)

    def serve_planner(self, now: float) -> None:
        """The planner's turn and the plans taken, at local ``now``."""
        est, f = self.telemetry.estimator, self.flight
        vt = None if est is None or est.newest_sample_t_s is None else self.vehicle_now(now)
        self.mission.serve(vt, f.scenario_t0 if f.phase == Phase.FLYING else None)

    def carry_out(self, action: act.Action, now: float) -> None:
        """One of the state machine's actions that concerns only these parts (the stream, the
        record, the legs), at local ``now``."""
        tel, f = self.telemetry, self.flight
        if isinstance(action, act.StartStream):
            tel.hold_heading()
            self.pacer.start()
        elif isinstance(action, act.StopStream):
            self.pacer.stop()
            self.executor.cancel_handover()
        elif isinstance(action, act.Failsafe):
            self.recorder.on_failsafe(action, self._t_rel(now))
        elif isinstance(action, act.RecordFinal):
            st = tel.estimator.state() if tel.estimator is not None and tel.ready else None
            self.recorder.on_final(st, self._t_rel(now))
        elif isinstance(action, act.FlyTo | act.Launch | act.StartScenario):
            assert tel.estimator is not None
            vt = self.vehicle_now(now)
            self.mission.start(action, tel.estimator, vt, f.launch_t0, f.scenario_t0)
        else:
            raise TypeError(f"not an action of the vehicle's parts: {action!r}")

    def _t_rel(self, now: float) -> float | None:
        t0 = self.flight.scenario_t0
        return None if t0 is None else self.vehicle_now(now) - t0
