"""Exact evaluation of one plan's x*(τ) and u*(τ) in plain floats: the executor's hot path.

A minimum-time plan is evaluated arc by arc with :func:`etmav.control.mintime.integrate` from the
start states of :meth:`~etmav.control.mintime.MinTimeSolution.arcs` (the same operations as the
solution's own ``at``, so the same bits); an LQR plan is expanded once in the closed loop's
eigenvectors from :attr:`~etmav.control.lqr.LqrGain.modal_form` and summed in real arithmetic
(a conjugate pair of modes once, as twice its real part). A call then costs a few
microseconds instead of numpy's tens. Same semantics as
:meth:`etmav.control.controller.Plan.state_at` and ``input_at`` (tested against them).

Pure mathematics: no I/O, no clock.
"""

from __future__ import annotations

import math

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
        #: an LQR plan's modes in real arithmetic: (λ, w) of each real one, (σ, ω, Re w, Im w)
        #: of each conjugate pair (once, doubled): e^{λτ} w summed without a complex number
        self._real: tuple[tuple[float, tuple[float, ...]], ...] = ()
        self._pairs: tuple[tuple[float, float, tuple[float, ...], tuple[float, ...]], ...] = ()
        self._real_ok = False
        if isinstance(traj, MinTimeTrajectory):
            sol = traj.solution
            self._arcs = sol.arcs()
            self._duration = float(sol.duration)
            self._end = sol.end_state()
        elif isinstance(traj, LqrTrajectory) and traj.gain.modal_form is not None:
            vecs, lams, inv = traj.gain.modal_form
            coeffs = inv @ np.asarray(traj.x_hat, dtype=complex)
            modes = [
                (complex(lams[k]), tuple(complex(vecs[i, k] * coeffs[k]) for i in range(3)))
                for k in range(3)
            ]
            self._k = tuple(float(v) for v in np.asarray(traj.gain.K).reshape(-1))
            self._real_form(modes)

    def _real_form(self, modes: list[tuple[complex, tuple[complex, ...]]]) -> None:
        """Split the modes into real ones and conjugate pairs (the eigen data of a real matrix:
        LAPACK returns the pairs exactly conjugate); if they do not pair up, :meth:`at` takes
        the plan's own (matrix exponential) evaluation."""

        def order(z: complex) -> tuple[float, float]:
            return z.imag, z.real

        upper = sorted((m for m in modes if m[0].imag > 0.0), key=lambda m: order(m[0]))
        lower = sorted((m[0].conjugate() for m in modes if m[0].imag < 0.0), key=order)
        if [lam for lam, _ in upper] != lower:
            return
        self._real = tuple(
            (lam.real, tuple(c.real for c in w)) for lam, w in modes if lam.imag == 0.0
        )
        self._pairs = tuple(
            (lam.real, lam.imag, tuple(2.0 * c.real for c in w), tuple(2.0 * c.imag for c in w))
            for lam, w in upper
        )
        self._real_ok = True

    @property
    def modal(self) -> bool:
        """Whether an LQR plan is summed from its modes (else the plan's matrix exponential)."""
        return self._real_ok

    def at(self, t: float) -> Reference:
        """(p, v, a, u) at time t; before t0 the start, after a minimum-time arc its end."""
        tau = t - self.t0
        if self._arcs:
            return self._mintime(tau)
        if self._real_ok:
            x0 = x1 = x2 = 0.0
            for lam, w in self._real:
                e = math.exp(lam * tau)
                x0 += e * w[0]
                x1 += e * w[1]
                x2 += e * w[2]
            for sigma, omega, a, b in self._pairs:  # 2 Re(e^{(σ+iω)τ} w)
                e = math.exp(sigma * tau)
                c, s = e * math.cos(omega * tau), e * math.sin(omega * tau)
                x0 += c * a[0] - s * b[0]
                x1 += c * a[1] - s * b[1]
                x2 += c * a[2] - s * b[2]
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
