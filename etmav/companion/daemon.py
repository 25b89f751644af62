"""The offboard companion daemon's shell: the one part of :mod:`etmav.companion` that owns the
link, the session and the clock, and carries out what the pure parts
(:class:`~etmav.companion.parts.VehicleParts`) decide.

One loop, one thread. A telemetry sample feeds the estimate and, when the pacer says so, a
setpoint goes out from the current plan before anything else happens (the latency-critical
path); the trigger runs after the send, the planner once no datagram is waiting, so a solve never
delays a sample. Then the flight state machine looks at an observation and returns actions.
Local time paces the stream and measures staleness; the controller runs on the vehicle's clock.
"""

from __future__ import annotations

import gc
import logging
import math
from dataclasses import dataclass
from typing import Any

from etmav.companion import actions as act
from etmav.companion.executor import AxisExecutor
from etmav.companion.observation import Observation, Phase
from etmav.companion.outputs import OutputsWriter
from etmav.companion.parts import VehicleParts
from etmav.companion.planner import AxisPlanner
from etmav.companion.preflight import Checklist
from etmav.companion.recorder import FlightResult
from etmav.companion.setpoint import SET_ATTITUDE_TARGET
from etmav.companion.telemetry import SAMPLE_NAMES, SAMPLES, TELEMETRY, stream_requests
from etmav.core.clock import Clock, wall_time
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget
from etmav.mav.link import Link
from etmav.mav.session import Command, Px4Session
from etmav.scheduler.plan_link import PlanLink

log = logging.getLogger("etmav.companion.daemon")

#: The tlog and the outputs are handed to the file thread this often (s, local clock).
FLUSH_S = 1.0
#: how often AUTOPILOT_VERSION is asked for again until it came (``expected_uid``)
UID_RETRY_S = 1.0
#: The collector runs right after a setpoint (the next is a period away), not on an allocation
#: in the telemetry-to-setpoint path (automatic: 0.1 ms passes 10 times a second, 1.1 ms ones
#: every 5 s): the youngest generation each time, the middle one every GC_EVERY[1] setpoints,
#: the oldest (only what came after :func:`gc.freeze`) every GC_EVERY[2].
GC_EVERY = (1, 50, 500)
MAX_DATAGRAMS_PER_ITERATION = 64


@dataclass(frozen=True)
class ExpectedAutopilot:
    """Which autopilot to fly: its system id (None: the first PX4 heard) and its
    AUTOPILOT_VERSION uid (None: any; else the preflight refuses another, such as a simulator
    left over from another run on the same ports)."""

    system_id: int | None = None
    uid: int | None = None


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
        autopilot: ExpectedAutopilot = ExpectedAutopilot(),
        preflight_only: bool = False,
    ) -> None:
        self.cfg, self.target, self.link, self.clock = cfg, target, link, clock
        self.session = Px4Session(
            link.mav, link.send, target_system=autopilot.system_id, tries=cfg.command_tries
        )
        self.parts = p = VehicleParts.build(
            cfg,
            target,
            executor=executor,
            planner=planner,
            plan_link=plan_link,
            outputs=outputs,
            signed=link.signed,
            preflight_only=preflight_only,
            expected_uid=autopilot.uid,
        )
        self._uid_next = -math.inf  # when to ask for AUTOPILOT_VERSION again
        self.flight, self.telemetry, self.outputs = p.flight, p.telemetry, outputs
        self._cmd: Command | None = None  # the command the state machine waits for
        self._final: Command | None = None  # the HOLD/LAND that ends the flight
        self._stop: str | None = None
        self._last: Observation | None = None  # the newest observation (for the progress file)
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
            self.link.release()  # the loop is over: the line goes before the files are written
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
        deadline = self.parts.pacer.timer_deadline(self.flight.phase.controlled)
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
        self.parts.serve_planner(self.clock.now())
        self._tick(self.clock.now())
        if self.parts.setpoints.sent != self._collected_at:  # a setpoint just went out: quiet
            self._collected_at = self.parts.setpoints.sent
            n = self._collected_at
            gc.collect(2 if n % GC_EVERY[2] == 0 else 1 if n % GC_EVERY[1] == 0 else 0)
            self._flush(self.clock.now(), quiet=True)
        else:
            self._flush(self.clock.now(), quiet=not self.parts.pacer.streaming)

    def _flush(self, now: float, *, quiet: bool) -> None:
        """The files' rows and frames to the file thread, every ``FLUSH_S``: while streaming, in
        the quiet time after a setpoint (its writes done before the next sample), unless no
        setpoint went out for another ``FLUSH_S``."""
        if now < self._next_flush or (not quiet and now < self._next_flush + FLUSH_S):
            return
        self._next_flush = now + FLUSH_S
        if self.link.tlog is not None:
            self.link.tlog.flush()
        if self.outputs is not None:
            self.outputs.flush()
            obs = self._last
            self.outputs.write_progress(
                self.flight.phase.value,
                finished=False,
                target_error_m=None if obs is None else obs.target_error_m,
                speed_m_s=None if obs is None else obs.speed_m_s,
                signing_timestamp=self.link.signing_timestamp,
            )

    def _tick(self, now: float) -> None:
        s = self.session
        s.poll(now)
        if self.flight.phase == Phase.FAILED:
            return  # the HOLD of a failsafe is retried; nothing else happens any more
        s.heartbeat(now)
        p = self.parts
        ts1 = p.timebase.request(now) if s.vehicle is not None else None
        if ts1 is not None:
            self.link.send(self.link.mav.timesync_encode(0, ts1))
        if self.flight.phase in (Phase.CONFIGURE, Phase.PRESTREAM):  # what preflight misses
            streams, params = p.preflight.due(now, s.params)
            self._request_streams(now, tuple(streams))
            for name in params:
                s.request_param(name)
            unknown = p.preflight.expected_uid is not None and s.autopilot_uid is None
            if unknown and now >= self._uid_next and s.vehicle is not None:
                self._uid_next = now + UID_RETRY_S
                s.request_autopilot_version(now)
        obs = self._observe(now)
        self._last = obs
        for action in self.flight.step(obs):
            self._do(action, now)
        deadline = p.pacer.timer_deadline(self.flight.phase.controlled)
        if now >= deadline and self._send_setpoint(now, deadline=deadline):
            est = self.telemetry.estimator
            assert est is not None
            p.recorder.flush_trace(est.state())
        for kind, detail in self.telemetry.new_alarms():
            log.warning(
                "%s: implausible telemetry rejected (%s): %s", self.target.name, kind, detail
            )

    # -- telemetry in ---------------------------------------------------------------------------
    def _on_message(self, m: Any, now: float, rx_wall: float) -> None:
        s, v = self.session, self.session.vehicle
        if isinstance(m, SAMPLES):
            if v is None or m.system_id != v.system_id or m.component_id != v.component_id:
                if v is not None:  # another vehicle's or component's (behind a router)
                    sender = (m.system_id, m.component_id)
                    s.ignored.note(SAMPLE_NAMES[type(m)], sender, "not the autopilot")
                return
            v.frame_t = now
            taken = self.telemetry.on_sample(m, now) and self.telemetry.ready
            if taken and self.flight.phase.controlled:
                self._on_sample(now, rx_wall)
            self.parts.sample_done(m, now, taken=taken)  # after the setpoint
            return
        s.on_message(m, now)
        if v is None and s.vehicle is not None and self.link.last_sender is not None:
            self.link.pin_peer(self.link.last_sender)  # from now on only the autopilot
        v = s.vehicle
        if v is None or (m.get_srcSystem(), m.get_srcComponent()) != (v.system_id, v.component_id):
            return
        v.frame_t = now
        kind = m.get_type()
        self.parts.preflight.on_frame(
            m.get_msgId(), now, m.autopilot if kind == "HEARTBEAT" else None
        )
        if kind == "EXTENDED_SYS_STATE":
            self.telemetry.landed_state = int(m.landed_state)
        elif kind == "ESTIMATOR_STATUS":
            self.parts.preflight.on_estimator_status(
                m.flags, m.pos_horiz_accuracy, m.pos_vert_accuracy
            )
        elif kind == "TIMESYNC":
            self._on_timesync(m, now)

    def _on_timesync(self, m: Any, now: float) -> None:
        if m.tc1 == 0:  # the autopilot's request: answer with our clock
            self.link.send(self.link.mav.timesync_encode(int(now * 1e9), m.ts1))
            return
        tb = self.parts.timebase
        if not tb.awaits(int(m.ts1)):
            sender = (m.get_srcSystem(), m.get_srcComponent())
            self.session.ignored.note("TIMESYNC", sender, "a reply to someone else's request")
            return
        vt = self.parts.vehicle_now(now)
        self.telemetry.on_timesync_reply(tb, int(m.ts1), m.tc1 * 1e-9, now, vt)

    def _on_sample(self, now: float, rx_wall: float) -> None:
        """The setpoint first (from the current plan), then the trace and the trigger; the
        planner works later, once no datagram is waiting."""
        p = self.parts
        est = self.telemetry.estimator
        assert est is not None
        if p.pacer.sample_due(est.newest_sample_t_s, now) and self._send_setpoint(now):
            p.recorder.on_latency(self._sent_wall - rx_wall)
        p.after_sample()

    # -- the state machine's actions ------------------------------------------------------------
    def _do(self, action: act.Action, now: float) -> None:
        s = self.session
        if isinstance(action, act.RequestStreams):
            self._request_streams(now)
        elif isinstance(action, act.RequestParam):
            s.request_param(action.name)
        elif isinstance(action, act.Arm):
            self._cmd = s.arm(now)
        elif isinstance(action, act.SetMode):
            self._cmd = s.set_mode(now, action.mode)
            self._final = self._cmd if action.final else self._final
        elif isinstance(action, act.ConfirmHeartbeat):
            s.request_heartbeat(now)
        else:
            self.parts.carry_out(action, now)

    def _request_streams(self, now: float, again: tuple[int, ...] | None = None) -> None:
        """Ask for the telemetry (``again``: these streams, whose request timed out)."""
        for msg_id, rate in stream_requests(self.cfg, again):
            cmd = self.session.set_message_interval(now, msg_id, rate, first=again is not None)
            if msg_id in TELEMETRY:
                self.parts.preflight.asked(msg_id, cmd, again=again is not None)

    def _observe(self, now: float) -> Observation:
        return self.parts.observe(now, self.session, self._cmd, self._stop, self.link.counters)

    # -- setpoints out --------------------------------------------------------------------------
    def _send_setpoint(self, now: float, *, deadline: float | None = None) -> bool:
        """One SET_ATTITUDE_TARGET out (the latency-critical path); False if none was sent."""
        p, v = self.parts, self.session.vehicle
        assert v is not None
        values = p.stream.compose(p.vehicle_now(now), p.rtt_s(), (v.system_id, v.component_id))
        if values is None:
            return False
        before = self.link.counters.bytes_out
        self.link.send_values(SET_ATTITUDE_TARGET, values)
        self._sent_wall = self.clock.wall()  # the latency's end: the bookkeeping comes after
        p.stream.sent(now, self.link.counters.bytes_out - before, deadline=deadline)
        return True

    # -- results --------------------------------------------------------------------------------
    def checklist(self) -> Checklist:
        """The preflight checklist: the verdict the flight took, else as things stand now."""
        cl = self.parts.preflight.checklist
        if cl is not None:
            return cl
        return self.parts.check(self.clock.now(), self.session, self.link.counters)

    def result(self) -> FlightResult:
        texts = [t for _, _, t in self.session.statustexts]
        return self.parts.result(self.link.counters, texts)

    def write_outputs(self) -> None:
        if self.outputs is not None:
            self.outputs.write_result(self.result())
            self.outputs.write_progress(
                self.flight.phase.value,
                finished=True,
                signing_timestamp=self.link.signing_timestamp,
            )
            self.outputs.close()
