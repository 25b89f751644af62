"""The event-triggered multi-mode MPC: planner, executor, and the two joined as one controller.

The closed-loop state of (10) is ξ = (x, x̂, q, p, τ). Between events the plan runs open loop:
u = u*(τ; x̂, q, p). An event happens when ξ ∈ D = D_δ ∪ D_τ; the jump sets x̂ = x, τ = 0, picks
(q', p') by the jump map G of the mode graph and solves the OCP of edge (q', p').

- :class:`Planner` holds the mode graph and solves only at events, emitting :class:`Plan` values.
- :class:`Executor` holds the current plan, evaluates the trigger on each sample and emits
  :class:`EventReport` values.
- :class:`EventTriggeredController` joins them for one process; it does not read a clock: every
  call carries its time ``t``, so it serves the exact hybrid simulation and the sampled daemon
  alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from etmav.control.lqr import LqrGain, lqr
from etmav.control.modes import DualModeSets, Mode, ModeGraph
from etmav.control.ocp import LqrSolver, MinTimeSolver, OcpSolver, Trajectory
from etmav.control.trigger import PeriodicTrigger, Trigger
from etmav.core.errors import AssumptionError, ParameterError, check_choice, check_number

TRIPLE_INTEGRATOR_A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
TRIPLE_INTEGRATOR_B = np.array([[0.0], [0.0], [1.0]])
MODE_MINTIME = 1
MODE_LQR = 2
PAPER_Q = ((1.0, 0.0, 0.0), (0.0, 1e-2, 0.0), (0.0, 0.0, 1e-4))
JUMP_RULES = ("deterministic", "random")
TRIGGER_KINDS = ("event", "periodic")


@dataclass(frozen=True)
class ControllerConfig:
    Q: tuple[tuple[float, ...], ...] = PAPER_Q
    R: float = 1.0
    eps_bar: float = 0.1
    eps: float = 0.05
    delta: float = 0.05
    tau_bar: float = 1.0
    timer_margin_s: float = 1e-4
    jump_rule: str = "deterministic"
    seed: int = 0
    trigger_weights: tuple[float, float, float] | None = None
    #: ``event`` (the paper's send-on-delta and timer) or ``periodic`` (re-plan every
    #: ``period_s``: the time-triggered MPC the paper contrasts with)
    trigger: str = "event"
    period_s: float = 0.1

    def __post_init__(self) -> None:
        q = np.asarray(self.Q, dtype=float)
        if q.shape != (3, 3) or not np.all(np.isfinite(q)):
            raise ParameterError("Q", f"must be a finite 3x3 matrix, got {self.Q!r}")
        if not np.allclose(q, q.T):
            raise ParameterError("Q", "must be symmetric")
        if np.min(np.linalg.eigvalsh((q + q.T) / 2)) < 0:
            raise ParameterError("Q", "must be positive semidefinite")
        for name in ("R", "eps_bar", "eps", "delta", "tau_bar"):
            check_number(name, getattr(self, name), gt=0)
        if not self.eps < self.eps_bar:
            raise ParameterError(
                "eps",
                f"must be < eps_bar = {self.eps_bar:g} (so that U1 ∪ U2 covers R³), "
                f"got {self.eps:g}",
            )
        check_number("timer_margin_s", self.timer_margin_s, ge=0)
        check_choice("jump_rule", self.jump_rule, JUMP_RULES)
        check_choice("trigger", self.trigger, TRIGGER_KINDS)
        check_number("period_s", self.period_s, gt=0, le=10, unit="s")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ParameterError("seed", f"must be an integer >= 0, got {self.seed!r}")
        if self.trigger_weights is not None:
            if len(self.trigger_weights) != 3:
                raise ParameterError(
                    "trigger_weights", f"must be 3 numbers, got {self.trigger_weights!r}"
                )
            for i, w in enumerate(self.trigger_weights):
                check_number(f"trigger_weights[{i}]", w, gt=0)

    @property
    def Q_matrix(self) -> np.ndarray:
        return np.asarray(self.Q, dtype=float)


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

    def plan(
        self,
        t: float,
        x: object,
        *,
        mode: int | None = None,
        edge: tuple[int, int] | None = None,
    ) -> Plan:
        """Plan from x at time t. ``mode`` forces q' (it must contain x); ``edge`` continues
        the arc of that edge, re-solved from x whether x is still in its set or not (a
        periodic re-plan of an arc whose timer has not run out); else G chooses."""
        xv = _state(x, self.graph.dim)
        if edge is not None:
            q, p = edge
        elif mode is None:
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


@dataclass(frozen=True, eq=False)
class ArcHold:
    """Periodic MPC's mode logic, the event-triggered controller's own.

    The event-triggered controller takes the jump map G at its events: a minimum-time arc is
    flown until its timer η (near its end, deep in M2), and then G picks the LQR mode. A
    periodic MPC that took G at every re-plan would switch to the LQR mode at U2's boundary,
    where the LQR plans converge slowly, and its final error would grow with its rate (a
    faster sampler finds the boundary sooner). Here a periodic re-plan re-solves the edge of
    the arc flown instead, even where x has left the arc's set (the event-triggered arc flies
    on there too). G decides again once that arc's timer has run out, or once x + δB lies in
    M2 = {xᵀPx <= eps}, the condition the timer stands for (``level``). The second rule is
    for measured states: an arc re-solved from a state a few millimetres off the origin is a
    new bang-bang arc of a few tenths of a second at every period, and it never ends. In the
    exact closed loop a re-plan from a state on the arc is the same arc (Bellman's principle)
    and ends at its timer: ``level`` 0 there.
    """

    P: np.ndarray
    #: xᵀPx at or below this: x + δB lies in M2 (an arc's end)
    level: float

    @classmethod
    def of(cls, P: np.ndarray, eps: float, trigger: Trigger) -> ArcHold:
        """For M2 = {xᵀPx <= eps} and the δ-ball of the event trigger ``trigger``."""
        r = math.sqrt(eps) - trigger.delta * math.sqrt(trigger.unit_ball_P_bound(P))
        return cls(np.asarray(P, dtype=float), max(r, 0.0) ** 2)

    def edge(self, flown: Plan | None, t: float, x: np.ndarray) -> tuple[int, int] | None:
        """The edge to re-solve from x at time t after the plan ``flown``; None: G decides."""
        if flown is None or flown.q == flown.p or t >= flown.t0 + flown.eta:
            return None
        xv = np.asarray(x, dtype=float)
        return (flown.q, flown.p) if float(xv @ self.P @ xv) > self.level else None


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

    def reference(self, t: float) -> tuple[np.ndarray, float | np.ndarray]:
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

    def reference(self, t: float) -> tuple[np.ndarray, float | np.ndarray]:
        return self.executor.reference(t)


def dual_mode_triple_integrator(
    cfg: ControllerConfig, max_jerk: float = 1.0, *, gain: LqrGain | None = None
) -> tuple[ModeGraph, Trigger]:
    """Mode graph and trigger of section IV-A.

    ``gain``: the LQR solution for the triple integrator with cfg.Q and cfg.R, when the caller
    has it already (a sweep builds many controllers with one Q and R); ValueError if its Q or R
    differ from cfg's. None: solved here.

    Checked (AssumptionError with ``param``): the LQR gain stabilises (``Q``); the LQR input stays
    within max_jerk over U2 (the input constraint of IV-A, ``max_jerk``); the δ-ball around the end
    of a minimum-time arc lies in M2 = {xᵀPx <= eps} (Assumption 2's margin, ``delta``).

    Not enforced: the paper's sufficient timer rule τ̄ > λ⁻¹ log(eps_bar/eps) with
    λ = λmin(Q)/λmax(P) and Theorem 1's δ-tube condition. Both are conservative, and the paper's own
    figure-1 parameters break them (the rule asks τ̄ > 4e4 s for τ̄ = 1 s); see
    :func:`sufficient_conditions` for their values.
    """
    if gain is None:
        try:
            gain = lqr(TRIPLE_INTEGRATOR_A, TRIPLE_INTEGRATOR_B, cfg.Q_matrix, [[cfg.R]])
        except ValueError as exc:
            raise AssumptionError(str(exc), param="Q") from None
    elif not (np.array_equal(gain.Q, cfg.Q_matrix) and np.array_equal(gain.R, [[cfg.R]])):
        raise ValueError(
            f"gain is the LQR solution of Q = {gain.Q.tolist()}, R = "
            f"{gain.R.tolist()}, not of the config's Q = {cfg.Q!r}, R = {cfg.R!r}"
        )
    sets = DualModeSets(gain.P, cfg.eps, cfg.eps_bar)
    try:
        gain.check_input_constraint(cfg.eps_bar, max_jerk)
    except AssumptionError as exc:
        raise AssumptionError(str(exc), param="max_jerk") from None
    trigger = Trigger(cfg.delta, cfg.trigger_weights)
    reach = cfg.delta**2 * trigger.unit_ball_P_bound(gain.P)
    if reach > cfg.eps:
        raise AssumptionError(
            f"delta = {cfg.delta:g} too large: the δ-ball reaches xᵀPx = {reach:.4g} > eps = "
            f"{cfg.eps:g}, so a minimum-time arc could end outside M2 (Assumption 2)",
            param="delta",
        )
    modes = [
        Mode(MODE_MINTIME, sets.u1, "minimum time"),
        Mode(MODE_LQR, sets.u2, "LQR"),
    ]
    edges: dict[tuple[int, int], OcpSolver] = {
        (MODE_MINTIME, MODE_LQR): MinTimeSolver(max_jerk, cfg.timer_margin_s),
        (MODE_LQR, MODE_LQR): LqrSolver(gain, cfg.tau_bar),
    }
    return ModeGraph(modes, edges, [MODE_LQR], dim=3), trigger


def sufficient_conditions(cfg: ControllerConfig) -> dict[str, float]:
    """The paper's conservative conditions for the dual-mode controller, as numbers.

    ``tau_bar_min``: λ⁻¹ log(eps_bar/eps) with λ = λmin(Q)/λmax(P) (section IV-A);
    ``theorem1_delta_max``: the largest δ with x*(τ) + δB ⊂ U2 for x̂ ∈ M2 (√eps_bar − √eps over
    √λmax(P)). Values, not checks: the paper's figure 1 runs outside both.
    """
    gain = lqr(TRIPLE_INTEGRATOR_A, TRIPLE_INTEGRATOR_B, cfg.Q_matrix, [[cfg.R]])
    lam_p = np.linalg.eigvalsh(gain.P)
    lam = float(np.min(np.linalg.eigvalsh(cfg.Q_matrix)) / np.max(lam_p))
    tau_min = math.inf if lam <= 0 else math.log(cfg.eps_bar / cfg.eps) / lam
    return {
        "tau_bar_min": tau_min,
        "theorem1_delta_max": (math.sqrt(cfg.eps_bar) - math.sqrt(cfg.eps))
        / math.sqrt(float(np.max(lam_p))),
    }


def make_trigger(cfg: ControllerConfig) -> Trigger | PeriodicTrigger:
    """The executor's trigger of the configuration: send-on-delta and timer, or periodic."""
    if cfg.trigger == "periodic":
        return PeriodicTrigger(cfg.period_s, cfg.trigger_weights)
    return Trigger(cfg.delta, cfg.trigger_weights)
