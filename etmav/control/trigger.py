"""Event triggers of the closed loop (10): send-on-delta (9) and the timer (8).

Flow set C = C_δ ∩ C_τ and jump set D = D_δ ∪ D_τ, written as jump-set functions that are >= 0
exactly on D:

- g_δ(ξ) = |x − x*(τ; x̂, q, p)|_W − δ   (D_δ: the state left the δ-tube around the plan)
- g_τ(ξ) = τ − η(x̂, q, p)               (D_τ: the timer ran out)

|e|_W = sqrt(Σ w_i e_i²) is the Euclidean norm (the paper's) when all weights are 1; weights let a
deployment trust some components (e.g. a noisy acceleration estimate) less.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

TIMER = "timer"
DELTA = "delta"


@dataclass(frozen=True)
class Trigger:
    """Send-on-delta threshold ``delta`` in the weighted norm with ``weights`` (None: all 1)."""

    delta: float
    weights: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.delta) and self.delta > 0):
            raise ValueError(f"delta must be a finite number > 0, got {self.delta!r}")
        if self.weights is not None:
            w = tuple(float(v) for v in self.weights)
            if not all(math.isfinite(v) and v > 0 for v in w):
                raise ValueError(f"trigger weights must be finite and > 0, got {self.weights!r}")
            object.__setattr__(self, "weights", w)

    def error(self, x: np.ndarray, x_star: np.ndarray) -> np.ndarray | float:
        """|x − x*|_W; for arrays of shape (N, n) an array (N,)."""
        e = np.asarray(x, dtype=float) - np.asarray(x_star, dtype=float)
        if self.weights is not None:
            e = e * np.sqrt(np.asarray(self.weights))
        if e.ndim == 1:
            return float(math.sqrt(float(e @ e)))
        return np.sqrt(np.einsum("ij,ij->i", e, e))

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
