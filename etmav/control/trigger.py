"""Triggers of the closed loop (10): the paper's event trigger, send-on-delta (9) and the timer
(8), and a periodic (time-triggered) trigger, the baseline of ordinary MPC.

Flow set C = C_δ ∩ C_τ and jump set D = D_δ ∪ D_τ, written as jump-set functions that are >= 0
exactly on D. :class:`Trigger` (event-triggered):

- g_δ(ξ) = |x − x*(τ; x̂, q, p)|_W − δ   (D_δ: the state left the δ-tube around the plan)
- g_τ(ξ) = τ − η(x̂, q, p)               (D_τ: the timer ran out)

:class:`PeriodicTrigger` (periodic MPC: re-plan every period from the sampled state):

- g_δ(ξ) = −1 everywhere                (D_δ = ∅: no send-on-delta)
- g_τ(ξ) = τ − period                   (D_τ: a period has passed since the last plan; the
                                         plan's own η is not used)

Both have the shape of :class:`TriggerRule`; the closed loop of :mod:`etmav.hybrid.closed_loop`
takes either.

|e|_W = sqrt(Σ w_i e_i²) is the Euclidean norm (the paper's) when all weights are 1; weights let a
deployment trust some components (e.g. a noisy acceleration estimate) less.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

TIMER = "timer"
DELTA = "delta"
#: g_δ of a trigger without send-on-delta. A finite constant, not −inf: the event search takes
#: differences of sampled g values, and −inf − (−inf) is NaN.
NO_DELTA = -1.0


class TriggerRule(Protocol):
    """The jump-set functions of a trigger (the module docstring gives them) and its sampled check.

    Shapes: x, x_star (n,) give floats; (N, n) give arrays (N,); tau likewise scalar or (N,).
    """

    def error(self, x: np.ndarray, x_star: np.ndarray) -> np.ndarray | float: ...

    def delta_function(self, x: np.ndarray, x_star: np.ndarray) -> np.ndarray | float: ...

    def timer_function(self, tau: float | np.ndarray, eta: float) -> float | np.ndarray: ...

    def check(self, tau: float, eta: float, x: np.ndarray, x_star: np.ndarray) -> str | None: ...


def _check_weights(weights: tuple[float, ...] | None) -> tuple[float, ...] | None:
    if weights is None:
        return None
    w = tuple(float(v) for v in weights)
    if not all(math.isfinite(v) and v > 0 for v in w):
        raise ValueError(f"trigger weights must be finite and > 0, got {weights!r}")
    return w


def weighted_error(
    x: np.ndarray, x_star: np.ndarray, weights: tuple[float, ...] | None = None
) -> np.ndarray | float:
    """|x − x*|_W; for arrays of shape (N, n) an array (N,)."""
    e = np.asarray(x, dtype=float) - np.asarray(x_star, dtype=float)
    if weights is not None:
        e = e * np.sqrt(np.asarray(weights))
    if e.ndim == 1:
        return float(math.sqrt(float(e @ e)))
    norms: np.ndarray = np.sqrt(np.einsum("ij,ij->i", e, e))
    return norms


@dataclass(frozen=True)
class Trigger:
    """Send-on-delta threshold ``delta`` in the weighted norm with ``weights`` (None: all 1)."""

    delta: float
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delta) and self.delta > 0):
            raise ValueError(f"delta must be a finite number > 0, got {self.delta!r}")
        object.__setattr__(self, "weights", _check_weights(self.weights))

    def error(self, x: np.ndarray, x_star: np.ndarray) -> np.ndarray | float:
        """|x − x*|_W; for arrays of shape (N, n) an array (N,)."""
        return weighted_error(x, x_star, self.weights)

    def delta_function(self, x: np.ndarray, x_star: np.ndarray) -> np.ndarray | float:
        """g_δ = |x − x*|_W − δ: >= 0 on D_δ, <= 0 on C_δ."""
        return self.error(x, x_star) - self.delta

    @staticmethod
    def timer_function(tau: float | np.ndarray, eta: float) -> float | np.ndarray:
        """g_τ = τ − η: >= 0 on D_τ, <= 0 on C_τ."""
        return tau - eta

    def check(self, tau: float, eta: float, x: np.ndarray, x_star: np.ndarray) -> str | None:
        """The reason the trigger fires at this sample (``timer`` before ``delta``), or None."""
        if tau >= eta:
            return TIMER
        if self.error(x, x_star) >= self.delta:
            return DELTA
        return None

    def unit_ball_P_bound(self, P: np.ndarray) -> float:
        """max of eᵀPe over the trigger's unit ball {|e|_W <= 1}."""
        w = np.ones(P.shape[0]) if self.weights is None else np.asarray(self.weights)
        s = 1.0 / np.sqrt(w)
        return float(np.max(np.linalg.eigvalsh(P * np.outer(s, s))))


@dataclass(frozen=True)
class PeriodicTrigger:
    """Periodic MPC: an event every ``period_s`` seconds of τ (the time since the last plan),
    whatever the plan's timer bound η; no send-on-delta. ``weights`` only shape :meth:`error`,
    the tracking error a report measures (None: all 1)."""

    period_s: float
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0):
            raise ValueError(f"period_s must be a finite number > 0, got {self.period_s!r}")
        object.__setattr__(self, "weights", _check_weights(self.weights))

    def error(self, x: np.ndarray, x_star: np.ndarray) -> np.ndarray | float:
        """|x − x*|_W; for arrays of shape (N, n) an array (N,)."""
        return weighted_error(x, x_star, self.weights)

    def delta_function(self, x: np.ndarray, x_star: np.ndarray) -> np.ndarray | float:
        """g_δ = NO_DELTA (< 0) everywhere: D_δ is empty."""
        xv = np.asarray(x)
        return NO_DELTA if xv.ndim == 1 else np.full(xv.shape[0], NO_DELTA)

    def timer_function(self, tau: float | np.ndarray, eta: float) -> float | np.ndarray:
        """g_τ = τ − period: >= 0 on D_τ. ``eta`` (the plan's bound) is ignored."""
        return tau - self.period_s

    def check(self, tau: float, eta: float, x: np.ndarray, x_star: np.ndarray) -> str | None:
        """``timer`` once a period has passed since the plan, else None."""
        return TIMER if tau >= self.period_s else None
