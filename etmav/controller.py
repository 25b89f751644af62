"""The event-triggered multi-mode MPC: planner, executor, and the two joined as one controller.

The closed-loop state of (10) is ξ = (x, x̂, q, p, τ). Between events the plan runs open loop:
u = u*(τ; x̂, q, p). An event happens when ξ ∈ D = D_δ ∪ D_τ; the jump sets x̂ = x, τ = 0, picks
(q', p') by the jump map G of the mode graph and solves the OCP of edge (q', p').

- :class:`Planner` holds the mode graph and solves only at events, emitting :class:`Plan` values.
- :class:`Executor` holds the current plan, evaluates the trigger on each sample and emits
  :class:`EventReport` values.
- :class:`EventTriggeredController` joins them for one process; it does not read a clock: every
  call carries its time ``t``, so it serves the exact hybrid simulation and the sampled daemon alike.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from etmav.config import ControllerConfig
from etmav.errors import AssumptionError
from etmav.lqr import lqr
from etmav.modes import DualModeSets, Mode, ModeGraph
from etmav.ocp import LqrSolver, MinTimeSolver, Trajectory
from etmav.trigger import Trigger

TRIPLE_INTEGRATOR_A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
TRIPLE_INTEGRATOR_B = np.array([[0.0], [0.0], [1.0]])
MODE_MINTIME = 1
MODE_LQR = 2


@dataclass(frozen=True)
class Plan:
    """Plan message planner -> executor: everything to reproduce x*(τ), u*(τ) exactly."""

    seq: int
    t0: float
    q: int
    p: int
    trajectory: Trajectory

    @property
    def x_hat(self) -> tuple[float, ...]:
        return tuple(self.trajectory.x_hat)

    @property
    def eta(self) -> float:
        return self.trajectory.eta

    @property
    def kind(self) -> str:
        return self.trajectory.kind

    def tau(self, t: float | np.ndarray) -> float | np.ndarray:
        return t - self.t0

    def state_at(self, t: float | np.ndarray) -> np.ndarray:
        """x*(t − t0)."""
        return self.trajectory.state_at(self.tau(t))

    def input_at(self, t: float | np.ndarray) -> np.ndarray:
        """u*(t − t0), shape (m,) (or (len(t), m))."""
        return self.trajectory.input_at(self.tau(t))


@dataclass(frozen=True)
class EventReport:
    """Event report executor -> planner: the sampled state and why the trigger fired."""

    plan_seq: int
    t: float
    x: tuple[float, ...]
    reason: str


@dataclass(frozen=True)
class Event:
    """A jump of the closed loop, as the controller took it."""

    t: float
    reason: str
    mode_before: int
    mode_after: int
    x: tuple[float, ...]


def _state(x: object, dim: int, name: str = "x") -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.shape != (dim,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite {dim}-vector, got {np.asarray(x).tolist()}")
    return arr


class Planner:
    """Solves the OCP of the edge the jump map picks, only when asked (at events)."""

    def __init__(self, graph: ModeGraph, *, rule: str = "deterministic", seed: int = 0) -> None:
        if rule not in ("deterministic", "random"):
            raise ValueError(f"rule must be 'deterministic' or 'random', got {rule!r}")
        self.graph = graph
        self.rule = rule
        self._rng = np.random.default_rng(seed) if rule == "random" else None
        self._seq = 0

    def plan(self, t: float, x: object, *, mode: int | None = None) -> Plan:
        """Plan from x at time t. ``mode`` forces q' (it must contain x); else G chooses."""
        xv = _state(x, self.graph.dim)
        if mode is None:
            choice = self.graph.choose(xv, self._rng)
            q, p = choice.q, choice.p
        else:
            if mode not in self.graph.modes:
                raise ValueError(f"mode must be one of {sorted(self.graph.modes)}, got {mode!r}")
            if not self.graph.modes[mode].region.contains(xv):
                raise AssumptionError(f"x = {xv.tolist()} is not in U_{mode}")
            q = mode
            p = mode if mode in self.graph.targets else self.graph.choose_successor(mode)
        trajectory = self.graph.solver(q, p).solve(xv)
        self._seq += 1
        return Plan(self._seq, float(t), q, p, trajectory)


class Executor:
    """Runs the current plan open loop and fires the trigger on samples."""

    def __init__(self, trigger: Trigger) -> None:
        self.trigger = trigger
        self.plan: Plan | None = None

    def accept(self, plan: Plan) -> None:
        self.plan = plan

    def _require_plan(self) -> Plan:
        if self.plan is None:
            raise RuntimeError("the executor has no plan yet: call accept() (or start()) first")
        return self.plan

    def reference(self, t: float) -> tuple[np.ndarray, float]:
        """(x*(τ), u*(τ)) of the current plan at time t; u* as a float for a single input."""
        plan = self._require_plan()
        u = plan.input_at(t)
        return plan.state_at(t), float(u[0]) if u.shape == (1,) else u

    def check(self, t: float, x: object) -> EventReport | None:
        plan = self._require_plan()
        xv = np.asarray(x, dtype=float)
        tau = t - plan.t0
        reason = self.trigger.check(tau, plan.eta, xv, plan.state_at(t))
        if reason is None:
            return None
        return EventReport(plan.seq, float(t), tuple(float(v) for v in xv), reason)


class EventTriggeredController:
    """Planner and executor in one object: ``start`` once, then ``update`` on every sample."""

    def __init__(
        self, graph: ModeGraph, trigger: Trigger, *, rule: str = "deterministic", seed: int = 0
    ) -> None:
        self.planner = Planner(graph, rule=rule, seed=seed)
        self.executor = Executor(trigger)
        self.events: list[Event] = []

    @classmethod
    def triple_integrator(
        cls, cfg: ControllerConfig | None = None, max_jerk: float = 1.0
    ) -> EventTriggeredController:
        """The paper's dual-mode MPC for one axis: mode 1 minimum time, mode 2 LQR, Q0 = {2}."""
        cfg = cfg or ControllerConfig()
        graph, trigger = dual_mode_triple_integrator(cfg, max_jerk)
        return cls(graph, trigger, rule=cfg.jump_rule, seed=cfg.seed)

    @property
    def graph(self) -> ModeGraph:
        return self.planner.graph

    @property
    def trigger(self) -> Trigger:
        return self.executor.trigger

    @property
    def plan(self) -> Plan:
        return self.executor._require_plan()

    @property
    def mode(self) -> int:
        return self.plan.q

    def start(self, t: float, x: object, *, mode: int | None = None) -> Plan:
        """First plan at x (x̂ = x, τ = 0). Not an event."""
        plan = self.planner.plan(t, x, mode=mode)
        self.executor.accept(plan)
        return plan

    def update(self, t: float, x: object) -> Event | None:
        """Evaluate the trigger with the measured x at time t; re-plan if it fires."""
        report = self.executor.check(t, _state(x, self.graph.dim))
        if report is None:
            return None
        return self.jump(report)

    def jump(self, report: EventReport) -> Event:
        """Apply G at an event: x̂ = x, τ = 0, new (q, p) and its OCP solution."""
        before = self.plan.q
        plan = self.planner.plan(report.t, report.x)
        self.executor.accept(plan)
        event = Event(report.t, report.reason, before, plan.q, report.x)
        self.events.append(event)
        return event

    def reference(self, t: float) -> tuple[np.ndarray, float]:
        return self.executor.reference(t)


def dual_mode_triple_integrator(
    cfg: ControllerConfig, max_jerk: float = 1.0
) -> tuple[ModeGraph, Trigger]:
    """Mode graph and trigger of section IV-A, with the paper's conditions checked.

    Checks: the LQR input stays within max_jerk over U2 (input constraint), and the δ-tube around
    the end of a minimum-time arc lies in M2 = {xᵀPx <= eps} (Assumption 2's margin δ).
    """
    gain = lqr(TRIPLE_INTEGRATOR_A, TRIPLE_INTEGRATOR_B, cfg.Q_matrix, [[cfg.R]])
    sets = DualModeSets(gain.P, cfg.eps, cfg.eps_bar)
    gain.check_input_constraint(cfg.eps_bar, max_jerk)
    trigger = Trigger(cfg.delta, cfg.trigger_weights)
    reach = cfg.delta**2 * trigger.unit_ball_P_bound(gain.P)
    if reach > cfg.eps:
        raise AssumptionError(
            f"delta = {cfg.delta:g} too large: the δ-ball reaches xᵀPx = {reach:.4g} > eps = "
            f"{cfg.eps:g}, so a minimum-time arc could end outside M2 (Assumption 2)"
        )
    modes = [
        Mode(MODE_MINTIME, sets.u1, "minimum time"),
        Mode(MODE_LQR, sets.u2, "LQR"),
    ]
    edges = {
        (MODE_MINTIME, MODE_LQR): MinTimeSolver(max_jerk, cfg.timer_margin_s),
        (MODE_LQR, MODE_LQR): LqrSolver(gain, cfg.tau_bar),
    }
    return ModeGraph(modes, edges, [MODE_LQR], dim=3), trigger
