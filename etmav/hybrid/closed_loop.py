"""The closed loop (10) of the paper as a :class:`etmav.hybrid.simulation.HybridSystem`.

State ξ = (x, x̂, q, p, τ) packed as one vector [x (n), x̂ (n), q, p, τ]. Plant: the triple
integrator ẋ = Ax + B(u*(τ; x̂, q, p) + d(t)) with an input-matched disturbance d. The flow is
closed form whenever d has one (:class:`Sinusoid`, and d = 0): x(t) = x*(τ) + e(t) where the
tracking error obeys ė = Ae + Bd(t) independently of the plan, and e has an exact expression.

Jump-set functions: the trigger's own, g_0 = ``trigger.delta_function(x, x*(τ))`` (send-on-delta)
and g_1 = ``trigger.timer_function(τ, η)`` (timer); :class:`etmav.control.trigger.Trigger` makes
the paper's event-triggered loop, :class:`etmav.control.trigger.PeriodicTrigger` periodic MPC
(with ``arc_hold``, :class:`etmav.control.controller.ArcHold`, the event-triggered mode logic
for its re-plans; without, G at every jump).
Along an exact flow x − x*(τ) = e(t), so the loop hands the simulator g along the flow from e
alone (``exact_jump_functions``), without evaluating the plan.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from etmav.control.controller import (
    TRIPLE_INTEGRATOR_A,
    TRIPLE_INTEGRATOR_B,
    ArcHold,
    Event,
    Plan,
    Planner,
)
from etmav.control.trigger import DELTA, TIMER, TriggerRule
from etmav.hybrid.simulation import HybridSolution, HybridSystem, simulate

N = 3  # triple integrator
I_X = slice(0, N)
I_XHAT = slice(N, 2 * N)
I_Q, I_P, I_TAU = 2 * N, 2 * N + 1, 2 * N + 2
REASONS = (DELTA, TIMER)


@dataclass(frozen=True)
class Sinusoid:
    """d(t) = rho · sin(omega · t)."""

    rho: float = 0.0
    omega: float = 0.2 * math.pi

    def __call__(self, t: float | np.ndarray) -> float | np.ndarray:
        d: float | np.ndarray = self.rho * np.sin(self.omega * t)
        return d

    def error_response(self, t0: float, ts: np.ndarray) -> np.ndarray:
        """∫_{t0}^{t} e^{A(t−s)} B d(s) ds of the triple integrator, exact; shape (len(ts), 3)."""
        out = np.zeros((ts.size, N))
        if self.rho == 0.0 or self.omega == 0.0:
            return out  # no disturbance (sin(0 t) = 0)
        w, k = self.omega, self.rho / self.omega
        c0, s0 = math.cos(w * t0), math.sin(w * t0)
        dt = ts - t0
        wt = w * ts
        c, s = np.cos(wt), np.sin(wt)
        out[:, 2] = k * (c0 - c)
        out[:, 1] = k * (c0 * dt - (s - s0) / w)
        out[:, 0] = k * (c0 * dt * dt / 2 + (c - c0) / (w * w) + s0 * dt / w)
        return out

    def error_response_at(self, t0: float, t: float) -> tuple[float, float, float]:
        """:meth:`error_response` at one time, in scalar arithmetic (the event search's case)."""
        if self.rho == 0.0 or self.omega == 0.0:
            return (0.0, 0.0, 0.0)
        w, k = self.omega, self.rho / self.omega
        c0, s0 = math.cos(w * t0), math.sin(w * t0)
        dt = t - t0
        c, s = math.cos(w * t), math.sin(w * t)
        return (
            k * (c0 * dt * dt / 2 + (c - c0) / (w * w) + s0 * dt / w),
            k * (c0 * dt - (s - s0) / w),
            k * (c0 - c),
        )


def free_error(e0: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """e^{AΔ} e0 for the triple integrator; shape (len(dt), 3)."""
    out = np.empty((dt.size, N))
    e1, e2, e3 = float(e0[0]), float(e0[1]), float(e0[2])
    out[:, 0] = e1 + dt * (e2 + dt * (e3 / 2))
    out[:, 1] = e2 + e3 * dt
    out[:, 2] = e3
    return out


class ClosedLoop:
    """Builds H = (C, F, D, G) of (10) from a planner and a trigger; keeps the plans it made."""

    def __init__(
        self,
        planner: Planner,
        trigger: TriggerRule,
        disturbance: Sinusoid | Callable[[float], float] = Sinusoid(0.0),
        *,
        exact: bool = True,
        arc_hold: ArcHold | None = None,
    ) -> None:
        if planner.graph.dim != N:
            raise ValueError(
                "the closed loop is the triple integrator's: dim must be 3, "
                f"got {planner.graph.dim}"
            )
        if exact and not isinstance(disturbance, Sinusoid):
            raise ValueError(
                "an exact flow needs a Sinusoid disturbance; pass exact=False otherwise"
            )
        self.planner = planner
        self.trigger = trigger
        #: periodic MPC's mode logic (the event-triggered controller's); None: G at every jump
        self.arc_hold = arc_hold
        self.disturbance = disturbance
        self._plans: dict[tuple[bytes, int, int], Plan] = {}
        self._segment: tuple[tuple[float, bytes], Plan, np.ndarray] | None = None
        self.system = HybridSystem(
            jump_functions=self._jump_functions,
            jump_map=self._jump_map,
            exact_flow=self._exact_flow if exact else None,
            flow_map=None if exact else self._flow_map,
            exact_jump_functions=self._exact_jump_functions if exact else None,
        )

    # -- the plan of a state ------------------------------------------------------------------
    @staticmethod
    def _key(xi: np.ndarray) -> tuple[bytes, int, int]:
        return (xi[I_XHAT].tobytes(), int(xi[I_Q]), int(xi[I_P]))

    def plan_of(self, xi: np.ndarray) -> Plan:
        return self._plans[self._key(xi)]

    def initial_state(self, x0: object, t0: float = 0.0, mode: int | None = None) -> np.ndarray:
        """ξ(0, 0) = (x0, x0, q0, p0, 0): x̂ initialised to x0 as in the paper's section V."""
        plan = self.planner.plan(t0, x0, mode=mode)
        x = np.asarray(x0, dtype=float)
        xi = np.concatenate([x, x, [plan.q, plan.p, 0.0]])
        self._plans[self._key(xi)] = plan
        return xi

    # -- H = (C, F, D, G) -----------------------------------------------------------------------
    def _reference(self, xi: np.ndarray, taus: np.ndarray) -> np.ndarray:
        plan = self.plan_of(xi)
        return np.atleast_2d(plan.trajectory.state_at(taus))

    def _jump_functions(self, ts: np.ndarray, xis: np.ndarray) -> np.ndarray:
        trigger = self.trigger
        if ts.size == 1:  # the simulator's check of one state: scalar arithmetic
            xi = xis[0]
            plan = self.plan_of(xi)
            tau = float(xi[I_TAU])
            xstar = plan.trajectory.state_at(tau)
            return np.array(
                [[trigger.delta_function(xi[I_X], xstar), trigger.timer_function(tau, plan.eta)]]
            )
        out = np.empty((ts.size, 2))
        # rows that share (x̂, q, p) share a plan: evaluate each group vectorised
        ident = xis[:, I_XHAT.start : I_P + 1]
        if np.all(ident == ident[0]):
            groups = [np.arange(ts.size)]
        else:
            _, inverse = np.unique(ident, axis=0, return_inverse=True)
            groups = [np.flatnonzero(inverse.ravel() == g) for g in range(int(inverse.max()) + 1)]
        for sel in groups:
            plan = self.plan_of(xis[sel[0]])
            taus = xis[sel, I_TAU]
            xstar = np.atleast_2d(plan.trajectory.state_at(taus))
            out[sel, 0] = trigger.delta_function(xis[sel][:, I_X], xstar)
            out[sel, 1] = trigger.timer_function(taus, plan.eta)
        return out

    def _segment_start(self, t0: float, xi0: np.ndarray) -> tuple[Plan, np.ndarray]:
        """The plan of a flow segment and its initial tracking error e0 = x(t0) − x*(τ0)."""
        # a flow segment evaluates its start many times (sampling, then Brent): remember it
        seg = (t0, xi0.tobytes())
        if self._segment is not None and self._segment[0] == seg:
            return self._segment[1], self._segment[2]
        plan = self.plan_of(xi0)
        e0 = xi0[I_X] - plan.trajectory.state_at(float(xi0[I_TAU]))
        self._segment = (seg, plan, e0)
        return plan, e0

    def _error_along(self, t0: float, e0: np.ndarray, ts: np.ndarray) -> np.ndarray:
        """e(t) = x(t) − x*(τ(t)) along the flow from t0: free response plus the disturbance's."""
        d = self.disturbance
        assert isinstance(d, Sinusoid)
        if ts.size != 1:
            e: np.ndarray = free_error(e0, ts - t0) + d.error_response(t0, ts)
            return e
        t = float(ts[0])
        dt = t - t0
        e1, e2, e3 = float(e0[0]), float(e0[1]), float(e0[2])
        r1, r2, r3 = d.error_response_at(t0, t)
        return np.array([[e1 + dt * (e2 + dt * (e3 / 2)) + r1, e2 + e3 * dt + r2, e3 + r3]])

    def _exact_flow(self, t0: float, xi0: np.ndarray, ts: np.ndarray) -> np.ndarray:
        plan, e0 = self._segment_start(t0, xi0)
        taus = xi0[I_TAU] + (ts - t0)
        xstar = np.atleast_2d(plan.trajectory.state_at(taus))
        out = np.empty((ts.size, xi0.size))
        out[:, I_X] = xstar + self._error_along(t0, e0, ts)
        out[:, I_XHAT] = xi0[I_XHAT]
        out[:, I_Q] = xi0[I_Q]
        out[:, I_P] = xi0[I_P]
        out[:, I_TAU] = taus
        return out

    def _exact_jump_functions(self, t0: float, xi0: np.ndarray, ts: np.ndarray) -> np.ndarray:
        """g along the exact flow from (t0, ξ0): x − x* = e(t) needs no evaluation of the plan."""
        plan, e0 = self._segment_start(t0, xi0)
        e = self._error_along(t0, e0, ts)
        out = np.empty((ts.size, 2))
        out[:, 0] = self.trigger.delta_function(e, np.zeros_like(e))
        out[:, 1] = self.trigger.timer_function(xi0[I_TAU] + (ts - t0), plan.eta)
        return out

    def _flow_map(self, t: float, xi: np.ndarray) -> np.ndarray:
        plan = self.plan_of(xi)
        u = float(plan.trajectory.input_at(float(xi[I_TAU]))[0]) + float(self.disturbance(t))
        dxi = np.zeros_like(xi)
        dxi[I_X] = TRIPLE_INTEGRATOR_A @ xi[I_X] + TRIPLE_INTEGRATOR_B[:, 0] * u
        dxi[I_TAU] = 1.0
        return dxi

    def _jump_map(self, t: float, xi: np.ndarray) -> np.ndarray:
        x = xi[I_X]
        edge = None if self.arc_hold is None else self.arc_hold.edge(self.plan_of(xi), t, x)
        plan = self.planner.plan(t, x, edge=edge)
        xi_plus = np.concatenate([x, x, [plan.q, plan.p, 0.0]])
        self._plans[self._key(xi_plus)] = plan
        return xi_plus

    # -- running it -----------------------------------------------------------------------------
    def run(
        self,
        x0: object,
        horizon_s: float,
        *,
        t0: float = 0.0,
        mode: int | None = None,
        max_jumps: int = 10_000,
        priority: str = "jump",
        max_step: float = 0.01,
    ) -> ClosedLoopResult:
        xi0 = self.initial_state(x0, t0, mode)
        sol = simulate(
            self.system,
            xi0,
            (t0, t0 + horizon_s),
            max_jumps=max_jumps,
            priority=priority,
            max_step=max_step,
        )
        return ClosedLoopResult(self, sol)


@dataclass(frozen=True)
class ClosedLoopResult:
    loop: ClosedLoop
    solution: HybridSolution

    @property
    def events(self) -> list[Event]:
        out = []
        for jump in self.solution.jumps:
            # timer first where both fire, as Trigger.check reports it
            reason = TIMER if 1 in jump.active else DELTA
            out.append(
                Event(
                    jump.t,
                    reason,
                    int(jump.xi_before[I_Q]),
                    int(jump.xi_after[I_Q]),
                    tuple(float(v) for v in jump.xi_before[I_X]),
                )
            )
        return out

    def reference(self) -> np.ndarray:
        """x*(τ) at every sample of the solution, shape (N, 3)."""
        xis = self.solution.xi
        out = np.empty((xis.shape[0], N))
        # the samples of one hybrid time j share one plan: one vectorised evaluation per plan
        starts = np.concatenate([[0], np.flatnonzero(np.diff(self.solution.j)) + 1, [xis.shape[0]]])
        for a, b in zip(starts[:-1], starts[1:], strict=True):
            plan = self.loop.plan_of(xis[a])
            out[a:b] = np.atleast_2d(plan.trajectory.state_at(xis[a:b, I_TAU]))
        return out

    def tracking_error(self) -> np.ndarray:
        """|x − x*(τ)|_W at every sample."""
        return np.asarray(self.loop.trigger.error(self.solution.xi[:, I_X], self.reference()))

    def lyapunov(self, P: np.ndarray) -> np.ndarray:
        x = self.solution.xi[:, I_X]
        V: np.ndarray = np.einsum("ij,jk,ik->i", x, P, x)
        return V
