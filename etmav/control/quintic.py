"""The launch: a quintic per axis from rest to a given (p, v, a), and the spawn point whose launch
needs the least jerk. PX4 holds a vehicle still until OFFBOARD engages, so a scenario that starts
moving (a random initial state of the paper's docking) is flown into along one of these.

Pure mathematics: no I/O, no clock.
"""

from __future__ import annotations

import numpy as np


class QuinticReference:
    """x*(t) per axis along quintics from (p, v, a) at ``t0`` to (p, v, a) at ``t0 + T``; the same
    ``reference(t) -> (x (3,), jerk)`` shape as an executor, one object per axis."""

    def __init__(self, t0: float, duration_s: float, start: np.ndarray, end: np.ndarray) -> None:
        self.t0 = t0
        self.duration_s = duration_s
        self.coeffs = quintic_coefficients(start, end, duration_s)
        self._c = tuple(float(c) for c in self.coeffs)  # plain floats for the hot path

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(p, v, a, jerk) at time t in plain floats (on the setpoint's path: numpy scalars' per
        operation cost would be most of it); before t0 the start, past the end the end state
        with no jerk."""
        tau = min(max(t - self.t0, 0.0), self.duration_s)
        c0, c1, c2, c3, c4, c5 = self._c
        p = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        a = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))
        j = 6 * c3 + tau * (24 * c4 + tau * 60 * c5)
        return p, v, a, (0.0 if t - self.t0 > self.duration_s else j)

    def reference(self, t: float) -> tuple[np.ndarray, float]:
        p, v, a, j = self.at(t)
        return np.array([p, v, a]), j


def quintic_coefficients(start: np.ndarray, end: np.ndarray, duration_s: float) -> np.ndarray:
    """c0..c5 of p(t) = sum c_k t^k with (p, v, a)(0) = start and (p, v, a)(T) = end."""
    T = float(duration_s)
    if not T > 0:
        raise ValueError(f"duration_s must be > 0, got {duration_s!r}")
    m = np.array(
        [
            [1, 0, 0, 0, 0, 0],
            [0, 1, 0, 0, 0, 0],
            [0, 0, 2, 0, 0, 0],
            [1, T, T**2, T**3, T**4, T**5],
            [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
            [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
        ],
        dtype=float,
    )
    return np.linalg.solve(m, np.concatenate([np.asarray(start, float), np.asarray(end, float)]))


def launch_start_ned_m(initial_state: np.ndarray, duration_s: float) -> np.ndarray:
    """Where to be at rest so that the launch quintic to ``initial_state`` (rows p, v, a; columns
    n, e, d) has the least integral of squared jerk: the spawn point a simulator should use."""
    x = np.asarray(initial_state, dtype=float)
    taus = np.linspace(0.0, duration_s, 64)
    out = np.empty(3)
    for i in range(3):
        end = x[:, i]

        def jerk(p_start: float, end: np.ndarray = end) -> np.ndarray:
            c = quintic_coefficients(np.array([p_start, 0.0, 0.0]), end, duration_s)
            return np.asarray(6 * c[3] + taus * (24 * c[4] + taus * 60 * c[5]), dtype=float)

        j0, j1 = jerk(0.0), jerk(1.0) - jerk(0.0)  # jerk is affine in the start position
        out[i] = -float(j0 @ j1) / float(j1 @ j1)
    return out
