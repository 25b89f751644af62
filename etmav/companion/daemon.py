"""The offboard companion daemon: telemetry in, event-triggered MPC per axis, body-rate and thrust
setpoints (SET_ATTITUDE_TARGET) out, for one PX4 vehicle.

One loop, one thread. Every telemetry sample feeds the estimator and the executors' trigger; the
setpoint stream runs at ``setpoint.rate_hz`` from the newest sample (a sample 0.9 period newer on
the vehicle's clock than the last one answered; a timer when samples are late) and never waits
for the planner: when a trigger fires, the setpoint of that sample is sent from the old plan
first, and the planner solves once no datagram is waiting, then the executor accepts the new
plan. The hot path (datagram in, setpoint out) decodes only the three sample messages, with
:mod:`etmav.mav.fast`; messages nobody reads are logged to the tlog, not parsed.

Planner and executor are separate objects that talk only through :class:`PlanLink`, an in-process
channel that counts every plan and event-report message, so that a scheduler can account for them
and move the planner elsewhere.

Phases: ``connect`` (wait for the autopilot's heartbeat) -> ``configure`` (SET_MESSAGE_INTERVAL,
MPC_THR_HOVER, first telemetry) -> ``prestream`` (setpoints for ``session.prestream_s``) ->
``arming`` (if disarmed) -> ``engaging`` (DO_SET_MODE OFFBOARD) -> ``takeoff`` (ground spawns: fly
to the start point) -> ``flying`` (the scenario) -> ``ending`` (HOLD or LAND) -> ``done``; any
failsafe ends in ``failed``.

Failsafes: stale telemetry -> stop streaming, command HOLD (retried until answered), exit 1; no
heartbeat -> the same; the mode changed away from OFFBOARD by someone else -> relinquish (stop
streaming, log, no commands), exit 1; a non-finite or out-of-limit setpoint is never sent (three in
a row -> HOLD); :meth:`Daemon.request_stop` (SIGINT/SIGTERM) -> HOLD or LAND, exit 0. Every
mode command that ends the flight (HOLD, LAND, a failsafe's HOLD) stops the setpoint stream
first: no SET_ATTITUDE_TARGET follows it.

Time: the local clock paces the stream and measures staleness; the controller (plans, trigger,
scenario length) runs on the vehicle's clock, read from the telemetry's time stamps through the
least-latency offset (:meth:`etmav.vehicle.estimation.StateEstimator.vehicle_now`), so a sped-up or
drifting autopilot clock stretches nothing. A random initial state is flown into along a
quintic (``launch``) because PX4 holds a vehicle still until OFFBOARD engages.
"""

from __future__ import annotations

import cmath
import csv
import json
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from etmav.control.controller import EventReport, EventTriggeredController, Plan
from etmav.control.quintic import QuinticReference
from etmav.core.clock import wall_time
from etmav.core.daemon_config import DaemonConfig
from etmav.mav import wire
from etmav.mav.link import Link
from etmav.mav.session import Px4Session
from etmav.vehicle.estimation import AXES, StateEstimator, StateSample
from etmav.vehicle.flatness import InputTransform, tilt_rad

log = logging.getLogger("etmav.companion.daemon")

#: SET_ATTITUDE_TARGET type_mask: ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE (body rates + thrust).
TYPE_MASK_RATES_THRUST = 128
#: MAV_LANDED_STATE_ON_GROUND
LANDED_ON_GROUND = 1
#: A sample sends a setpoint when it is this many periods newer (on the vehicle's clock, where
#: the telemetry streams are periodic whatever the delivery jitter) than the sample behind the
#: last setpoint, and at least SAMPLE_MIN_GAP_PERIODS passed locally (a burst of late samples
#: cannot double the rate): the stream keeps the configured rate, each setpoint answering the
#: newest sample. The timer sends one when TIMER_FALLBACK_PERIODS passed without a sample.
SAMPLE_SEND_PERIODS = 0.9
SAMPLE_MIN_GAP_PERIODS = 0.5
TIMER_FALLBACK_PERIODS = 1.25
#: TIMESYNC's offset and the telemetry's least-latency offset may differ by this much (local s)
#: before an alarm (see :meth:`Daemon._on_timesync_reply`).
TIMESYNC_ALARM_S = 0.05
#: The tlog is written through a buffer and flushed this often (s, local clock).
TLOG_FLUSH_S = 1.0
#: Datagrams handled per loop iteration before the timers are looked at again.
MAX_DATAGRAMS_PER_ITERATION = 64
#: Streams of PX4's onboard profile the daemon does not use: turned off to spare the link and
#: the parser (message id: name).
UNUSED_STREAMS = {
    30: "ATTITUDE",
    33: "GLOBAL_POSITION_INT",
    331: "ODOMETRY",
    141: "ALTITUDE",
    74: "VFR_HUD",
    83: "ATTITUDE_TARGET",
    24: "GPS_RAW_INT",
}
#: Telemetry the daemon asks for (message id: name) and PX4's onboard defaults (Hz).
TELEMETRY = {
    32: "LOCAL_POSITION_NED",
    31: "ATTITUDE_QUATERNION",
    105: "HIGHRES_IMU",
    245: "EXTENDED_SYS_STATE",
}
#: Decoded by pymavlink: what the session and the daemon read besides (HEARTBEAT, PARAM_VALUE,
#: COMMAND_ACK, TIMESYNC, EXTENDED_SYS_STATE, STATUSTEXT). Everything else is logged, not parsed.
WANTED_IDS = frozenset({0, 22, 77, 111, 245, 253})


_LEAN_KINDS = {
    wire.LocalPositionNed: "LOCAL_POSITION_NED",
    wire.AttitudeQuaternion: "ATTITUDE_QUATERNION",
    wire.HighresImu: "HIGHRES_IMU",
}
_SET_ATTITUDE_TARGET = wire.spec("SET_ATTITUDE_TARGET")
_ZERO_REFERENCE = [(0.0, 0.0, 0.0, 0.0)] * 3  # hover: before a plan exists
_IDENTITY_Q = [1.0, 0.0, 0.0, 0.0]  # ignored (type_mask 128), but a valid quaternion

# ----------------------------------------------------------------------------------------------
# configuration


# ----------------------------------------------------------------------------------------------
# planner <-> executor


@dataclass
class LinkAccount:
    messages: int = 0
    bytes: int = 0


class PlanLink:
    """The plan link between the planner and the executors, in one process: a mailbox each way
    that counts every message (and its size as a compact JSON document would have)."""

    def __init__(self) -> None:
        self.plans = LinkAccount()
        self.reports = LinkAccount()
        self._to_planner: list[tuple[int, EventReport]] = []
        self._to_executor: list[tuple[int, Plan]] = []

    def send_report(self, axis: int, report: EventReport) -> None:
        self.reports.messages += 1
        self.reports.bytes += len(
            json.dumps([axis, report.plan_seq, report.t, report.x, report.reason])
        )
        self._to_planner.append((axis, report))

    def send_plan(self, axis: int, plan: Plan) -> None:
        self.plans.messages += 1
        self.plans.bytes += len(
            json.dumps([axis, plan.seq, plan.t0, plan.q, plan.p, plan.x_hat, plan.eta])
        )
        self._to_executor.append((axis, plan))

    def reports_for_planner(self) -> list[tuple[int, EventReport]]:
        out, self._to_planner = self._to_planner, []
        return out

    def plans_for_executor(self) -> list[tuple[int, Plan]]:
        out, self._to_executor = self._to_executor, []
        return out


class AxisPlanner:
    """The planner side for the three axes: one :class:`Planner` per axis, solving only at events."""

    def __init__(self, cfg: DaemonConfig) -> None:
        self.planners = []
        self.executors = []
        for jerk in cfg.max_jerk_m_s3:
            ctl = EventTriggeredController.triple_integrator(cfg.controller, jerk)
            self.planners.append(ctl.planner)
            self.executors.append(ctl.executor)
        self.mode_before: list[int] = [0, 0, 0]

    def plan(self, axis: int, t: float, x: np.ndarray) -> Plan:
        return self.planners[axis].plan(t, x)


class PlanEvaluator:
    """Exact evaluation of one plan's x*(τ) and u*(τ) in plain floats: the executor's hot path.

    A minimum-time plan is integrated arc by arc (constant jerk), an LQR plan is expanded in the
    closed loop's eigenvectors once, so each call costs microseconds instead of numpy's tens.
    Same semantics as :meth:`etmav.control.controller.Plan.state_at` / ``input_at`` (tested against it).
    """

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.t0 = plan.t0
        self.eta = plan.eta
        traj = plan.trajectory
        self.kind = traj.kind
        if self.kind == "mintime":
            sol = traj.solution  # type: ignore[attr-defined]
            starts = (0.0, *sol.switch_times)
            ends = (*sol.switch_times, sol.duration)
            p, v, a = (float(c) for c in sol.x0)
            self._arcs: list[tuple[float, float, float, float, float]] = []
            for t0, t1, j in zip(starts, ends, sol.jerk, strict=True):
                self._arcs.append((t0, p, v, a, float(j)))
                dt = t1 - t0
                p, v, a = (
                    p + dt * (v + dt * (0.5 * a + dt * (j / 6.0))),
                    v + dt * (a + dt * (0.5 * j)),
                    a + dt * j,
                )
            self._duration = float(sol.duration)
            self._end = (p, v, a)
        elif self.kind == "lqr":
            gain = traj.gain  # type: ignore[attr-defined]
            lams, vecs = np.linalg.eig(gain.closed_loop)
            coeffs = np.linalg.solve(vecs, np.asarray(traj.x_hat, dtype=complex))
            self._modes = [
                (complex(lams[k]), [complex(vecs[i, k] * coeffs[k]) for i in range(3)])
                for k in range(3)
            ]
            self._k = [float(v) for v in np.asarray(gain.K).reshape(-1)]

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(p, v, a, u) at time t (τ = t − t0)."""
        tau = t - self.t0
        if self.kind == "mintime":
            if tau >= self._duration:
                p, v, a = self._end
                return p, v, a, 0.0
            tau = max(tau, 0.0)
            arc = self._arcs[0]
            for cand in self._arcs:
                if cand[0] <= tau:
                    arc = cand
                else:
                    break
            t0, p, v, a, j = arc
            dt = tau - t0
            return (
                p + dt * (v + dt * (0.5 * a + dt * (j / 6.0))),
                v + dt * (a + dt * (0.5 * j)),
                a + dt * j,
                j,
            )
        if self.kind == "lqr":
            x0 = x1 = x2 = 0.0
            for lam, w in self._modes:
                e = cmath.exp(lam * tau)
                x0 += (e * w[0]).real
                x1 += (e * w[1]).real
                x2 += (e * w[2]).real
            k = self._k
            return x0, x1, x2, -(k[0] * x0 + k[1] * x1 + k[2] * x2)
        x = self.plan.state_at(t)
        u = self.plan.input_at(t)
        return float(x[0]), float(x[1]), float(x[2]), float(np.asarray(u).reshape(-1)[0])


# ----------------------------------------------------------------------------------------------
# the daemon


@dataclass(frozen=True)
class DaemonTarget:
    """What to fly: the vehicle's name and target (NED), the scenario's length and how it starts.

    ``start_ned_m``: a ground spawn takes off to this point first. ``initial_state``: the
    scenario starts at this (p, v, a) NED (rows p, v, a), reached by a launch of ``launch_s``
    along a quintic from wherever the vehicle is when OFFBOARD engages (PX4 keeps a vehicle in
    HOLD until then, so a random initial velocity and acceleration must be flown into).
    """

    name: str
    target_ned_m: tuple[float, float, float]
    start_ned_m: tuple[float, float, float] | None = None
    duration_s: float = 12.0
    initial_state: tuple[tuple[float, float, float], ...] | None = None
    launch_s: float = 3.0


CONTROLLED = ("takeoff", "launch", "flying")
STREAMING = ("prestream", "arming", "engaging", "takeoff", "launch", "flying", "ending")


class Daemon:
    """One vehicle's companion loop. ``clock`` gives local seconds (``now()``) and, optionally,
    real seconds (``wall()``) for the latency statistics."""

    def __init__(
        self,
        cfg: DaemonConfig,
        target: DaemonTarget,
        link: Link,
        clock: Any,
        *,
        target_system: int | None = None,
        out_dir: str | Path | None = None,
    ) -> None:
        self.cfg = cfg
        self.target = target
        self.link = link
        self.clock = clock
        self._wall: Callable[[], float] = getattr(clock, "wall", clock.now)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.session = Px4Session(
            link.mav, link.send, target_system=target_system, on_mode_change=self._on_mode_change
        )
        self.phase = "connect"
        self.phase_t = clock.now()
        self.exit_code = 0
        self.message = ""
        self.period_s = 1.0 / cfg.setpoint_rate_hz
        self.hover_thrust = cfg.hover_thrust
        self.estimator: StateEstimator | None = None
        self.transform: InputTransform | None = None
        self.axes = AxisPlanner(cfg)
        self.plan_link = PlanLink()
        self.events: list[dict[str, Any]] = []
        self.failsafes: list[dict[str, Any]] = []
        self.trace: list[tuple[float, ...]] = []
        self.latencies_s: list[float] = []
        self.setpoints_sent = 0
        self.setpoints_rejected = 0
        self._rejected_in_row = 0
        self.max_tilt_deg = 0.0  # over the whole controlled flight (take-off, launch, scenario)
        self.max_tilt_flying_deg = 0.0  # over the scenario only
        self._awaiting_plan: set[int] = set()  # axes whose event report the planner has not served
        self._next_flush = -math.inf
        self.landed_state = 0
        self.final: dict[str, float] = {}
        self._last_sp_t = -math.inf
        self._last_sp_sample_t = -math.inf  # vehicle time of the newest sample at the last send
        self._streaming = False
        self._t0: float | None = None  # start of the scenario (flying phase)
        self._yaw_ref: float | None = None
        self._leaving = False
        self._stop_reason: str | None = None
        self._abort = False
        self._fail_cmd: Any = None
        self._end_cmd: Any = None
        self._cmd: Any = None
        self._timesync_sent: dict[int, float] = {}
        self.timesync_disagreement_s: float | None = None
        self.time_alarms: list[dict[str, Any]] = []
        self._time_alarm = False
        self._next_timesync = -math.inf
        self._telemetry_requested = False
        self._param_next = -math.inf
        self._launch: list[QuinticReference] | None = None
        self.initial_measured: list[list[float]] | None = None
        self._first_plans: list[Plan | None] = [None, None, None]
        self._evals: list[PlanEvaluator | None] = [None, None, None]
        self._pending_trace: tuple[Any, ...] | None = None
        self.first_plan_deviation_m = [0.0, 0.0, 0.0]

    # -- public ---------------------------------------------------------------------------------
    def request_stop(self, reason: str = "signal") -> None:
        """Ask for a clean stop (from a signal handler: only sets flags). A second request while
        the first is being served ends at once."""
        if self._stop_reason is not None:
            self._abort = True
        self._stop_reason = reason

    @property
    def finished(self) -> bool:
        if self._abort:
            return True
        if self.phase == "failed":
            # after a failsafe, keep retrying HOLD until the autopilot answers (or gives up)
            return self._fail_cmd is None or not self._fail_cmd.pending
        return self.phase == "done"

    def run(self) -> int:
        try:
            while not self.finished:
                self.iterate()
        finally:
            self.write_outputs()
        return self.exit_code

    def iterate(self) -> None:
        """Wait for telemetry (or the setpoint timer), answer every datagram waiting, then serve
        the planner (only once the socket is empty: a solve never delays a pending sample), then
        the timers.

        Latency origin (``latencies_s``): the kernel's arrival stamp of the datagram
        (SO_TIMESTAMPNS, Linux UDP), so that time spent queued in the socket counts; where the
        link has no arrival stamps (other systems, serial), the clock read just before the read.
        """
        now = self.clock.now()
        wait = min(self._next_setpoint_due() - now, 0.02)
        link = self.link
        if link.wait(wait):
            for _ in range(MAX_DATAGRAMS_PER_ITERATION):
                rx_wall = self._wall()
                msgs = link.recv_one()
                if msgs is None:
                    break
                stamp = getattr(link, "rx_stamp_s", None)
                if stamp is not None:
                    # the arrival on the same time base as _wall(): minus the time queued
                    rx_wall = self._wall() - max(0.0, wall_time() - stamp)
                now = self.clock.now()
                for m in msgs:
                    self._on_message(m, now, rx_wall)
        self._serve_planner()
        self._tick(self.clock.now())

    # -- phases ---------------------------------------------------------------------------------
    def _set_phase(self, phase: str, now: float) -> None:
        log.info("%s: phase %s -> %s", self.target.name, self.phase, phase)
        self.phase = phase
        self.phase_t = now

    def _fail(self, now: float, kind: str, detail: str, *, hold: bool) -> None:
        t = self._vt(now) - self._t0 if self._t0 is not None else None
        self.failsafes.append({"t": t, "kind": kind, "detail": detail, "phase": self.phase})
        log.error("%s: failsafe %s: %s", self.target.name, kind, detail)
        self._streaming = False
        if hold and self.session.vehicle is not None:
            self._leaving = True
            self._fail_cmd = self.session.set_mode(now, "HOLD")
        self.exit_code = 1
        self.message = f"{kind}: {detail}"
        self._record_final(now)
        self._set_phase("failed", now)

    def _on_mode_change(self, now: float, old: str, new: str) -> None:
        if (
            old == "OFFBOARD"
            and new != "OFFBOARD"
            and not self._leaving
            and self.phase in STREAMING
        ):
            # Someone else (a pilot, a ground station, a PX4 failsafe) took the vehicle: let go.
            self._fail(
                now,
                "mode_changed",
                f"mode changed to {new} by someone else: control relinquished",
                hold=False,
            )

    def _vt(self, now: float) -> float:
        """The vehicle's clock at local time ``now``: the controller's time base."""
        est = self.estimator
        if est is None or est.newest_sample_t_s is None:
            return now
        return est.vehicle_now(now)

    def _next_setpoint_due(self) -> float:
        """The timer's deadline: a fallback for late telemetry (samples normally drive the stream,
        so that each setpoint answers the newest sample)."""
        if not self._streaming:
            return math.inf
        # before the controller runs (prestream, arming, engaging) the timer is the stream
        periods = TIMER_FALLBACK_PERIODS if self.phase in CONTROLLED else 1.0
        return self._last_sp_t + periods * self.period_s

    def _tick(self, now: float) -> None:
        s = self.session
        if self.phase == "failed":
            s.poll(now)  # the HOLD of a failsafe is retried; nothing else happens any more
            return
        s.heartbeat(now)
        s.poll(now)
        if s.vehicle is not None and now >= self._next_timesync:
            self._next_timesync = now + 1.0
            ns = int(now * 1e9)
            self._timesync_sent[ns] = now
            if len(self._timesync_sent) > 8:
                self._timesync_sent.pop(next(iter(self._timesync_sent)))
            self.link.send(self.link.mav.timesync_encode(0, ns))
        if self._stop_reason is not None and self.phase not in ("ending", "done"):
            self._end(now, self.cfg.signal_action, f"stop requested ({self._stop_reason})")
        if (
            s.vehicle is not None
            and self.phase != "connect"
            and s.heartbeat_age(now) > self.cfg.heartbeat_timeout_s
        ):
            if self.phase == "ending":
                self._set_phase("done", now)
                return
            self._fail(
                now, "heartbeat_lost", f"no heartbeat for {s.heartbeat_age(now):.1f} s", hold=True
            )
            return
        est = self.estimator
        if (
            est is not None
            and self.phase in STREAMING
            and self.phase != "ending"
            and est.is_stale(now)
        ):
            age = est.position_age_s(now)
            self._fail(now, "telemetry_stale", f"newest position sample {age:.2f} s old", hold=True)
            return
        getattr(self, f"_phase_{self.phase}")(now)
        due = self._next_setpoint_due()
        if self._streaming and now >= due and self._send_setpoint(now):
            if now - due < self.period_s:
                self._last_sp_t = due  # keep the timer's grid: a late wake-up is not carried on
            if self._pending_trace is not None:
                self._record_trace(self.estimator.state())  # type: ignore[union-attr]
        tlog = getattr(self.link, "tlog", None)
        if tlog is not None and now >= self._next_flush:
            self._next_flush = now + TLOG_FLUSH_S
            tlog.flush()

    def _phase_connect(self, now: float) -> None:
        s = self.session
        if s.vehicle is None:
            if now - self.phase_t > self.cfg.connect_timeout_s:
                self._fail(
                    now,
                    "no_autopilot",
                    f"no PX4 heartbeat on {getattr(self.link, 'url', 'the link')} within "
                    f"{self.cfg.connect_timeout_s:g} s (is the autopilot running, is this its "
                    "port, does --system-id match?)",
                    hold=False,
                )
            return
        for msg_id, name in TELEMETRY.items():
            rate = dict(self.cfg.telemetry_rates_hz)[name]
            s.set_message_interval(now, msg_id, rate)
        if self.cfg.unused_streams_off:
            for msg_id in UNUSED_STREAMS:
                s.set_message_interval(now, msg_id, 0.0)
        self._set_phase("configure", now)

    def _phase_configure(self, now: float) -> None:
        s = self.session
        if self.hover_thrust is None:
            if "MPC_THR_HOVER" in s.params:
                self.hover_thrust = float(s.params["MPC_THR_HOVER"])
                log.info(
                    "%s: hover thrust %.4f from MPC_THR_HOVER", self.target.name, self.hover_thrust
                )
            elif now >= self._param_next:
                self._param_next = now + 0.5
                s.request_param("MPC_THR_HOVER")
        if self.hover_thrust is not None and self.estimator is None:
            self._make_estimator()
        if self.estimator is not None and self.estimator.ready:
            self._yaw_ref = self.estimator.yaw_rad
            self._streaming = True
            self._set_phase("prestream", now)
        elif now - self.phase_t > self.cfg.connect_timeout_s:
            missing = (
                "MPC_THR_HOVER" if self.hover_thrust is None else "position and attitude telemetry"
            )
            self._fail(
                now,
                "no_telemetry",
                f"no {missing} within {self.cfg.connect_timeout_s:g} s",
                hold=False,
            )

    def _phase_prestream(self, now: float) -> None:
        if now - self.phase_t < self.cfg.prestream_s or self.setpoints_sent < 2:
            return
        v = self.session.vehicle
        assert v is not None
        if v.mode == "OFFBOARD" and v.armed:
            self._engaged(now)
        elif not v.armed:
            self._cmd = self.session.arm(now)
            self._set_phase("arming", now)
        else:
            self._cmd = self.session.set_mode(now, "OFFBOARD")
            self._set_phase("engaging", now)

    def _phase_arming(self, now: float) -> None:
        if self._cmd.pending:
            return
        if not self._cmd.accepted:
            self._fail(now, "arm_refused", self._cmd.describe(), hold=False)
            return
        self._cmd = self.session.set_mode(now, "OFFBOARD")
        self._set_phase("engaging", now)

    def _phase_engaging(self, now: float) -> None:
        if self._cmd.pending:
            return
        if not self._cmd.accepted:
            self._fail(now, "offboard_refused", self._cmd.describe(), hold=False)
            return
        self._engaged(now)

    def _engaged(self, now: float) -> None:
        est = self.estimator
        assert est is not None
        st = est.state()
        on_ground = self.landed_state == LANDED_ON_GROUND
        if self.target.start_ned_m is not None and (on_ground or st.pos_ned_m[2] > -0.3):
            self._start_plans(now, self.target.start_ned_m)
            self._set_phase("takeoff", now)
        else:
            self._after_takeoff(now)

    def _after_takeoff(self, now: float) -> None:
        if self.target.initial_state is None:
            self._start_scenario(now)
            return
        est = self.estimator
        assert est is not None
        st = est.state()
        start = np.vstack([st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2])
        end = np.asarray(self.target.initial_state, dtype=float)
        self._launch = [
            QuinticReference(self._vt(now), self.target.launch_s, start[:, i], end[:, i])
            for i in range(3)
        ]
        est.target_ned_m = np.zeros(3)
        self._set_phase("launch", now)

    def _phase_launch(self, now: float) -> None:
        assert self._launch is not None
        if self._vt(now) - self._launch[0].t0 >= self.target.launch_s:
            self._launch = None
            self._start_scenario(now)

    def _start_plans(self, now: float, target: tuple[float, float, float]) -> None:
        est = self.estimator
        assert est is not None
        est.target_ned_m = np.asarray(target, dtype=float)
        vt = self._vt(now)
        st = est.state(vt)
        for i, ex in enumerate(self.axes.executors):
            plan = self.axes.plan(i, vt, st.x[i])
            self.plan_link.send_plan(i, plan)
            self.axes.mode_before[i] = plan.q
        self._accept_plans()

    def _accept_plans(self) -> None:
        """The executor side of the plan link: take every plan that arrived."""
        for i, plan in self.plan_link.plans_for_executor():
            self.axes.executors[i].accept(plan)
            self._evals[i] = PlanEvaluator(plan)

    def _check(self, axis: int, t: float, x: np.ndarray) -> EventReport | None:
        """The executor's trigger (|x − x*(τ)|_W >= δ or τ >= η) with the fast plan evaluation."""
        ev = self._evals[axis]
        assert ev is not None
        p, v, a, _ = ev.at(t)
        trigger = self.axes.executors[axis].trigger
        reason = trigger.check(t - ev.t0, ev.eta, x, np.array([p, v, a]))
        if reason is None:
            return None
        return EventReport(ev.plan.seq, float(t), (float(x[0]), float(x[1]), float(x[2])), reason)

    def _check_full(self, st: StateSample) -> None:
        """The 9-state trigger: the weighted error over all axes, the earliest timer."""
        reason = None
        err2 = 0.0
        trigger = self.axes.executors[0].trigger
        w = trigger.weights or (1.0, 1.0, 1.0)
        for i in range(3):
            ev = self._evals[i]
            assert ev is not None
            if st.t_s - ev.t0 >= ev.eta:
                reason = "timer"
            ref = ev.at(st.t_s)
            err2 += sum(w[k] * (float(st.x[i, k]) - ref[k]) ** 2 for k in range(3))
        if reason is None and math.sqrt(err2) >= trigger.delta:
            reason = "delta"
        if reason is None:
            return
        for i in range(3):
            ev = self._evals[i]
            assert ev is not None
            x = st.x[i]
            report = EventReport(
                ev.plan.seq, float(st.t_s), (float(x[0]), float(x[1]), float(x[2])), reason
            )
            self._awaiting_plan.add(i)
            self.plan_link.send_report(i, report)

    def _start_scenario(self, now: float) -> None:
        self._t0 = self._vt(now)
        self._start_plans(now, self.target.target_ned_m)
        est = self.estimator
        assert est is not None
        st = est.state(self._t0)
        self.initial_measured = [list(st.pos_ned_m), list(st.vel_ned_m_s), list(st.acc_ned_m_s2)]
        self._first_plans = [ex.plan for ex in self.axes.executors]
        self._set_phase("flying", now)

    def _phase_takeoff(self, now: float) -> None:
        est = self.estimator
        assert est is not None
        st = est.state()
        err = float(np.linalg.norm(st.x[:, 0]))
        if (
            err < self.cfg.takeoff_tolerance_m
            and float(np.linalg.norm(st.vel_ned_m_s)) < self.cfg.takeoff_tolerance_m
        ):
            self._start_scenario(now)
        elif now - self.phase_t > self.cfg.takeoff_timeout_s:
            self._fail(
                now,
                "takeoff_timeout",
                f"start point not reached in {self.cfg.takeoff_timeout_s:g} s ({err:.2f} m off)",
                hold=True,
            )

    def _phase_flying(self, now: float) -> None:
        assert self._t0 is not None
        if self._vt(now) - self._t0 >= self.target.duration_s:
            self._end(now, self.cfg.end_action, "end of scenario")

    def _end(self, now: float, action: str, why: str) -> None:
        log.info("%s: %s: commanding %s", self.target.name, why, action.upper())
        self._record_final(now)
        if self.session.vehicle is None or self.phase in ("connect", "configure"):
            self._streaming = False
            self._set_phase("done", now)
            return
        # The stream stops with the mode command: no setpoint follows a HOLD or LAND (should the
        # autopilot refuse it, PX4's offboard-loss failsafe takes over within COM_OF_LOSS_T).
        self._leaving = True
        self._streaming = False
        self._end_cmd = self.session.set_mode(now, "HOLD" if action == "hold" else "LAND")
        self._set_phase("ending", now)

    def _phase_ending(self, now: float) -> None:
        cmd = self._end_cmd
        v = self.session.vehicle
        left = v is None or v.mode != "OFFBOARD" or not v.armed
        if cmd.accepted or left:
            self._streaming = False
            self._set_phase("done", now)
        elif not cmd.pending:
            self._streaming = False
            self.exit_code = 1
            self.message = f"could not leave OFFBOARD: {cmd.describe()}"
            self._set_phase("done", now)

    def _phase_done(self, now: float) -> None:
        pass

    # -- telemetry ------------------------------------------------------------------------------
    def _make_estimator(self) -> None:
        assert self.hover_thrust is not None
        self.estimator = StateEstimator(
            self.cfg.estimator_config(self.hover_thrust), np.asarray(self.target.target_ned_m)
        )
        self.transform = InputTransform(self.cfg.transform_config(self.hover_thrust))

    def _on_message(self, m: Any, now: float, rx_wall: float) -> None:
        lean = type(m) in _LEAN_KINDS
        if lean:
            kind = _LEAN_KINDS[type(m)]
            src = m.system_id
        else:
            kind = m.get_type()
            src = m.get_srcSystem()
            found = self.session.vehicle is not None
            self.session.on_message(m, now)  # the session reads none of the samples
            if not found and self.session.vehicle is not None:
                sender = getattr(self.link, "last_sender", None)
                if sender is not None:
                    self.link.pin_peer(sender)  # only the autopilot may steer the link
        v = self.session.vehicle
        if v is None or src != v.system_id:
            return
        est = self.estimator
        if kind == "TIMESYNC":
            if m.tc1 == 0:
                self.link.send(self.link.mav.timesync_encode(int(now * 1e9), m.ts1))
            else:
                sent = self._timesync_sent.pop(int(m.ts1), None)
                if sent is not None and est is not None:
                    self._on_timesync_reply(sent, m.tc1 * 1e-9, now)
            return
        if kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(m.landed_state)
            return
        if est is None:
            return
        if kind == "LOCAL_POSITION_NED":
            ok = est.on_position(m.time_boot_ms * 1e-3, now, (m.x, m.y, m.z), (m.vx, m.vy, m.vz))
        elif kind == "ATTITUDE_QUATERNION":
            ok = est.on_attitude(m.time_boot_ms * 1e-3, now, (m.q1, m.q2, m.q3, m.q4))
        elif kind == "HIGHRES_IMU":
            ok = est.on_imu(m.time_usec * 1e-6, now, (m.xacc, m.yacc, m.zacc))
        else:
            return
        if ok and est.ready:
            if self.phase in CONTROLLED:
                self._on_sample(now, rx_wall)
            if kind == "ATTITUDE_QUATERNION" and self.phase in STREAMING:
                # after the setpoint: the tilt of the whole flight, and of the scenario alone
                r22 = est.rot_rows[2][2]
                tilt = math.degrees(math.acos(max(-1.0, min(1.0, r22))))
                self.max_tilt_deg = max(self.max_tilt_deg, tilt)
                if self.phase == "flying":
                    self.max_tilt_flying_deg = max(self.max_tilt_flying_deg, tilt)

    def _on_timesync_reply(self, sent: float, remote: float, now: float) -> None:
        """TIMESYNC as a cross-check of the time base, not as the time base.

        The controller needs the vehicle's clock as the samples carry it (time_boot_ms,
        time_usec): plans, the trigger's timer and the scenario's length are all on it, and
        "vehicle now" is the newest sample's clock carried forward by the least-latency offset.
        A TIMESYNC round trip measures the same offset another way (PX4 answers with its boot
        clock in ns); when the two disagree by more than TIMESYNC_ALARM_S (with a round trip
        short enough to tell), the vehicle's clock or the link is not what the controller
        assumes (a reply on another clock, a delay building up in a queue): an alarm, logged
        and reported (``timesync`` in the result), not a failsafe (stale telemetry is one).
        """
        est = self.estimator
        assert est is not None
        off = est.aligner.offset_s
        rtt = now - sent
        if off is None or rtt < 0:
            return
        implied = 0.5 * (sent + now) - remote
        d = off - implied
        self.timesync_disagreement_s = d
        if abs(d) < 1.0:  # a reply on the vehicle's boot clock: kept for the record
            est.on_timesync(sent, remote, now)
        if rtt > TIMESYNC_ALARM_S:
            return  # too slow a round trip to judge
        if abs(d) > TIMESYNC_ALARM_S and not self._time_alarm:
            self._time_alarm = True
            t = self._vt(now) - self._t0 if self._t0 is not None else None
            self.time_alarms.append({"t": t, "disagreement_s": d, "rtt_s": rtt})
            log.warning(
                "%s: TIMESYNC disagrees with the telemetry's time stamps by %.3f s "
                "(round trip %.3f s): check the autopilot's clock and the link",
                self.target.name,
                d,
                rtt,
            )
        elif abs(d) < 0.5 * TIMESYNC_ALARM_S and self._time_alarm:
            self._time_alarm = False
            log.info("%s: TIMESYNC agrees again (%.4f s)", self.target.name, d)

    def _on_sample(self, now: float, rx_wall: float) -> None:
        est = self.estimator
        assert est is not None
        # The setpoint goes out first (from the current plan, straight from the estimator's
        # newest samples); the state sample, the trace and the trigger come next and the planner
        # works last, once no datagram is waiting (:meth:`iterate`): the stream never waits.
        period = self.period_s
        t_sample = est.newest_sample_t_s
        due = (
            t_sample is not None
            and t_sample >= self._last_sp_sample_t + SAMPLE_SEND_PERIODS * period
            and now >= self._last_sp_t + SAMPLE_MIN_GAP_PERIODS * period
        )
        if due and self._send_setpoint(now):
            self.latencies_s.append(self._wall() - rx_wall)
        st = est.state()
        if self._pending_trace is not None:
            self._record_trace(st)
        if self.phase != "launch":
            for i in range(3):
                first = self._first_plans[i]
                ev = self._evals[i]
                if first is not None and ev is not None and ev.plan is first:
                    dev = abs(float(st.x[i, 0]) - ev.at(st.t_s)[0])
                    self.first_plan_deviation_m[i] = max(self.first_plan_deviation_m[i], dev)
                if self.cfg.vehicle_model == "per_axis" and i not in self._awaiting_plan:
                    report = self._check(i, st.t_s, st.x[i])
                    if report is not None:
                        self._awaiting_plan.add(i)
                        self.plan_link.send_report(i, report)
            if self.cfg.vehicle_model == "full" and not self._awaiting_plan:
                self._check_full(st)

    def _serve_planner(self) -> None:
        """The planner's turn: solve for every event report, hand the plans to the executors."""
        reports = self.plan_link.reports_for_planner()
        for i, report in reports:
            self._plan_event(i, report)
        if reports:
            self._accept_plans()
        self._awaiting_plan.clear()

    def _plan_event(self, axis: int, report: EventReport) -> None:
        before = self.axes.mode_before[axis]
        plan = self.axes.plan(axis, report.t, np.asarray(report.x))
        self.axes.mode_before[axis] = plan.q
        self.plan_link.send_plan(axis, plan)
        if self.phase == "flying" and self._t0 is not None:
            self.events.append(
                {
                    "t": report.t - self._t0,
                    "axis": AXES[axis],
                    "reason": report.reason,
                    "mode": plan.q,
                    "mode_before": before,
                    "x": list(report.x),
                }
            )

    # -- setpoints ------------------------------------------------------------------------------
    def _send_setpoint(self, now: float) -> bool:
        """Compute, check and send one SET_ATTITUDE_TARGET (the latency-critical path: plain
        floats; the bookkeeping is left to :meth:`_record_trace`). False if nothing was sent
        (a non-finite or out-of-limit setpoint is never sent: counted, see :meth:`_reject`)."""
        est, tf, v = self.estimator, self.transform, self.session.vehicle
        assert est is not None and tf is not None and v is not None
        c = self.cfg.linear_drag_1_s
        if self.phase in CONTROLLED:
            # The rate feed-forward and the thrust magnitude are taken ahead, by the rate loop's
            # and the rotors' lag.
            # A setpoint holds for one period: aim the feed-forward at the middle of it.
            hold = 0.5 * self.period_s
            vt = self._vt(now)
            # the feedback compares the measured thrust axis with the plan at the instant the
            # attitude was measured; what is sent acts from now on
            att_t = est.attitude_t_s
            ref = self._reference(att_t if att_t is not None else vt)
            ref_r = self._reference(vt + hold + self.cfg.rate_lead_s)
            ref_t = self._reference(vt + hold + self.cfg.thrust_lead_s)
        else:
            ref = ref_r = ref_t = _ZERO_REFERENCE
        # Drag compensation: the plan's a* is kinematic; the rotors must also beat c v.
        try:
            sp = tf(
                [r[2] + c * r[1] for r in ref],
                [r[3] + c * r[2] for r in ref_r],
                est.rot_rows,
                self._yaw_ref,
                thrust_acc_ned_m_s2=[r[2] + c * r[1] for r in ref_t],
            )
        except ValueError as exc:
            self._reject(now, f"transformation failed: {exc}")
            return False
        lim = self.cfg.limits
        rx, ry, rz = sp.rates_frd_rad_s
        ok = (
            sp.is_finite()
            and lim.thrust_norm_min <= sp.thrust_norm <= lim.thrust_norm_max
            and abs(rx) <= lim.max_roll_pitch_rate_rad_s
            and abs(ry) <= lim.max_roll_pitch_rate_rad_s
            and abs(rz) <= lim.max_yaw_rate_rad_s
        )
        if not ok:
            self._reject(now, f"setpoint out of limits or not finite: {sp}")
            return False
        vt = self._vt(now)
        boot_ms = max(0, int(vt * 1000)) & 0xFFFFFFFF
        self.link.send_values(
            _SET_ATTITUDE_TARGET,
            (
                boot_ms,
                *_IDENTITY_Q,
                rx,
                ry,
                rz,
                sp.thrust_norm,
                v.system_id,
                v.component_id,
                TYPE_MASK_RATES_THRUST,
            ),
        )
        # bookkeeping after the send
        self._rejected_in_row = 0
        self._last_sp_t = now
        newest = est.newest_sample_t_s
        self._last_sp_sample_t = newest if newest is not None else -math.inf
        self.setpoints_sent += 1
        est.on_thrust_command(sp.thrust_norm, vt)
        self._pending_trace = (now, ref, sp) if self.phase in CONTROLLED else None
        return True

    def _record_trace(self, st: StateSample) -> None:
        """One row of NAME_trace.csv for the setpoint just sent."""
        if self._pending_trace is None:
            return
        now, ref, sp = self._pending_trace
        self._pending_trace = None
        est = self.estimator
        assert est is not None
        launching = self._launch is not None
        if self._t0 is not None:
            t_rel = self._vt(now) - self._t0
        elif self._launch is not None:  # before the scenario: negative times (-launch_s .. 0)
            t_rel = self._vt(now) - self._launch[0].t0 - self.target.launch_s
        else:
            t_rel = now - self.phase_t - 1000.0
        modes = [0 if launching or ex.plan is None else ex.plan.q for ex in self.axes.executors]
        tgt = est.target_ned_m
        self.trace.append(
            (
                t_rel,
                *st.pos_ned_m,
                *st.vel_ned_m_s,
                *st.acc_ned_m_s2,
                *(ref[i][0] + float(tgt[i]) for i in range(3)),
                *(r[1] for r in ref),
                *(r[2] for r in ref),
                *(r[3] for r in ref),
                *sp.rates_frd_rad_s,
                sp.thrust_norm,
                math.degrees(tilt_rad(st.rot_ned_frd)),
                *modes,
            )
        )

    def _reference(self, t: float) -> list[tuple[float, float, float, float]]:
        """(p, v, a, jerk) of each axis' current reference at time t."""
        if self._launch is not None:
            out = []
            for q in self._launch:
                x_ref, u_ref = q.reference(t)
                out.append((float(x_ref[0]), float(x_ref[1]), float(x_ref[2]), float(u_ref)))
            return out
        return [ev.at(t) for ev in self._evals]  # type: ignore[union-attr]

    def _reject(self, now: float, why: str) -> None:
        self.setpoints_rejected += 1
        self._rejected_in_row += 1
        log.warning("%s: setpoint not sent: %s", self.target.name, why)
        if self._rejected_in_row >= 3:
            self._fail(now, "bad_setpoint", why, hold=True)

    # -- results --------------------------------------------------------------------------------
    def _record_final(self, now: float) -> None:
        est = self.estimator
        if self.final or est is None or not est.ready:
            return
        st = est.state()
        target = np.asarray(self.target.target_ned_m)
        self.final = {
            "t": (self._vt(now) - self._t0) if self._t0 is not None else math.nan,
            "position_error_m": float(np.linalg.norm(st.pos_ned_m - target)),
            "speed_m_s": float(np.linalg.norm(st.vel_ned_m_s)),
        }

    def latency_stats(self) -> dict[str, float]:
        if not self.latencies_s:
            return {}
        a = np.asarray(self.latencies_s) * 1e3
        return {
            "n": int(a.size),
            "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
        }

    def result(self) -> dict[str, Any]:
        est = self.estimator
        return {
            "name": self.target.name,
            "target_ned_m": list(self.target.target_ned_m),
            "final_position_error_m": self.final.get("position_error_m", math.nan),
            "final_speed_m_s": self.final.get("speed_m_s", math.nan),
            "final_t_s": self.final.get("t", math.nan),
            "max_tilt_deg": self.max_tilt_deg,
            "max_tilt_flying_deg": self.max_tilt_flying_deg,
            "initial_state_planned": (
                [list(r) for r in self.target.initial_state] if self.target.initial_state else None
            ),
            "initial_state_measured": self.initial_measured,
            "first_plan": {
                AXES[i]: {
                    "mode": p.q,
                    "duration_s": p.eta,
                    "max_position_deviation_m": self.first_plan_deviation_m[i],
                }
                for i, p in enumerate(self._first_plans)
                if p is not None
            },
            "events": [{k: e[k] for k in ("t", "axis", "reason", "mode")} for e in self.events],
            "failsafes": self.failsafes,
            "setpoints_sent": self.setpoints_sent,
            "setpoints_rejected": self.setpoints_rejected,
            "phase": self.phase,
            "stop_reason": self._stop_reason,
            "exit_code": self.exit_code,
            "message": self.message,
            "plan_link": {
                "plans": asdict(self.plan_link.plans),
                "event_reports": asdict(self.plan_link.reports),
            },
            "clips": dict(self.transform.clip_counts) if self.transform is not None else {},
            "latency": self.latency_stats(),
            "timesync": {
                "disagreement_s": self.timesync_disagreement_s,
                "alarms": self.time_alarms,
            },
            "estimator": asdict(est.counters) if est is not None else {},
            "link": asdict(self.link.counters),
            "statustext": [t for _, _, t in self.session.statustexts],
        }

    def write_outputs(self) -> None:
        if self.out_dir is None:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        name = self.target.name
        (self.out_dir / f"{name}.json").write_text(
            json.dumps(finite_json(self.result()), indent=1) + "\n"
        )
        with open(self.out_dir / f"{name}_events.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["t_s", "axis", "reason", "mode_before", "mode", "p", "v", "a"])
            for e in self.events:
                w.writerow(
                    [
                        f"{e['t']:.4f}",
                        e["axis"],
                        e["reason"],
                        e["mode_before"],
                        e["mode"],
                        *(f"{x:.5f}" for x in e["x"]),
                    ]
                )
        with open(self.out_dir / f"{name}_latency.csv", "w") as f:
            f.write("telemetry_to_setpoint_s\n")
            f.writelines(f"{x:.7f}\n" for x in self.latencies_s)
        with open(self.out_dir / f"{name}_trace.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(TRACE_COLUMNS)
            for row in self.trace:
                w.writerow([f"{x:.6g}" for x in row])


TRACE_COLUMNS = (
    "t_s",
    *(f"pos_{a}_m" for a in AXES),
    *(f"vel_{a}_m_s" for a in AXES),
    *(f"acc_{a}_m_s2" for a in AXES),
    *(f"ref_pos_{a}_m" for a in AXES),
    *(f"ref_vel_{a}_m_s" for a in AXES),
    *(f"ref_acc_{a}_m_s2" for a in AXES),
    *(f"ref_jerk_{a}_m_s3" for a in AXES),
    "rate_roll_rad_s",
    "rate_pitch_rad_s",
    "rate_yaw_rad_s",
    "thrust_norm",
    "tilt_deg",
    *(f"mode_{a}" for a in AXES),
)


def finite_json(obj: Any) -> Any:
    """JSON without NaN/inf (they become null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    return obj
