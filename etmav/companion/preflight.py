"""The preflight checklist: what must hold before the daemon arms the vehicle or takes it into
OFFBOARD, and all that ``etmav fly --preflight`` does (it arms nothing and commands no mode).

- the autopilot answers: a PX4 heartbeat of the expected system, component 1;
- every stream the daemon needs arrives at the rate it asked for, *measured* over
  :data:`WINDOW_S` (or :data:`MIN_SAMPLES` periods of a slow stream) after the autopilot
  acknowledged the request (an ACK is no proof: PX4 sends no LOCAL_POSITION_NED without a
  position estimate, and scales streams down on a slow link): at least :data:`RATE_SHARE` of what
  the link delivers of the rate asked (a link that loses a third of the frames delivers two
  thirds of every stream);
- MPC_THR_HOVER, COM_OF_LOSS_T and COM_OBL_RC_ACT read back from the autopilot, and what they
  mean for this daemon (PX4 must not give up on the offboard signal before the daemon's own
  stale-telemetry failsafe; an offboard loss must not terminate or disarm in the air);
- the state estimate is finite; TIMESYNC's clock offset agrees with the telemetry's time stamps;
  MAVLink 2 signing is as configured; the link loses no more than half of the frames; the
  setpoints composed during the prestream were sent, none rejected.

Functional core, imperative shell: :func:`checklist` is a pure function of a
:class:`PreflightObservation` (values in, a :class:`Checklist` out, each line pass, FAIL or wait);
:class:`StreamMeter` counts arrivals; :class:`Preflight` is the daemon's part that feeds them,
says what to ask again (parameters not read yet, stream requests that timed out) and gathers the
observation from the daemon's other parts. The flight state machine reads the verdict (failed and
waiting lines) in its prestream phase: waiting lines are waited for up to
:data:`PREFLIGHT_WAIT_S`, a failed line refuses the flight (nothing armed, no mode commanded).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

from etmav.companion.setpoint import SetpointCounters
from etmav.companion.telemetry import VehicleTelemetry
from etmav.companion.timebase import RTT_KEPT, TIMESYNC_ALARM_S, TimeBaseMonitor
from etmav.core.daemon_config import DaemonConfig
from etmav.mav.counters import LinkCounters
from etmav.mav.session import AUTOPILOT_PX4, Command, Px4Session

#: The parameters read back, with what PX4 names them.
PREFLIGHT_PARAMS = ("MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT")
#: Arrivals are counted over this long (local s) once the request is acknowledged, and over at
#: least this many periods of the rate asked (a 1 Hz stream: 5 s; the daemon's slowest, 5 Hz,
#: within the one second of the prestream), so that chance misses on a lossy link do not fail
#: a slow stream.
WINDOW_S = 1.0
MIN_SAMPLES = 5
#: A stream below its rate over its window fails only if it is below it over this many windows
#: too (passing is quick, failing sure: at 40 % loss, 5 Hz gives one frame or none in a second
#: 9 % of the time; in four seconds fewer than half of 20 asked, 0.2 %).
CONFIRM_WINDOWS = 4
#: A stream passes at this share of the rate asked times the share of frames the link delivers
#: (a stream that is off, or that PX4 scaled down by half or more, fails).
RATE_SHARE = 0.5
#: More than this share of the autopilot's frames lost (sequence gaps) is no link to fly on: 1 %
#: of the bytes corrupted loses about 37 % of the frames and still docks within 3 cm.
MAX_LOST_SHARE = 0.5
PARAM_RETRY_S = 0.5
#: SET_MESSAGE_INTERVAL requests of one stream (each with the session's own retries).
STREAM_REQUESTS = 3
#: How long the flight state machine waits for lines not known yet before it refuses: a stream
#: request that times out (session.command_tries at 0.5 s: 5 s at the docking's 10), asked
#: again, then measured over CONFIRM_WINDOWS windows, on a link losing 40 % each way (10 s
#: refused 1 flight in about 20 there).
PREFLIGHT_WAIT_S = 20.0
#: PX4's MPC_THR_HOVER range.
HOVER_RANGE = (0.1, 0.8)
#: COM_OBL_RC_ACT: what PX4 does when the offboard signal is lost (commander's failsafe).
OFFBOARD_LOSS_ACTIONS = {
    0: "Position",
    1: "Altitude",
    2: "Manual",
    3: "Return",
    4: "Land",
    5: "Hold",
    6: "Terminate",
    7: "Disarm",
}
MOTORS_OFF_ACTIONS = frozenset({6, 7})


class Status(enum.Enum):
    PASS = "pass"
    FAIL = "FAIL"
    WAIT = "wait"


@dataclass(frozen=True)
class CheckLine:
    item: str
    status: Status
    detail: str

    def __str__(self) -> str:
        return f"[{self.status.value:>4}] {self.item}: {self.detail}"


@dataclass(frozen=True)
class Checklist:
    lines: tuple[CheckLine, ...]

    @property
    def passed(self) -> bool:
        return all(c.status is Status.PASS for c in self.lines)

    def of(self, status: Status) -> tuple[CheckLine, ...]:
        return tuple(c for c in self.lines if c.status is status)

    def brief(self, status: Status) -> str:
        """The lines of ``status``, one sentence each ("" when there are none)."""
        return "; ".join(f"{c.item}: {c.detail}" for c in self.of(status))

    def text(self) -> str:
        verdict = "passed" if self.passed else "FAILED" if self.of(Status.FAIL) else "incomplete"
        return "\n".join([f"preflight {verdict}:", *(f"  {c}" for c in self.lines)])

    def as_json(self) -> dict[str, Any]:
        return {
            "passed": self.passed,
            "lines": [{"item": c.item, "status": c.status.value, "detail": c.detail}
                      for c in self.lines],
        }  # fmt: skip


@dataclass(frozen=True)
class StreamFigure:
    """One stream the daemon needs: asked at ``asked_hz``; ``request`` pending | accepted |
    timeout | a refusal (the MAV_RESULT's name); ``measured_hz`` None until the window after the
    ACK is full; ``requests_left``: how often it will still be asked again after a time-out;
    ``confirm_hz``: over CONFIRM_WINDOWS windows (None until they are full)."""

    name: str
    asked_hz: float
    request: str
    measured_hz: float | None = None
    requests_left: int = 0
    confirm_hz: float | None = None


@dataclass(frozen=True)
class PreflightObservation:
    """What the checklist looks at; every field a value (see :meth:`Preflight.observe`)."""

    autopilot: tuple[int, int] | None = None
    autopilot_type: int | None = None
    mode: str | None = None
    armed: bool = False
    streams: tuple[StreamFigure, ...] = ()
    params: tuple[tuple[str, float | None], ...] = ()
    estimate_finite: bool | None = None  # None: no estimate yet
    clock_disagreement_s: float | None = None
    #: the link's round trip (TIMESYNC's median, as the latency failsafe judges it; None until
    #: the time-base monitor has its window of round trips)
    rtt_s: float | None = None
    signing_configured: bool = False
    signed_in: int = 0
    frames_in: int = 0
    lost_in: int = 0
    setpoints_sent: int = 0
    setpoints_rejected_in_row: int = 0
    rejection: str = ""


@dataclass(frozen=True)
class PreflightLimits:
    stale_after_s: float = 0.5
    setpoint_rate_hz: float = 50.0
    hover_thrust: float | None = None  # the config's own (None: MPC_THR_HOVER is used)
    clock_alarm_s: float = TIMESYNC_ALARM_S
    rate_share: float = RATE_SHARE
    max_lost_share: float = MAX_LOST_SHARE

    @classmethod
    def of(cls, cfg: DaemonConfig) -> PreflightLimits:
        return cls(cfg.stale_after_s, cfg.setpoint_rate_hz, cfg.hover_thrust)


# ----------------------------------------------------------------------------------------------
# the checklist: values in, lines out


def checklist(obs: PreflightObservation, lim: PreflightLimits) -> Checklist:
    """Every line of the checklist for ``obs``."""
    params = dict(obs.params)
    total = obs.frames_in + obs.lost_in
    delivered = 1.0 - obs.lost_in / total if total else 1.0
    lines = [
        _autopilot(obs),
        *(_stream(f, lim, delivered) for f in obs.streams),
        _hover(params.get("MPC_THR_HOVER"), lim),
        _offboard_loss_time(params.get("COM_OF_LOSS_T"), lim),
        _offboard_loss_action(params.get("COM_OBL_RC_ACT")),
        _estimate(obs),
        _clock(obs, lim),
        _signing(obs),
        _link(obs, lim),
        _setpoints(obs),
    ]
    return Checklist(tuple(lines))


def _autopilot(obs: PreflightObservation) -> CheckLine:
    item = "autopilot"
    if obs.autopilot is None:
        return CheckLine(item, Status.WAIT, "no heartbeat yet")
    who = f"system {obs.autopilot[0]} component {obs.autopilot[1]}"
    state = f"{obs.mode}, {'armed' if obs.armed else 'disarmed'}"
    if obs.autopilot_type != AUTOPILOT_PX4:
        return CheckLine(
            item,
            Status.FAIL,
            f"{who} is autopilot type {obs.autopilot_type}, not PX4 ({AUTOPILOT_PX4}): "
            "SET_ATTITUDE_TARGET's thrust means something else there",
        )
    return CheckLine(item, Status.PASS, f"PX4, {who}, {state}")


def window_s(asked_hz: float) -> float:
    """How long a stream asked at ``asked_hz`` is measured."""
    return max(WINDOW_S, MIN_SAMPLES / asked_hz) if asked_hz > 0 else WINDOW_S


def _stream(f: StreamFigure, lim: PreflightLimits, delivered: float) -> CheckLine:
    asked = f"{f.asked_hz:g} Hz asked"
    unanswered = _stream_request(f, asked)
    if unanswered is not None:
        return unanswered
    if f.measured_hz is None:
        return CheckLine(f.name, Status.WAIT, f"{asked}, measuring")
    least = lim.rate_share * f.asked_hz * delivered
    window = window_s(f.asked_hz)
    figure = f"{f.measured_hz:.1f} Hz measured over {window:g} s, {asked}"
    if f.measured_hz >= least:
        return CheckLine(f.name, Status.PASS, figure)
    lossy = f" on a link delivering {delivered:.0%} of the frames" if delivered < 1 else ""
    short = f"(at least {least:.3g} Hz{lossy})"
    if f.confirm_hz is None:
        return CheckLine(f.name, Status.WAIT, f"{figure} {short}: measuring longer")
    longer = f"{f.confirm_hz:.1f} Hz measured over {CONFIRM_WINDOWS * window:g} s, {asked}"
    if f.confirm_hz < least:
        return CheckLine(f.name, Status.FAIL, f"{longer} {short}")
    return CheckLine(f.name, Status.PASS, longer)


def _stream_request(f: StreamFigure, asked: str) -> CheckLine | None:
    """The line of a stream whose request is not accepted (None: it is)."""
    if f.request == "accepted":
        return None
    if f.request == "pending":
        return CheckLine(f.name, Status.WAIT, f"{asked}, not acknowledged yet")
    if f.request == "timeout":
        if f.requests_left > 0:
            return CheckLine(f.name, Status.WAIT, f"{asked}: no answer, asking again")
        return CheckLine(f.name, Status.FAIL, f"{asked}: the autopilot never answered")
    return CheckLine(f.name, Status.FAIL, f"{asked}: SET_MESSAGE_INTERVAL {f.request}")


def _hover(value: float | None, lim: PreflightLimits) -> CheckLine:
    item = "MPC_THR_HOVER"
    if value is None:
        return CheckLine(item, Status.WAIT, "not read back yet")
    lo, hi = HOVER_RANGE
    if not lo <= value <= hi:
        return CheckLine(item, Status.FAIL, f"{value:.4f} is outside PX4's range [{lo}, {hi}]")
    used = "used" if lim.hover_thrust is None else f"the config's {lim.hover_thrust:g} is used"
    return CheckLine(item, Status.PASS, f"{value:.4f} ({used})")


def _offboard_loss_time(value: float | None, lim: PreflightLimits) -> CheckLine:
    item = "COM_OF_LOSS_T"
    if value is None:
        return CheckLine(item, Status.WAIT, "not read back yet")
    period = 1.0 / lim.setpoint_rate_hz
    if value <= lim.stale_after_s or value <= 2.0 * period:
        return CheckLine(
            item,
            Status.FAIL,
            f"{value:g} s: PX4 would give up on the offboard signal before the daemon's own "
            f"stale-telemetry failsafe (telemetry.stale_after_s = {lim.stale_after_s:g} s) or "
            f"within two setpoint periods ({2 * period:g} s)",
        )
    return CheckLine(item, Status.PASS, f"{value:g} s (> stale_after_s {lim.stale_after_s:g} s)")


def _offboard_loss_action(value: float | None) -> CheckLine:
    item = "COM_OBL_RC_ACT"
    if value is None:
        return CheckLine(item, Status.WAIT, "not read back yet")
    code = int(value)
    name = OFFBOARD_LOSS_ACTIONS.get(code, f"unknown ({code})")
    if code in MOTORS_OFF_ACTIONS or code not in OFFBOARD_LOSS_ACTIONS:
        return CheckLine(
            item, Status.FAIL, f"{code} = {name}: an offboard loss would stop the motors in the air"
        )
    return CheckLine(item, Status.PASS, f"{code} = {name} after an offboard loss")


def _estimate(obs: PreflightObservation) -> CheckLine:
    item = "estimate"
    if obs.estimate_finite is None:
        return CheckLine(item, Status.WAIT, "no estimate yet")
    if not obs.estimate_finite:
        return CheckLine(
            item, Status.FAIL, "not finite (NaN or inf in position, velocity, attitude)"
        )
    return CheckLine(item, Status.PASS, "finite")


def _clock(obs: PreflightObservation, lim: PreflightLimits) -> CheckLine:
    item = "clock offsets"
    d, rtt = obs.clock_disagreement_s, obs.rtt_s
    if d is None or rtt is None:
        return CheckLine(item, Status.WAIT, f"not {RTT_KEPT} TIMESYNC round trips yet")
    bound = lim.clock_alarm_s + 0.5 * rtt  # the round trip's own uncertainty on top
    figure = f"TIMESYNC and the telemetry's time stamps differ by {d * 1e3:.1f} ms"
    if abs(d) > bound:
        return CheckLine(item, Status.FAIL, f"{figure} (limit {bound * 1e3:.0f} ms)")
    return CheckLine(item, Status.PASS, f"{figure}, round trip {rtt * 1e3:.1f} ms")


def _signing(obs: PreflightObservation) -> CheckLine:
    item = "signing"
    if obs.signing_configured:
        if obs.signed_in == 0:
            return CheckLine(item, Status.FAIL, "configured, but no signed frame verified")
        return CheckLine(item, Status.PASS, f"on: {obs.signed_in} signed frames verified")
    if obs.signed_in > 0:
        return CheckLine(
            item,
            Status.FAIL,
            "the autopilot signs its frames (MAV_SIGN_CFG) and this daemon has no key: PX4 "
            "drops its unsigned commands",
        )
    return CheckLine(item, Status.PASS, "off, as configured (the autopilot's frames unsigned)")


def _link(obs: PreflightObservation, lim: PreflightLimits) -> CheckLine:
    item = "link"
    total = obs.frames_in + obs.lost_in
    share = obs.lost_in / total if total else 0.0
    figure = f"{obs.lost_in} of {total} frames lost ({share:.0%})"
    if share > lim.max_lost_share:
        return CheckLine(item, Status.FAIL, f"{figure}: more than {lim.max_lost_share:.0%}")
    return CheckLine(item, Status.PASS, figure)


def _setpoints(obs: PreflightObservation) -> CheckLine:
    item = "setpoints"
    if obs.setpoints_rejected_in_row:
        return CheckLine(item, Status.FAIL, f"rejected before sending: {obs.rejection}")
    if obs.setpoints_sent < 2:
        return CheckLine(item, Status.WAIT, f"{obs.setpoints_sent} sent")
    return CheckLine(item, Status.PASS, f"{obs.setpoints_sent} sent, none rejected")


# ----------------------------------------------------------------------------------------------
# the daemon's part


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

    def __init__(self, cfg: DaemonConfig, telemetry: dict[int, str], *, signed: bool) -> None:
        self.limits = PreflightLimits.of(cfg)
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
        missing = [p for p in PREFLIGHT_PARAMS if p not in params]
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
            params=tuple((p, session.params.get(p)) for p in PREFLIGHT_PARAMS),
            estimate_finite=_finite(telemetry),
            clock_disagreement_s=timebase.disagreement_s,
            rtt_s=None if one_way is None else 2.0 * one_way,
            signing_configured=self.signed,
            signed_in=link.signed_in,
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
