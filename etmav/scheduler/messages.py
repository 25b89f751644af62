"""The plan link's messages: :class:`~etmav.control.controller.Plan` and
:class:`~etmav.control.controller.EventReport` to and from the ``etmav_plan`` dialect
(:mod:`etmav.scheduler.dialect`), whose code pymavlink generates.

What reproduces a plan exactly on the other end:

- a minimum-time plan sends its start state, duration, jerk bound, switch times and the sign of the
  jerk on each arc as doubles and small integers; mintime's jerks are exactly ``±max_jerk`` (or
  ``0.0`` at the origin), so ``sign * max_jerk`` gives back the same bits and the decoded
  :class:`~etmav.control.mintime.MinTimeSolution` equals the original field for field;
- an LQR plan sends x̂, η and a *reference* to its gain, a 32-bit fingerprint of A, B and K
  (:func:`gain_fingerprint`), not K. The executor builds the gain from its configuration anyway
  (it holds the target with that LQR law when the planner is lost), and evaluates x*(τ) from the
  gain's modal form (V, λ, V⁻¹ of A − BK: 42 doubles, more than a MAVLink payload holds), which
  K alone would make it recompute. The reference costs 4 bytes where K costs 24, and it makes a
  disagreement visible: both ends build the gain with the same ``lqr`` call
  (:meth:`GainBook.for_controller`, as :func:`etmav.control.controller.dual_mode_triple_integrator`
  does), so a decoded plan evaluates bit for bit like the original, and a fingerprint the
  executor's book does not hold (the ends differ in Q, R or in a bit of K) is rejected as
  ``unknown_gain`` instead of flying another law.

Decoding is strict, since a plan steers the vehicle: non-finite numbers, an axis or an arc count
out of range, switch times outside (0, T) or out of order, or an unknown reason raise
:class:`PlanDecodeError` with a reason a link can count.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from etmav.control.controller import (
    TRIPLE_INTEGRATOR_A,
    TRIPLE_INTEGRATOR_B,
    ControllerConfig,
    EventReport,
    Plan,
)
from etmav.control.lqr import LqrGain, lqr
from etmav.control.mintime import MinTimeSolution
from etmav.control.ocp import LqrTrajectory, MinTimeTrajectory
from etmav.control.trigger import DELTA, TIMER
from etmav.core.errors import EtmavError, ParameterError, check_number
from etmav.mav import signing, wire
from etmav.scheduler import dialect

#: The report that asks for the first plan of a leg (the executor's ``START``).
START = "start"
#: Report reasons on the wire (the dialect's ETMAV_EVENT_REASON).
REASON_CODES = {START: 0, DELTA: 1, TIMER: 2}
_REASONS = {code: reason for reason, code in REASON_CODES.items()}
AXES = (0, 1, 2)
MAX_ARCS = 3
_UINT32 = 2**32


class PlanDecodeError(EtmavError):
    """A plan-link message that is not accepted. ``reason``: ``not_plan_link`` (another
    message), ``unknown_gain``, ``invalid`` (a value breaks a rule), or a wire rejection
    (:data:`etmav.mav.wire.REJECTIONS`)."""

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


@dataclass(frozen=True)
class ReportMessage:
    """An event report of one vehicle's executor on one axis (0, 1, 2: north, east, down)."""

    vehicle: int
    axis: int
    report: EventReport

    def __post_init__(self) -> None:
        _check_ids(self.vehicle, self.axis)


@dataclass(frozen=True)
class PlanMessage:
    """A plan for one vehicle's executor on one axis."""

    vehicle: int
    axis: int
    plan: Plan

    def __post_init__(self) -> None:
        _check_ids(self.vehicle, self.axis)


PlanLinkMessage = ReportMessage | PlanMessage


def _check_ids(vehicle: int, axis: int) -> None:
    if not (isinstance(vehicle, int) and 1 <= vehicle <= 255):
        raise ParameterError("vehicle", f"must be a MAVLink system id 1..255, got {vehicle!r}")
    if axis not in AXES:
        raise ParameterError("axis", f"must be 0, 1 or 2 (north, east, down), got {axis!r}")


# ---------------------------------------------------------------------------------------------
# LQR gains by reference


def gain_fingerprint(gain: LqrGain) -> int:
    """The 32-bit reference of a gain: the first 4 bytes (little-endian) of BLAKE2b over A, B and
    K as little-endian doubles."""
    h = hashlib.blake2b(digest_size=4)
    for m in (gain.A, gain.B, gain.K):
        h.update(np.ascontiguousarray(m, dtype="<f8").tobytes())
    return int.from_bytes(h.digest(), "little")


class GainBook:
    """The LQR gains one end of the link can build, by fingerprint."""

    def __init__(self, gains: Iterable[LqrGain]) -> None:
        self._gains = {gain_fingerprint(g): g for g in gains}

    @classmethod
    def for_controller(cls, cfg: ControllerConfig) -> GainBook:
        """The gain of the triple integrator's LQR mode with the config's Q and R (the same
        ``lqr`` call as :func:`etmav.control.controller.dual_mode_triple_integrator`)."""
        return cls([lqr(TRIPLE_INTEGRATOR_A, TRIPLE_INTEGRATOR_B, cfg.Q_matrix, [[cfg.R]])])

    def reference(self, gain: LqrGain) -> int:
        """The gain's fingerprint; ParameterError if this book cannot build it."""
        ref = gain_fingerprint(gain)
        if ref not in self._gains:
            raise ParameterError("gain", f"is not in the gain book (fingerprint {ref:#010x})")
        return ref

    def gain(self, ref: int) -> LqrGain:
        try:
            return self._gains[ref]
        except KeyError:
            raise PlanDecodeError("unknown_gain", f"no gain with fingerprint {ref:#010x}") from None


# ---------------------------------------------------------------------------------------------
# to the dialect's messages


def encode_report(item: ReportMessage) -> Any:
    """The ETMAV_EVENT_REPORT message (a pymavlink message object) of a report."""
    r = item.report
    if r.reason not in REASON_CODES:
        raise ParameterError(
            "reason", f"must be one of {', '.join(REASON_CODES)}; got {r.reason!r}"
        )
    _check_uint32("plan_seq", r.plan_seq)
    check_number("t", r.t)
    x = _state("x", r.x)
    cls = dialect.message_class(dialect.EVENT_REPORT)
    return cls(item.vehicle, item.axis, r.plan_seq, r.t, x, REASON_CODES[r.reason])


def encode_plan(item: PlanMessage, gains: GainBook) -> Any:
    """The ETMAV_PLAN_MINTIME or ETMAV_PLAN_LQR message of a plan."""
    plan = item.plan
    _check_uint32("seq", plan.seq)
    for name, v in (("q", plan.q), ("p", plan.p)):
        if not (isinstance(v, int) and 0 <= v <= 255):
            raise ParameterError(name, f"must be a mode number 0..255, got {v!r}")
    check_number("t0", plan.t0)
    check_number("eta", plan.eta)
    head = (item.vehicle, item.axis, plan.seq, plan.t0, plan.q, plan.p)
    traj = plan.trajectory
    if isinstance(traj, MinTimeTrajectory):
        sol = traj.solution
        n = len(sol.jerk)
        if not (1 <= n <= MAX_ARCS and len(sol.switch_times) == n - 1):
            raise ParameterError("trajectory", f"has {n} arcs and {len(sol.switch_times)} switches")
        switches = [*sol.switch_times, *[0.0] * (MAX_ARCS - n)]
        signs = [*(_jerk_sign(j, sol.max_jerk) for j in sol.jerk), *[0] * (MAX_ARCS - n)]
        cls = dialect.message_class(dialect.PLAN_MINTIME)
        x0 = _state("x_hat", sol.x0)
        return cls(*head, x0, traj.eta, sol.duration, sol.max_jerk, switches, n, signs)
    if isinstance(traj, LqrTrajectory):
        cls = dialect.message_class(dialect.PLAN_LQR)
        return cls(*head, _state("x_hat", traj.x_hat), traj.eta, gains.reference(traj.gain))
    raise ParameterError("trajectory", f"must be minimum-time or LQR, got {type(traj).__name__}")


def encode(item: PlanLinkMessage, gains: GainBook) -> Any:
    return encode_report(item) if isinstance(item, ReportMessage) else encode_plan(item, gains)


def _check_uint32(name: str, v: int) -> None:
    if not (isinstance(v, int) and 0 <= v < _UINT32):
        raise ParameterError(name, f"must be an integer 0..2^32-1, got {v!r}")


def _state(name: str, x: Sequence[float]) -> list[float]:
    values = [float(v) for v in x]
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ParameterError(name, f"must be 3 finite numbers, got {list(x)!r}")
    return values


def _jerk_sign(j: float, max_jerk: float) -> int:
    if j == max_jerk:
        return 1
    if j == -max_jerk:
        return -1
    if j == 0.0 and math.copysign(1.0, j) > 0:
        return 0
    raise ParameterError("jerk", f"must be ±max_jerk = ±{max_jerk!r} or 0.0, got {j!r}")


# ---------------------------------------------------------------------------------------------
# from the dialect's messages


def decode(msg: Any, gains: GainBook) -> PlanLinkMessage:
    """A plan-link message (a pymavlink message object of the dialect) back into its value."""
    kind = msg.get_type()
    try:
        if kind == dialect.EVENT_REPORT:
            return _decode_report(msg)
        if kind == dialect.PLAN_MINTIME:
            return PlanMessage(msg.vehicle, msg.axis, _plan(msg, _mintime(msg)))
        if kind == dialect.PLAN_LQR:
            x_hat = _finite("x_hat", msg.x_hat)
            traj = LqrTrajectory(gains.gain(msg.gain), x_hat, _eta(msg))
            return PlanMessage(msg.vehicle, msg.axis, _plan(msg, traj))
    except (ParameterError, ValueError) as exc:
        raise PlanDecodeError("invalid", f"{kind}: {exc}") from None
    raise PlanDecodeError("not_plan_link", f"{kind} is not a plan-link message")


def _decode_report(msg: Any) -> ReportMessage:
    reason = _REASONS.get(msg.reason)
    if reason is None:
        raise ParameterError("reason", f"must be one of {sorted(_REASONS)}, got {msg.reason}")
    t = _finite("time", (msg.time,))[0]
    report = EventReport(msg.plan_seq, t, _finite("x", msg.x), reason)
    return ReportMessage(msg.vehicle, msg.axis, report)


def _plan(msg: Any, trajectory: MinTimeTrajectory | LqrTrajectory) -> Plan:
    t0 = _finite("t0", (msg.t0,))[0]
    return Plan(msg.seq, t0, msg.q, msg.p, trajectory)


def _mintime(msg: Any) -> MinTimeTrajectory:
    n = msg.arcs
    if not 1 <= n <= MAX_ARCS:
        raise ParameterError("arcs", f"must be 1..{MAX_ARCS}, got {n}")
    duration = check_number("duration", msg.duration, ge=0)
    max_jerk = check_number("max_jerk", msg.max_jerk, gt=0)
    switches = _finite("switch_times", msg.switch_times[: n - 1])
    bounds = (0.0, *switches, duration)
    if switches and not all(a < b for a, b in zip(bounds, bounds[1:], strict=False)):
        raise ParameterError("switch_times", f"must ascend inside (0, {duration!r}): {switches}")
    signs = msg.jerk_sign[:n]
    if any(s not in (-1, 0, 1) for s in signs) or (0 in signs and (n, duration) != (1, 0.0)):
        raise ParameterError("jerk_sign", f"must be ±1 (0 only at the origin), got {signs}")
    jerk = tuple(float(s) * max_jerk for s in signs)
    x0 = _finite("x_hat", msg.x_hat)
    return MinTimeTrajectory(MinTimeSolution(x0, max_jerk, duration, switches, jerk), _eta(msg))


def _eta(msg: Any) -> float:
    return check_number("eta", msg.eta, ge=0)


def _finite(name: str, values: Sequence[float]) -> Any:
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) for v in out):
        raise ParameterError(name, f"must be finite, got {list(out)}")
    return out


# ---------------------------------------------------------------------------------------------
# frames


class PlanLinkCodec:
    """Plan-link values to whole MAVLink 2 frames and back, for one sender.

    With a ``key`` (32 bytes) the link is signed like the autopilot link (:mod:`etmav.mav.signing`):
    pymavlink signs every frame sent (``link_id``, timestamps from ``now_unix_s`` on), and
    :meth:`unpack` accepts only frames whose signature :class:`~etmav.mav.signing.Verifier`
    checks and whose timestamp is newer than their stream's.
    """

    def __init__(
        self,
        gains: GainBook,
        system_id: int,
        component_id: int,
        *,
        key: bytes | None = None,
        link_id: int = 0,
        now_unix_s: float | None = None,
    ) -> None:
        module = dialect.load()
        self.gains = gains
        self.mav = module.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self._decoder = wire.Decoder(module)  # never checks signatures: the verifier does
        self._verifier: signing.Verifier | None = None
        if key is not None:
            if len(key) != signing.KEY_BYTES:
                raise ParameterError("key", f"must be {signing.KEY_BYTES} bytes, got {len(key)}")
            if now_unix_s is None:
                raise ParameterError("now_unix_s", "must be given with a key (the signing clock)")
            signing.sign_with(self.mav, key, link_id, now_unix_s)
            self._verifier = signing.Verifier(key, now_unix_s)

    def pack(self, item: PlanLinkMessage) -> bytes:
        """The next frame (sequence number and, when signing, timestamp advance)."""
        frame = bytes(encode(item, self.gains).pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return frame

    def unpack(self, frame: bytes) -> PlanLinkMessage:
        """A whole frame back into its value; :class:`PlanDecodeError` if it is not accepted
        (reasons: ``unsigned``, ``bad_signature``, ``replayed`` on a signed link, the wire's,
        and :func:`decode`'s)."""
        v = self._verifier
        if v is not None:
            if not wire.is_signed(frame):
                raise PlanDecodeError("unsigned", "an unsigned frame on a signed link")
            replayed = v.replayed
            if not v.check(frame):
                reason = "replayed" if v.replayed > replayed else "bad_signature"
                raise PlanDecodeError(reason, "the frame's signature is not accepted")
        try:
            msg = self._decoder.decode(frame)
        except wire.FrameError as exc:
            raise PlanDecodeError(exc.reason, str(exc)) from None
        return decode(msg, self.gains)


def max_frame_size(message: str, *, signed: bool = False) -> int:
    """Bytes on the wire of one frame of a plan-link message with its whole payload: MAVLink 2's
    10-byte header, the payload, the 2-byte checksum and, signed, the 13-byte signature. A frame
    is shorter by the payload's trailing zero bytes (MAVLink 2 trims them): ``len`` of
    :meth:`PlanLinkCodec.pack`'s frame is the exact figure of one message."""
    size = int(dialect.message_class(message).unpacker.size)
    return wire.HEADER_LEN_V2 + size + wire.CHECKSUM_LEN + (wire.SIGNATURE_LEN if signed else 0)


def max_frame_sizes(*, signed: bool = False) -> dict[str, int]:
    """:func:`max_frame_size` of every plan-link message, by name."""
    return {name: max_frame_size(name, signed=signed) for name in dialect.MESSAGES}
