"""How far ahead a report predicts, and the prediction (pure: times and states in, out).

A new plan cannot act at the sample that asked for it. The setpoints already sent fly the
current plan for a while (the autopilot link's round trip, half a setpoint period, the composer's
leads: :class:`Commitment`, from the composer), and the plan itself comes back after the plan
link's round trip (a planner in another process, a shared radio and its queue:
:class:`PlanLinkDelay`, measured). A plan planned from the sample would start in the past, from a
state the vehicle has left; its first arcs (often shorter than that horizon near the
minimum-time switching curve) would be flown by nobody, and the send-on-delta trigger would fire
again on its arrival (chattering under sensor noise; on a slow radio an event storm).

So a report carries the time at the end of the horizon and the state predicted there
(:func:`state_ahead`): the reference flown meanwhile plus the error at the sample carried by the
triple integrator without position or velocity feedback, its acceleration part decaying at the
rate the composer's attitude feedback removes it (horizontal axes; the thrust magnitude has no
feedback, so a vertical one stays). The new plan starts there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

#: plan-link round trips below this are taken as none (in process, a loopback socket)
MIN_PREDICTED_S = 0.01
#: weight of a new round-trip measurement in the estimate
SMOOTHING = 0.3


@dataclass(frozen=True)
class Commitment:
    """How far past a sample the setpoints already sent fly the current plans (s), and the rate
    (1/s, per axis n, e, d) at which the composer's feedback removes an acceleration error in
    the meantime (0: the error stays, as the thrust magnitude's does)."""

    ahead_s: float = 0.0
    acc_decay_1_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


NOTHING_COMMITTED = Commitment()


def carried(e: Sequence[float], ahead_s: float, k: float) -> tuple[float, float, float]:
    """The error (p, v, a) ``ahead_s`` = L later: the triple integrator without feedback on p and
    v, the acceleration error decaying at ``k`` (e2(s) = e2 exp(-k s); k = 0: exp(A L) e)."""
    e0, e1, e2 = float(e[0]), float(e[1]), float(e[2])
    L = ahead_s
    kl = k * L
    if kl > 1e-6:  # the integrals of exp(-k s) over [0, L], once and twice
        i1 = -math.expm1(-kl) / k
        i2 = (L - i1) / k
        decay = math.exp(-kl)
    else:
        i1, i2, decay = L, 0.5 * L * L, 1.0
    return e0 + L * e1 + i2 * e2, e1 + i1 * e2, decay * e2


def state_ahead(
    x: Sequence[float],
    ref_now: Sequence[float],
    ref_then: Sequence[float],
    ahead_s: float,
    k: float,
) -> tuple[float, float, float]:
    """The axis's (p, v, a) ``ahead_s`` past a sample ``x``: ``ref_then`` (the reference flown,
    then) plus the deviation ``x - ref_now`` carried (:func:`carried`)."""
    e = [float(x[i]) - float(ref_now[i]) for i in range(3)]
    c = carried(e, ahead_s, k)
    return float(ref_then[0]) + c[0], float(ref_then[1]) + c[1], float(ref_then[2]) + c[2]


class PlanLinkDelay:
    """The plan link's round trip: reports sent to plans taken, smoothed (``horizon_s``)."""

    def __init__(self, max_horizon_s: float) -> None:
        self.max_horizon_s = float(max_horizon_s)
        self.rtt_s: float | None = None  # smoothed
        self.last_rtt_s: float | None = None
        self.max_rtt_s = 0.0

    def observe(self, rtt_s: float) -> None:
        """A plan taken ``rtt_s`` after its report was sent."""
        if not math.isfinite(rtt_s) or rtt_s < 0.0:
            return
        self.last_rtt_s = rtt_s
        self.max_rtt_s = max(self.max_rtt_s, rtt_s)
        self.rtt_s = rtt_s if self.rtt_s is None else self.rtt_s + SMOOTHING * (rtt_s - self.rtt_s)

    @property
    def horizon_s(self) -> float:
        """How long a plan takes to come back: 0 on a fast link, at most ``max_horizon_s``."""
        if self.rtt_s is None or self.rtt_s < MIN_PREDICTED_S:
            return 0.0
        return min(self.rtt_s, self.max_horizon_s)
