"""Optimal-control solvers, one per edge (q, p) of the mode graph: the OCP (5) of the paper.

A solver maps the sampled state x̂ to a :class:`Trajectory`: the unique optimal pair
τ ↦ (x*(τ; x̂, q, p), u*(τ; x̂, q, p)) of Assumption 2 and the timer bound η(x̂, q, p).
Trajectories are frozen values that a planner can send and an executor can evaluate exactly.

Shapes: states are (n,) for a scalar τ and (len(τ), n) for an array of τ; inputs likewise with m.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from etmav.control import mintime
from etmav.control.lqr import LqrGain


class Trajectory(Protocol):
    """An optimal state/input pair from x̂ and its timer bound η."""

    @property
    def kind(self) -> str: ...

    @property
    def x_hat(self) -> tuple[float, ...]: ...

    @property
    def eta(self) -> float: ...

    def state_at(self, tau: float | np.ndarray) -> np.ndarray: ...

    def input_at(self, tau: float | np.ndarray) -> np.ndarray: ...


class OcpSolver(Protocol):
    def solve(self, x_hat: np.ndarray) -> Trajectory: ...


# --------------------------------------------------------------------------------------------
# minimum time (edge (1, 2) of the paper)


@dataclass(frozen=True)
class MinTimeTrajectory:
    """Bang-bang time-optimal arc to the origin; η = max(T − margin, 0)."""

    solution: mintime.MinTimeSolution
    eta: float
    kind: str = "mintime"

    @property
    def x_hat(self) -> tuple[float, ...]:
        return tuple(self.solution.x0)

    @property
    def duration(self) -> float:
        return self.solution.duration

    def state_at(self, tau: float | np.ndarray) -> np.ndarray:
        return self.solution.at(tau)

    def input_at(self, tau: float | np.ndarray) -> np.ndarray:
        u = np.asarray(self.solution.jerk_at(tau), dtype=float)
        return u[..., None] if u.ndim else u.reshape(1)


@dataclass(frozen=True)
class MinTimeSolver:
    """Minimum time to the origin for the triple integrator with |u| <= max_jerk.

    ``timer_margin_s``: the timer fires this long before the arc ends (the reference code uses
    1e-4 s), so that the re-plan happens on the arc, never after it. The margin is capped at
    ``MAX_MARGIN_FRACTION`` of the arc: with a high max_jerk an arc may be shorter than the
    margin, and a timer at 0 would jump again at once (a Zeno loop).
    """

    MAX_MARGIN_FRACTION = 1e-3

    max_jerk: float = 1.0
    timer_margin_s: float = 1e-4

    def __post_init__(self) -> None:
        if not (np.isfinite(self.max_jerk) and self.max_jerk > 0):
            raise ValueError(f"max_jerk must be a finite number > 0, got {self.max_jerk!r}")
        if not (np.isfinite(self.timer_margin_s) and self.timer_margin_s >= 0):
            raise ValueError(f"timer_margin_s must be >= 0, got {self.timer_margin_s!r}")

    def solve(self, x_hat: np.ndarray) -> MinTimeTrajectory:
        sol = mintime.solve(x_hat, self.max_jerk)
        margin = min(self.timer_margin_s, self.MAX_MARGIN_FRACTION * sol.duration)
        return MinTimeTrajectory(sol, sol.duration - margin)


# --------------------------------------------------------------------------------------------
# LQR (self-loop (2, 2) of the paper)


@dataclass(frozen=True)
class LqrTrajectory:
    """x*(τ) = exp((A − BK)τ) x̂, u*(τ) = −K x*(τ); η = τ̄ (a constant)."""

    gain: LqrGain
    x_hat: tuple[float, ...]
    eta: float
    kind: str = "lqr"

    def state_at(self, tau: float | np.ndarray) -> np.ndarray:
        return self.gain.predict(np.asarray(self.x_hat), tau)

    def input_at(self, tau: float | np.ndarray) -> np.ndarray:
        return self.gain.input(np.asarray(self.x_hat), tau)


@dataclass(frozen=True, eq=False)
class LqrSolver:
    gain: LqrGain
    tau_bar: float = 1.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.tau_bar) and self.tau_bar > 0):
            raise ValueError(f"tau_bar must be a finite number > 0, got {self.tau_bar!r}")

    def solve(self, x_hat: np.ndarray) -> LqrTrajectory:
        x = np.asarray(x_hat, dtype=float)
        return LqrTrajectory(self.gain, tuple(float(v) for v in x), float(self.tau_bar))
