"""Exact evaluation of one plan's x*(τ) and u*(τ) in plain floats: the executor's hot path.

A minimum-time plan is evaluated arc by arc with :func:`etmav.control.mintime.integrate` from the
start states of :meth:`~etmav.control.mintime.MinTimeSolution.arcs` (the same operations as the
solution's own ``at``, so the same bits); an LQR plan is expanded once in the closed loop's
eigenvectors from :attr:`~etmav.control.lqr.LqrGain.modal_form`. A call then costs a few
microseconds instead of numpy's tens. Same semantics as
:meth:`etmav.control.controller.Plan.state_at` and ``input_at`` (tested against them).

Pure mathematics: no I/O, no clock.
"""

from __future__ import annotations

import cmath

import numpy as np

from etmav.control import mintime
from etmav.control.controller import Plan
from etmav.control.ocp import LqrTrajectory, MinTimeTrajectory

#: (p, v, a, u) of one axis at one time
Reference = tuple[float, float, float, float]


class PlanEvaluator:
    """``at(t)`` = (x*(t − t0), u*(t − t0)) of one plan, as four floats."""

    def __init__(self, plan: Plan) -> None:
        self.plan = plan
        self.t0 = plan.t0
        self.eta = plan.eta
        traj = plan.trajectory
        self._arcs: tuple[tuple[float, tuple[float, float, float], float], ...] = ()
        self._modes: list[tuple[complex, tuple[complex, complex, complex]]] | None = None
        if isinstance(traj, MinTimeTrajectory):
            sol = traj.solution
            self._arcs = sol.arcs()
            self._duration = float(sol.duration)
            self._end = sol.end_state()
        elif isinstance(traj, LqrTrajectory) and traj.gain.modal_form is not None:
            vecs, lams, inv = traj.gain.modal_form
            coeffs = inv @ np.asarray(traj.x_hat, dtype=complex)
            self._modes = [
                (complex(lams[k]), tuple(complex(vecs[i, k] * coeffs[k]) for i in range(3)))  # type: ignore[misc]
                for k in range(3)
            ]
            self._k = tuple(float(v) for v in np.asarray(traj.gain.K).reshape(-1))

    def at(self, t: float) -> Reference:
        """(p, v, a, u) at time t; before t0 the start, after a minimum-time arc its end."""
        tau = t - self.t0
        if self._arcs:
            return self._mintime(tau)
        if self._modes is not None:
            x0 = x1 = x2 = 0.0
            for lam, w in self._modes:
                e = cmath.exp(lam * tau)
                x0 += (e * w[0]).real
                x1 += (e * w[1]).real
                x2 += (e * w[2]).real
            k = self._k
            return x0, x1, x2, -(k[0] * x0 + k[1] * x1 + k[2] * x2)
        x = self.plan.state_at(t)
        u = self.plan.input_at(t)
        return float(x[0]), float(x[1]), float(x[2]), float(np.asarray(u).reshape(-1)[0])

    def _mintime(self, tau: float) -> Reference:
        if tau >= self._duration:
            p, v, a = self._end
            return p, v, a, 0.0
        tau = max(tau, 0.0)
        start, state, j = self._arcs[0]
        for arc in self._arcs[1:]:
            if arc[0] > tau:
                break
            start, state, j = arc
        p, v, a = mintime.integrate(state[0], state[1], state[2], j, tau - start)
        return p, v, a, j
