"""The daemon's part that feeds the preflight checklist (:mod:`etmav.companion.preflight`):
arrivals counted per stream, stream requests and parameter reads asked again, the autopilot's
identity asked for, and the observation gathered from the daemon's other parts."""

from __future__ import annotations

import math
from collections import deque

from etmav.companion.preflight import (
    CONFIRM_WINDOWS,
    PARAM_RETRY_S,
    STREAM_REQUESTS,
    Checklist,
    EstimatorReport,
    PreflightLimits,
    PreflightObservation,
    StreamFigure,
    checklist,
    source_params,
    window_s,
)
from etmav.companion.setpoint import SetpointCounters
from etmav.companion.telemetry import VehicleTelemetry
from etmav.companion.timebase import TimeBaseMonitor
from etmav.core.daemon_config import DaemonConfig
from etmav.mav.counters import LinkCounters
from etmav.mav.session import Command, Px4Session


class StreamMeter:
    """Arrival times (local s) of some message ids, each over its newest window and a bit."""

    def __init__(self, windows_s: dict[int, float]) -> None:
        self.windows_s = dict(windows_s)
        self._t: dict[int, deque[float]] = {i: deque() for i in windows_s}

    def on_message(self, msg_id: int, t: float) -> None:
        q = self._t.get(msg_id)
        if q is None:
            return
        q.append(t)
        while q[0] < t - (CONFIRM_WINDOWS + 1) * self.windows_s[msg_id]:
            q.popleft()

    def rate_hz(self, msg_id: int, since: float, now: float, windows: int = 1) -> float | None:
        """Arrivals per second in the newest ``windows`` windows after ``since``; None before
        they have passed since then (at most CONFIRM_WINDOWS)."""
        window = self.windows_s[msg_id] * windows
        if now - since < window:
            return None
        start = now - window
        return sum(1 for x in self._t[msg_id] if start < x <= now) / window


class Preflight:
    """Feeds the checklist from the daemon: arrivals, stream requests, parameter reads."""

    def __init__(
        self,
        cfg: DaemonConfig,
        telemetry: dict[int, str],
        *,
        signed: bool,
        expected_uid: int | None = None,
        tolerance_m: float = 0.03,
    ) -> None:
        """``tolerance_m``: the scenario's, which the estimate's accuracy must support."""
        self.limits = PreflightLimits.of(cfg, tolerance_m)
        self.params = source_params(cfg.position_source)
        self.estimator: EstimatorReport | None = None
        self.expected_uid = expected_uid
        self.names = dict(telemetry)
        self.rates = cfg.telemetry_rates
        self.signed = signed
        self.meter = StreamMeter({i: window_s(self.rates[n]) for i, n in self.names.items()})
        self.autopilot_type: int | None = None
        self.checklist: Checklist | None = None  # the newest verdict
        self._asked: dict[int, Command] = {}
        self._requests: dict[int, int] = {}
        self._param_next = -math.inf

    def on_frame(self, msg_id: int, now: float, autopilot_type: int | None = None) -> None:
        """A frame of the autopilot (``autopilot_type``: its heartbeat's)."""
        self.meter.on_message(msg_id, now)
        if autopilot_type is not None:
            self.autopilot_type = autopilot_type

    def on_estimator_status(self, flags: int, horiz_m: float, vert_m: float) -> None:
        """An ESTIMATOR_STATUS of the autopilot (its flags, the position's accuracies)."""
        self.estimator = EstimatorReport(int(flags), float(horiz_m), float(vert_m))

    def asked(self, msg_id: int, cmd: Command, *, again: bool = False) -> None:
        """The SET_MESSAGE_INTERVAL command of a stream the daemon needs."""
        self._asked[msg_id] = cmd
        self._requests[msg_id] = self._requests.get(msg_id, 0) + 1 if again else 1

    def due(self, now: float, params: dict[str, float]) -> tuple[list[int], list[str]]:
        """What to ask again now: streams whose request timed out, parameters not read."""
        streams = [
            i
            for i, cmd in self._asked.items()
            if cmd.result == "TIMEOUT" and self._requests.get(i, 0) < STREAM_REQUESTS
        ]
        missing = [p for p in self.params if p not in params]
        if not missing or now < self._param_next:
            return streams, []
        self._param_next = now + PARAM_RETRY_S
        return streams, missing

    def check(
        self,
        now: float,
        session: Px4Session,
        telemetry: VehicleTelemetry,
        timebase: TimeBaseMonitor,
        link: LinkCounters,
        setpoints: SetpointCounters,
    ) -> Checklist:
        obs = self.observe(now, session, telemetry, timebase, link, setpoints)
        self.checklist = checklist(obs, self.limits)
        return self.checklist

    def observe(
        self,
        now: float,
        session: Px4Session,
        telemetry: VehicleTelemetry,
        timebase: TimeBaseMonitor,
        link: LinkCounters,
        setpoints: SetpointCounters,
    ) -> PreflightObservation:
        """The observation from the daemon's parts (reads them; no clock, no I/O)."""
        v = session.vehicle
        one_way = timebase.one_way_delay_s
        return PreflightObservation(
            autopilot=None if v is None else (v.system_id, v.component_id),
            autopilot_type=self.autopilot_type,
            mode=v.mode if v is not None and v.heartbeats else None,
            armed=v is not None and v.armed,
            streams=tuple(self._figure(i, now) for i in self.names),
            params=tuple((p, session.params.get(p)) for p in self.params),
            estimate_finite=_finite(telemetry),
            estimator=self.estimator,
            clock_disagreement_s=timebase.disagreement_s,
            rtt_s=None if one_way is None else 2.0 * one_way,
            signing_configured=self.signed,
            signed_in=link.signed_in,
            expected_uid=self.expected_uid,
            autopilot_uid=session.autopilot_uid,
            frames_in=link.frames_in + link.skipped_in,
            lost_in=link.lost_in,
            setpoints_sent=setpoints.sent,
            setpoints_rejected_in_row=setpoints.rejected_in_row,
            rejection=setpoints.last_rejection,
        )

    def _figure(self, msg_id: int, now: float) -> StreamFigure:
        name = self.names[msg_id]
        asked = self.rates[name]
        cmd = self._asked.get(msg_id)
        left = STREAM_REQUESTS - self._requests.get(msg_id, 0)
        if cmd is None or cmd.pending:
            return StreamFigure(name, asked, "pending", requests_left=left)
        if cmd.result == "TIMEOUT" or not cmd.accepted:
            request = "timeout" if cmd.result == "TIMEOUT" else cmd.describe().split("-> ")[-1]
            return StreamFigure(name, asked, request, requests_left=left)
        since = cmd.done_t if cmd.done_t is not None else now
        rate = self.meter.rate_hz(msg_id, since, now)
        confirm = self.meter.rate_hz(msg_id, since, now, CONFIRM_WINDOWS)
        return StreamFigure(name, asked, "accepted", rate, left, confirm)


def _finite(telemetry: VehicleTelemetry) -> bool | None:
    est = telemetry.estimator
    if est is None or not telemetry.ready:
        return None
    st = est.state()
    values = [*st.x.ravel().tolist(), *(x for row in est.rot_rows for x in row)]
    return all(math.isfinite(float(x)) for x in values)
