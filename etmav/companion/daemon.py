"""The offboard companion daemon's shell: the one part of :mod:`etmav.companion` that owns the
link, the session and the clock, and carries out what the pure parts decide.

One loop, one thread. Every datagram is answered at once: a telemetry sample feeds the estimate
and, when the pacer says so, a setpoint goes out from the current plan before anything else
happens (the latency-critical path); the trigger runs after the send, and the planner only once
no datagram is waiting (:meth:`Daemon.iterate`), so a solve never delays a sample. Then the
flight state machine (:mod:`etmav.companion.flight`) looks at an observation of everything and
returns actions, which :meth:`Daemon._do` carries out.

Parts: :class:`~etmav.companion.flight.FlightStateMachine` (phases, failsafes),
:class:`~etmav.companion.planner.AxisPlanner` and :class:`~etmav.companion.executor.AxisExecutor`
(talking only through the plan link), :class:`~etmav.companion.telemetry.VehicleTelemetry`
(estimate, composer), :class:`~etmav.companion.pacer.StreamPacer`,
:class:`~etmav.companion.timebase.TimeBaseMonitor`, :class:`~etmav.companion.recorder.Recorder`
and :class:`~etmav.companion.outputs.OutputsWriter`.

Time: the local clock paces the stream and measures staleness; the controller (plans, trigger,
the scenario's length) runs on the vehicle's clock, read from the telemetry's time stamps
through the least-latency offset, so a sped-up or drifting autopilot clock stretches nothing.
"""

from __future__ import annotations

import dataclasses
import gc
import logging
import math
from typing import Any

from etmav.companion import actions as act
from etmav.companion.executor import AxisExecutor, hover
from etmav.companion.flight import FlightStateMachine
from etmav.companion.mission import Mission
from etmav.companion.observation import NEEDS_POSITION, Observation, Phase, observe
from etmav.companion.outputs import OutputsWriter
from etmav.companion.pacer import StreamPacer
from etmav.companion.plan_delay import NOTHING_COMMITTED
from etmav.companion.planner import AxisPlanner
from etmav.companion.preflight import Checklist, Preflight, Status
from etmav.companion.recorder import FlightResult, Recorder
from etmav.companion.results import flight_result
from etmav.companion.setpoint import SET_ATTITUDE_TARGET, Rejected, SetpointCounters, wire_values
from etmav.companion.telemetry import (
    SAMPLE_IDS,
    SAMPLE_NAMES,
    SAMPLES,
    TELEMETRY,
    VehicleTelemetry,
    stream_requests,
)
from etmav.companion.timebase import TimeBaseMonitor
from etmav.core.clock import Clock, wall_time
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget
from etmav.mav import wire
from etmav.mav.link import Link
from etmav.mav.session import Command, Px4Session
from etmav.scheduler.plan_link import InProcessPlanLink, PlanLink

log = logging.getLogger("etmav.companion.daemon")

#: The tlog and the outputs are flushed this often (s, local clock).
FLUSH_S = 1.0
#: The collector runs right after a setpoint (the next is a period away), not on an allocation
#: in the telemetry-to-setpoint path (automatic: 0.1 ms passes 10 times a second, 1.1 ms ones
#: every 5 s): the youngest generation each time, the middle one every GC_EVERY[1] setpoints,
#: the oldest (only what came after :func:`gc.freeze`) every GC_EVERY[2].
GC_EVERY = (1, 50, 500)
MAX_DATAGRAMS_PER_ITERATION = 64


class Daemon:
    """One vehicle's companion loop. ``clock.now()`` gives local seconds, ``clock.wall()`` real
    seconds for the latency figures. ``planner``: the in-process planner (None: the plan link
    is served elsewhere)."""

    def __init__(
        self,
        cfg: DaemonConfig,
        target: DaemonTarget,
        link: Link,
        clock: Clock,
        *,
        executor: AxisExecutor,
        planner: AxisPlanner | None,
        plan_link: PlanLink | None = None,
        outputs: OutputsWriter | None = None,
        target_system: int | None = None,
        preflight_only: bool = False,
    ) -> None:
        self.cfg, self.target, self.link, self.clock = cfg, target, link, clock
        self.session = Px4Session(
            link.mav, link.send, target_system=target_system, tries=cfg.command_tries
        )
        self.flight = FlightStateMachine(cfg, target, preflight_only=preflight_only)
        self.preflight = Preflight(cfg, TELEMETRY, signed=link.signed)
        self.pacer = StreamPacer(cfg.setpoint_rate_hz)
        self.timebase = TimeBaseMonitor()
        self.plan_link: PlanLink = plan_link or InProcessPlanLink()
        self.executor = executor
        self.telemetry = VehicleTelemetry(cfg, target.target_ned_m)
        self.recorder = Recorder(target, sink=outputs)
        self.mission = Mission(cfg, target, executor, planner, self.plan_link, self.recorder)
        self.outputs = outputs
        self.setpoints = SetpointCounters()
        self._cmd: Command | None = None  # the command the state machine waits for
        self._final: Command | None = None  # the HOLD/LAND that ends the flight
        self._stop: str | None = None
        self._abort = False
        self._next_flush = -math.inf
        self._sent_wall = 0.0  # real time the newest setpoint's sendto returned
        self._collected_at = 0  # setpoints sent at the collector's last pass
        self.flight.start(clock.now())

    # -- the loop -------------------------------------------------------------------------------
    def request_stop(self, reason: str = "signal") -> None:
        """Ask for a clean stop (safe from a signal handler: sets flags). A second request
        while the first is served ends at once."""
        if self._stop is not None:
            self._abort = True
        self._stop = reason

    @property
    def finished(self) -> bool:
        phase = self.flight.phase
        if self._abort:
            return True
        if phase == Phase.FAILED:  # a failsafe's HOLD is retried until answered
            return self._final is None or not self._final.pending
        return phase == Phase.DONE

    def run(self) -> int:
        automatic = gc.isenabled()
        gc.disable()  # collected by the loop (GC_EVERY)
        try:
            while not self.finished:
                try:
                    self.iterate()
                except Exception as exc:  # noqa: BLE001 - any bug: the failsafe, not a crash
                    self._internal_error(exc)
        finally:
            if automatic:
                gc.enable()
            self.write_outputs()
        return self.flight.exit_code

    def _internal_error(self, exc: Exception) -> None:
        """A bug in the loop: logged with its traceback, then the failsafe (HOLD, or LAND by
        ``failsafes.action``) rather than a silent stream; a second one once failed ends the
        daemon (the autopilot's own offboard-loss failsafe then acts)."""
        if self.flight.phase in (Phase.FAILED, Phase.DONE):
            raise exc
        log.exception("%s: internal error", self.target.name)
        now = self.clock.now()
        detail = f"{type(exc).__name__}: {exc}"
        for action in self.flight.internal_error(self._observe(now), detail):
            self._do(action, now)

    def iterate(self) -> None:
        """Wait for telemetry (or the setpoint timer), answer every datagram waiting, serve the
        planner once the socket is empty, then the timers and the state machine.

        Latency origin: the kernel's arrival stamp of the datagram (SO_TIMESTAMPNS, Linux UDP),
        so that time queued in the socket counts; elsewhere the clock read before the read."""
        now = self.clock.now()
        link = self.link
        deadline = self.pacer.timer_deadline(self.flight.phase.controlled)
        if link.wait(min(deadline - now, 0.02)):
            for _ in range(MAX_DATAGRAMS_PER_ITERATION):
                rx_wall = self.clock.wall()
                msgs = link.recv_one()
                if msgs is None:
                    break
                stamp = link.rx_stamp_s
                if stamp is not None:  # the arrival on the wall clock's time base
                    rx_wall = self.clock.wall() - max(0.0, wall_time() - stamp)
                now = self.clock.now()
                for m in msgs:
                    self._on_message(m, now, rx_wall)
        self._serve_planner()
        self._tick(self.clock.now())
        if self.setpoints.sent != self._collected_at:  # a setpoint just went out: quiet time
            self._collected_at = self.setpoints.sent
            n = self._collected_at
            gc.collect(2 if n % GC_EVERY[2] == 0 else 1 if n % GC_EVERY[1] == 0 else 0)

    def _tick(self, now: float) -> None:
        s = self.session
        s.poll(now)
        if self.flight.phase == Phase.FAILED:
            return  # the HOLD of a failsafe is retried; nothing else happens any more
        s.heartbeat(now)
        ts1 = self.timebase.request(now) if s.vehicle is not None else None
        if ts1 is not None:
            self.link.send(self.link.mav.timesync_encode(0, ts1))
        if self.flight.phase in (Phase.CONFIGURE, Phase.PRESTREAM):  # what preflight misses
            streams, params = self.preflight.due(now, s.params)
            self._request_streams(now, tuple(streams))
            for name in params:
                s.request_param(name)
        for action in self.flight.step(self._observe(now)):
            self._do(action, now)
        deadline = self.pacer.timer_deadline(self.flight.phase.controlled)
        if now >= deadline and self._send_setpoint(now, deadline=deadline):
            est = self.telemetry.estimator
            assert est is not None
            self.recorder.flush_trace(est.state())
        for kind, detail in self.telemetry.new_alarms():
            log.warning(
                "%s: implausible telemetry rejected (%s): %s", self.target.name, kind, detail
            )
        if now >= self._next_flush:
            self._next_flush = now + FLUSH_S
            if self.link.tlog is not None:
                self.link.tlog.flush()
            if self.outputs is not None:
                self.outputs.flush()
                self.outputs.write_progress(self.flight.phase.value, finished=False)

    # -- telemetry in ---------------------------------------------------------------------------
    def _on_message(self, m: Any, now: float, rx_wall: float) -> None:
        v = self.session.vehicle
        if isinstance(m, SAMPLES):
            if v is None or m.system_id != v.system_id or m.component_id != v.component_id:
                if v is not None:  # another vehicle's or component's (behind a router)
                    sender = (m.system_id, m.component_id)
                    self.session.ignored.note(SAMPLE_NAMES[type(m)], sender, "not the autopilot")
                return
            v.frame_t = now
            tel = self.telemetry
            if tel.on_sample(m, now) and tel.ready:
                phase = self.flight.phase
                if phase.controlled:
                    self._on_sample(now, rx_wall)
                if isinstance(m, wire.AttitudeQuaternion) and phase.streaming:
                    est = tel.estimator
                    assert est is not None
                    self.recorder.on_tilt(est.rot_rows[2][2], phase == Phase.FLYING)
            self.preflight.on_frame(SAMPLE_IDS[type(m)], now)  # after the setpoint
            return
        self.session.on_message(m, now)
        if v is None and self.session.vehicle is not None and self.link.last_sender is not None:
            self.link.pin_peer(self.link.last_sender)  # from now on only the autopilot
        v = self.session.vehicle
        if v is None or (m.get_srcSystem(), m.get_srcComponent()) != (v.system_id, v.component_id):
            return
        v.frame_t = now
        kind = m.get_type()
        self.preflight.on_frame(m.get_msgId(), now, m.autopilot if kind == "HEARTBEAT" else None)
        if kind == "EXTENDED_SYS_STATE":
            self.telemetry.landed_state = int(m.landed_state)
        elif kind == "TIMESYNC":
            self._on_timesync(m, now)

    def _on_timesync(self, m: Any, now: float) -> None:
        if m.tc1 == 0:  # the autopilot's request: answer with our clock
            self.link.send(self.link.mav.timesync_encode(int(now * 1e9), m.ts1))
            return
        if not self.timebase.awaits(int(m.ts1)):
            sender = (m.get_srcSystem(), m.get_srcComponent())
            self.session.ignored.note("TIMESYNC", sender, "a reply to someone else's request")
            return
        self.telemetry.on_timesync_reply(
            self.timebase, int(m.ts1), m.tc1 * 1e-9, now, self._vt(now)
        )

    def _on_sample(self, now: float, rx_wall: float) -> None:
        """The setpoint first (from the current plan), then the state, the trace and the
        trigger; the planner works later, once no datagram is waiting."""
        est = self.telemetry.estimator
        assert est is not None
        if self.pacer.sample_due(est.newest_sample_t_s, now) and self._send_setpoint(now):
            self.recorder.on_latency(self._sent_wall - rx_wall)
        comp = self.telemetry.composer  # what the setpoints sent commit the vehicle to
        committed = NOTHING_COMMITTED if comp is None else comp.commitment(self._rtt_s())
        self.mission.after_sample(est.state(), committed)

    def _serve_planner(self) -> None:
        est, f = self.telemetry.estimator, self.flight
        vt = None if est is None or est.newest_sample_t_s is None else self._vt(self.clock.now())
        self.mission.serve(vt, f.scenario_t0 if f.phase == Phase.FLYING else None)

    # -- the state machine's view and actions ---------------------------------------------------
    def _vt(self, now: float) -> float:
        """The vehicle's clock at local ``now``: the controller's time base."""
        est = self.telemetry.estimator
        if est is None or est.newest_sample_t_s is None:
            return now
        return est.vehicle_now(now)

    def _observe(self, now: float) -> Observation:
        s, tel = self.session, self.telemetry
        if tel.take_hover_thrust(s.params):
            log.info("%s: hover thrust %.4f from MPC_THR_HOVER", self.target.name, tel.hover_thrust)
        obs = observe(
            now,
            self._vt(now) if tel.ready else None,
            s,
            tel,
            self.setpoints,
            self._cmd,
            self._stop,
            with_position=self.flight.phase in NEEDS_POSITION,
            divergence_m=self.executor.divergence_m,
            latency_s=self.timebase.one_way_delay_s,
        )
        if self.flight.phase != Phase.PRESTREAM:
            return obs
        cl = self.preflight.check(now, s, tel, self.timebase, self.link.counters, self.setpoints)
        return dataclasses.replace(
            obs,
            preflight_failed=cl.brief(Status.FAIL),
            preflight_waiting=cl.brief(Status.WAIT),
        )

    def _do(self, action: act.Action, now: float) -> None:
        s, tel = self.session, self.telemetry
        if isinstance(action, act.RequestStreams):
            self._request_streams(now)
        elif isinstance(action, act.RequestParam):
            s.request_param(action.name)
        elif isinstance(action, act.StartStream):
            tel.hold_heading()
            self.pacer.start()
        elif isinstance(action, act.StopStream):
            self.pacer.stop()
            self.executor.cancel_handover()
        elif isinstance(action, act.Arm):
            self._cmd = s.arm(now)
        elif isinstance(action, act.SetMode):
            self._cmd = s.set_mode(now, action.mode)
            self._final = self._cmd if action.final else self._final
        elif isinstance(action, act.ConfirmHeartbeat):
            s.request_heartbeat(now)
        elif isinstance(action, act.Failsafe):
            self.recorder.on_failsafe(action, self._t_rel(now))
        elif isinstance(action, act.RecordFinal):
            st = tel.estimator.state() if tel.estimator is not None and tel.ready else None
            self.recorder.on_final(st, self._t_rel(now))
        else:
            assert tel.estimator is not None
            f = self.flight
            self.mission.start(action, tel.estimator, self._vt(now), f.launch_t0, f.scenario_t0)

    def _request_streams(self, now: float, again: tuple[int, ...] | None = None) -> None:
        """Ask for the telemetry (``again``: these streams, whose request timed out)."""
        for msg_id, rate in stream_requests(self.cfg, again):
            cmd = self.session.set_message_interval(now, msg_id, rate, first=again is not None)
            if msg_id in TELEMETRY:
                self.preflight.asked(msg_id, cmd, again=again is not None)

    def _rtt_s(self) -> float:
        """The link's measured round trip (TIMESYNC; 0 until it is known, three replies in)."""
        one_way = self.timebase.one_way_delay_s
        return 0.0 if one_way is None else 2.0 * one_way

    def _t_rel(self, now: float) -> float | None:
        t0 = self.flight.scenario_t0
        return None if t0 is None else self._vt(now) - t0

    # -- setpoints out --------------------------------------------------------------------------
    def _send_setpoint(self, now: float, *, deadline: float | None = None) -> bool:
        """Compose, check and send one SET_ATTITUDE_TARGET (the latency-critical path); False
        if nothing was sent (a rejected setpoint is counted, never sent)."""
        tel, v = self.telemetry, self.session.vehicle
        est, comp = tel.estimator, tel.composer
        assert est is not None and comp is not None and v is not None
        vt = self._vt(now)
        controlled = self.flight.phase.controlled
        res = comp.compose(
            self.executor.reference if controlled else hover,
            vt,
            est.attitude_t_s,
            est.rot_rows,
            tel.yaw_ref_rad,
            delay_s=self._rtt_s(),
        )
        if isinstance(res, Rejected):
            self.setpoints.on_rejected(res.reason)
            log.warning("%s: setpoint not sent: %s", self.target.name, res.reason)
            return False
        sp = res.setpoint
        boot_ms = max(0, int(vt * 1000))
        before = self.link.counters.bytes_out
        self.link.send_values(
            SET_ATTITUDE_TARGET, wire_values(sp, boot_ms, v.system_id, v.component_id)
        )
        self._sent_wall = self.clock.wall()  # the latency's end: the bookkeeping comes after
        self.setpoints.on_sent(self.link.counters.bytes_out - before)
        comp.sent(vt, sp.rates_frd_rad_s)
        self.pacer.sent(now, est.newest_sample_t_s, deadline=deadline)
        est.on_thrust_command(sp.thrust_norm, res.acts_t_s)  # the thrust model's input then
        if controlled:
            f, g = self.flight, est.target_ned_m
            t = self.recorder.trace_time(vt, f.scenario_t0, f.launch_t0)
            goal = (float(g[0]), float(g[1]), float(g[2]))
            self.recorder.on_setpoint(res, t, self.executor.modes(), goal)
        return True

    # -- results --------------------------------------------------------------------------------
    def checklist(self) -> Checklist:
        """The preflight checklist: the verdict the flight took, else as things stand now."""
        if self.preflight.checklist is not None:
            return self.preflight.checklist
        s, now = self.session, self.clock.now()
        return self.preflight.check(
            now, s, self.telemetry, self.timebase, self.link.counters, self.setpoints
        )

    def result(self) -> FlightResult:
        return flight_result(
            self.recorder,
            self.flight,
            self.setpoints,
            self.plan_link,
            self.telemetry,
            self.timebase,
            dataclasses.asdict(self.link.counters),
            [t for _, _, t in self.session.statustexts],
            self.executor,
        )

    def write_outputs(self) -> None:
        if self.outputs is not None:
            self.outputs.write_result(self.result())
            self.outputs.write_progress(self.flight.phase.value, finished=True)
            self.outputs.close()
