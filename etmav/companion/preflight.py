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
:class:`~etmav.companion.preflight_feed.StreamMeter` counts arrivals;
:class:`~etmav.companion.preflight_feed.Preflight` is the daemon's part that feeds them,
says what to ask again (parameters not read yet, stream requests that timed out) and gathers the
observation from the daemon's other parts. The flight state machine reads the verdict (failed and
waiting lines) in its prestream phase: waiting lines are waited for up to
:data:`PREFLIGHT_WAIT_S`, a failed line refuses the flight (nothing armed, no mode commanded).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

from etmav.companion.timebase import RTT_KEPT, TIMESYNC_ALARM_S
from etmav.core.daemon_config import DaemonConfig
from etmav.mav.session import AUTOPILOT_PX4

#: The parameters read back, with what PX4 names them.
PREFLIGHT_PARAMS = ("MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT")
#: EKF2's aiding parameters (PX4 1.14 and later), read when ``estimation.position_source`` names
#: a source: EKF2_EV_CTRL bits 0 horizontal position, 1 vertical position, 2 velocity, 3 yaw;
#: EKF2_GPS_CTRL bits 0 latitude/longitude, 1 altitude, 2 3-D velocity, 3 heading;
#: EKF2_HGT_REF 0 barometer, 1 GNSS, 2 range sensor, 3 vision.
EKF2_PARAMS = ("EKF2_EV_CTRL", "EKF2_GPS_CTRL", "EKF2_HGT_REF")
HEIGHT_REFERENCES = {0: "barometer", 1: "GNSS", 2: "range sensor", 3: "vision"}
#: ESTIMATOR_STATUS_FLAGS the docking needs, and those that say the estimate is not to be trusted.
ESTIMATOR_NEEDS = {
    1: "attitude",
    2: "horizontal velocity",
    4: "vertical velocity",
    8: "horizontal position (relative)",
    32: "vertical position",
}
ESTIMATOR_BAD = {128: "constant position mode", 1024: "GPS glitch", 2048: "accelerometer error"}
#: The estimate's reported 1-sigma accuracy must be at most this share of the scenario's
#: tolerance (three sigma inside it: otherwise a docking "within 3 cm" is the estimator's word
#: for a vehicle that may be anywhere within its own error).
ACCURACY_SHARE = 1.0 / 3.0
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
class EstimatorReport:
    """The newest ESTIMATOR_STATUS: its flags and the position's 1-sigma accuracies (m)."""

    flags: int
    horiz_accuracy_m: float
    vert_accuracy_m: float


def source_params(position_source: str) -> tuple[str, ...]:
    """The parameters the preflight reads for ``estimation.position_source``."""
    return PREFLIGHT_PARAMS + (EKF2_PARAMS if position_source != "any" else ())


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
    estimator: EstimatorReport | None = None  # None: no ESTIMATOR_STATUS yet
    clock_disagreement_s: float | None = None
    #: the link's round trip (TIMESYNC's median, as the latency failsafe judges it; None until
    #: the time-base monitor has its window of round trips)
    rtt_s: float | None = None
    signing_configured: bool = False
    signed_in: int = 0
    #: the autopilot this run must fly (AUTOPILOT_VERSION's uid; None: any) and the one heard
    expected_uid: int | None = None
    autopilot_uid: int | None = None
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
    #: the scenario's tolerance (m), which the estimate's accuracy must support
    tolerance_m: float = 0.03
    position_source: str = "any"

    @classmethod
    def of(cls, cfg: DaemonConfig, tolerance_m: float = 0.03) -> PreflightLimits:
        return cls(
            cfg.stale_after_s,
            cfg.setpoint_rate_hz,
            cfg.hover_thrust,
            tolerance_m=tolerance_m,
            position_source=cfg.position_source,
        )


# ----------------------------------------------------------------------------------------------
# the checklist: values in, lines out


def checklist(obs: PreflightObservation, lim: PreflightLimits) -> Checklist:
    """Every line of the checklist for ``obs``."""
    params = dict(obs.params)
    total = obs.frames_in + obs.lost_in
    delivered = 1.0 - obs.lost_in / total if total else 1.0
    lines = [
        _autopilot(obs),
        *([_identity(obs)] if obs.expected_uid is not None else []),
        *(_stream(f, lim, delivered) for f in obs.streams),
        _hover(params.get("MPC_THR_HOVER"), lim),
        _offboard_loss_time(params.get("COM_OF_LOSS_T"), lim),
        _offboard_loss_action(params.get("COM_OBL_RC_ACT")),
        _estimate(obs),
        _estimator(obs.estimator),
        *([_accuracy(obs.estimator, lim)] if obs.estimator is not None else []),
        *([_source(params, lim.position_source)] if lim.position_source != "any" else []),
        _clock(obs, lim),
        _signing(obs),
        _link(obs, lim),
        _setpoints(obs),
    ]
    return Checklist(tuple(lines))


def _identity(obs: PreflightObservation) -> CheckLine:
    """Whether the autopilot is the one this run must fly (``--autopilot-uid``): a simulator
    left over from another run on the same ports answers like the run's own would."""
    item = "identity"
    if obs.autopilot_uid is None:
        return CheckLine(item, Status.WAIT, "no AUTOPILOT_VERSION yet")
    if obs.autopilot_uid != obs.expected_uid:
        return CheckLine(
            item,
            Status.FAIL,
            f"AUTOPILOT_VERSION uid {obs.autopilot_uid:#018x} is not {obs.expected_uid:#018x}: "
            "not this run's autopilot (a simulator left over from another run?)",
        )
    return CheckLine(item, Status.PASS, f"uid {obs.autopilot_uid:#018x}, as expected")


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


def _estimator(rep: EstimatorReport | None) -> CheckLine:
    item = "estimator"
    if rep is None:
        return CheckLine(item, Status.WAIT, "no ESTIMATOR_STATUS yet")
    missing = [name for bit, name in ESTIMATOR_NEEDS.items() if not rep.flags & bit]
    bad = [name for bit, name in ESTIMATOR_BAD.items() if rep.flags & bit]
    if missing or bad:
        said = [f"no valid {', '.join(missing)}"] if missing else []
        said += [f"reports {', '.join(bad)}"] if bad else []
        return CheckLine(item, Status.FAIL, f"flags {rep.flags:#06x}: {'; '.join(said)}")
    return CheckLine(
        item, Status.PASS, f"flags {rep.flags:#06x}: attitude, velocity and position valid"
    )


def _accuracy(rep: EstimatorReport, lim: PreflightLimits) -> CheckLine:
    """(Once there is an ESTIMATOR_STATUS: until then the estimator line waits for it.)"""
    item = "position accuracy"
    need = ACCURACY_SHARE * lim.tolerance_m
    figure = (
        f"{rep.horiz_accuracy_m * 100:.2f} cm horizontal, {rep.vert_accuracy_m * 100:.2f} cm "
        f"vertical (1 sigma)"
    )
    rule = f"at most {need * 100:.2f} cm, a third of the tolerance {lim.tolerance_m * 100:g} cm"
    worst = max(rep.horiz_accuracy_m, rep.vert_accuracy_m)
    if not math.isfinite(worst) or worst > need * (1.0 + 1e-9):
        return CheckLine(item, Status.FAIL, f"{figure}: must be {rule}")
    return CheckLine(item, Status.PASS, f"{figure}, {rule}")


def _source(params: dict[str, float | None], source: str) -> CheckLine:
    """EKF2's aiding for ``estimation.position_source`` (vision or gps), each missing setting
    named with the value to set."""
    item = f"position source ({source})"
    values = {p: params.get(p) for p in EKF2_PARAMS}
    if any(v is None for v in values.values()):
        waiting = ", ".join(p for p, v in values.items() if v is None)
        return CheckLine(item, Status.WAIT, f"{waiting} not read back yet")
    ev, gps, hgt = (int(values[p] or 0) for p in EKF2_PARAMS)
    hgt_name = HEIGHT_REFERENCES.get(hgt, f"unknown ({hgt})")
    aid, bits, want_hgt = (
        ("EKF2_EV_CTRL", ev, 3) if source == "vision" else ("EKF2_GPS_CTRL", gps, 1)
    )
    missing = [axis for bit, axis in ((1, "horizontal"), (2, "vertical")) if not bits & bit]
    what = "external-vision" if source == "vision" else "GNSS"
    full = "15 with velocity and yaw" if source == "vision" else "7 with velocity"
    wrong = (
        [
            f"{aid} = {bits} fuses no {what} {' or '.join(missing)} position: set bits 0 and 1 "
            f"(3, or {full})"
        ]
        if missing
        else []
    )
    if hgt != want_hgt:
        wanted = HEIGHT_REFERENCES[want_hgt]
        wrong.append(f"EKF2_HGT_REF = {hgt} ({hgt_name}): set {want_hgt} ({wanted})")
    said = f"{aid} {bits}, EKF2_HGT_REF {hgt} ({hgt_name})"
    if wrong:
        return CheckLine(item, Status.FAIL, "; ".join(wrong))
    return CheckLine(item, Status.PASS, said)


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
