"""The plan link's delay, measured and predicted over (pure: times and states in, out).

A plan answers a report after the link's round trip D (on a shared radio: its queue). Planned
from the state at the report, it would start D in the past, from a state the vehicle has left:
the executor keeps flying its current reference meanwhile, so the new plan's x*(τ) and the
vehicle disagree on arrival by what the old and the new plan did in D (in acceleration, D times
their jerks' difference), and the send-on-delta trigger fires again at once; on a slow link
that is an event storm.

So a report carries the state predicted to when its plan will act, t + D: along the reference
the executor flies until then, plus the deviation from it carried forward by the triple
integrator without feedback (position and velocity errors persist and integrate; the
acceleration error decays with the rotors' lag, the setpoints command the reference's
acceleration). The plan is then planned from that state at t + D and takes over at t + D.
D is the measured round trip (reports sent to plans taken, smoothed); below
``MIN_PREDICTED_S`` (a planner in the same process) nothing is predicted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

#: round trips below this are taken as none (in-process, a loopback socket)
MIN_PREDICTED_S = 0.01
#: weight of a new round-trip measurement in the estimate
SMOOTHING = 0.3


class PlanLinkDelay:
    """The round-trip estimate (``horizon_s``) and the state prediction over it."""

    def __init__(self, lag_s: float, max_horizon_s: float) -> None:
        self.lag_s = max(float(lag_s), 0.0)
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
        """How far ahead a report predicts: 0 on a fast link, at most ``max_horizon_s``."""
        if self.rtt_s is None or self.rtt_s < MIN_PREDICTED_S:
            return 0.0
        return min(self.rtt_s, self.max_horizon_s)

    def predict(
        self,
        x: Sequence[float] | np.ndarray,
        ref_now: Sequence[float],
        ref_then: Sequence[float],
        horizon_s: float,
    ) -> tuple[float, float, float]:
        """The axis's (p, v, a) ``horizon_s`` ahead: ``ref_then`` (the reference flown, then)
        plus the deviation ``x - ref_now`` carried forward."""
        e = np.asarray(x[:3], dtype=float) - np.asarray(ref_now[:3], dtype=float)
        d, tau = horizon_s, self.lag_s
        if tau > 0.0:
            k = math.exp(-d / tau)
            va = tau * (1.0 - k)  # ∫ e_a over D
            pa = tau * (d - va)  # ∫∫ e_a over D
        else:  # no lag: the acceleration error is gone at once
            k, va, pa = (0.0 if d > 0.0 else 1.0), 0.0, 0.0
        p = e[0] + d * e[1] + pa * e[2]
        v = e[1] + va * e[2]
        a = k * e[2]
        r = ref_then
        return float(r[0]) + p, float(r[1]) + v, float(r[2]) + a
