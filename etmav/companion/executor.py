"""The executor side of the plan link, for the three axes of one vehicle.

It holds the current plan of each axis (evaluated exactly by
:class:`~etmav.control.plan_eval.PlanEvaluator`), answers the reference x*(τ), u*(τ) for the
setpoints, and evaluates the trigger on every state sample; a firing trigger becomes an event
report on the plan link and the axis waits for its new plan (one report per axis in flight).
Two strategies:

- ``per_axis`` (the paper): three independent triggers, |x_i − x_i*|_W ≥ δ or τ_i ≥ η_i;
- ``full``: the 9-state vehicle, one trigger on the weighted error over all nine components and
  the first of the three timers, so that every event re-plans the three axes together.

Before the scenario a leg may be flown along a launch quintic instead of plans (see
:mod:`etmav.control.quintic`).

Committed setpoints: the setpoints already sent fly the current plan for a while past the sample
that fires a trigger (the link's round trip, half a setpoint period, the composer's leads; the
shell says how long and how fast the composer's feedback removes an acceleration error:
:class:`Commitment`). A report therefore carries the time at the end of that horizon and the
state predicted there (the error at the sample carried by the triple integrator under the
plan's jerk, its acceleration part decaying as the feedback removes it), and the new plan starts
there. A plan that started at the sample would have its first arc, often shorter than the
horizon where the minimum-time switching curve is near, flown by nobody, and the trigger would
fire again at once (chattering along the curve under sensor noise). Until the new plan's start
the old one stays the reference and the axis' trigger waits. Periodic MPC plans from the sample
as the classical baseline does. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from etmav.control.controller import (
    MODE_LQR,
    EventReport,
    Plan,
    dual_mode_triple_integrator,
    make_trigger,
)
from etmav.control.plan_eval import PlanEvaluator, Reference
from etmav.control.quintic import QuinticReference
from etmav.control.trigger import DELTA, TIMER, Trigger
from etmav.core.daemon_config import DaemonConfig
from etmav.scheduler.plan_link import PlanLink
from etmav.vehicle.estimation import StateSample

#: The reason of the report that asks for the first plan of a leg (not an event).
START = "start"
#: Samples arrive on the autopilot's clock with its jitter: a periodic trigger fires on the
#: sample within this of the period (so a 20 ms period at 50 Hz fires on every sample).
PERIODIC_SLACK_S = 1e-3
#: The reference before any plan: hover, level.
HOVER: tuple[Reference, ...] = ((0.0, 0.0, 0.0, 0.0),) * 3


@dataclass(frozen=True)
class Commitment:
    """How far past a sample the setpoints already sent fly the current plans (s), and the rate
    (1/s, per axis n, e, d) at which the composer's feedback removes an acceleration error in
    the meantime (0: the error stays, as the thrust magnitude's does)."""

    ahead_s: float = 0.0
    acc_decay_1_s: tuple[float, float, float] = (0.0, 0.0, 0.0)


NOTHING_COMMITTED = Commitment()


@dataclass(frozen=True)
class Answered:
    """A report the planner answered: the axis, the report, the mode before, the plan."""

    axis: int
    report: EventReport
    mode_before: int
    plan: Plan


def _report(seq: int, t: float, x: Sequence[float], reason: str) -> EventReport:
    """The report on plan ``seq``; 0 for a plan of the executor's own (its hold, seq < 0)."""
    return EventReport(max(seq, 0), float(t), (float(x[0]), float(x[1]), float(x[2])), reason)


def _committed(
    ev: PlanEvaluator, t: float, x: Sequence[float], ahead_s: float, k: float
) -> tuple[float, tuple[float, float, float]]:
    """The time ``ahead_s`` = L past the sample at ``t`` and the state then, flown on the plan's
    jerk: the plan's state then plus the error at ``t`` carried by the triple integrator, the
    acceleration error decaying at ``k`` (e2(s) = e2 exp(-k s); k = 0: exp(A L) e)."""
    x0, x1, x2 = float(x[0]), float(x[1]), float(x[2])
    if ahead_s <= 0.0:
        return t, (x0, x1, x2)
    p, v, a, _ = ev.at(t)
    e0, e1, e2 = x0 - p, x1 - v, x2 - a
    L = ahead_s
    kl = k * L
    if kl > 1e-6:  # the integrals of exp(-k s) over [0, L], once and twice
        i1 = -math.expm1(-kl) / k
        i2 = (L - i1) / k
        decay = math.exp(-kl)
    else:
        i1, i2, decay = L, 0.5 * L * L, 1.0
    q = ev.at(t + L)
    return t + L, (q[0] + e0 + L * e1 + i2 * e2, q[1] + e1 + i1 * e2, q[2] + decay * e2)


class AxisExecutor:
    """Plans in, reference and event reports out. ``model``: ``per_axis`` or ``full``."""

    def __init__(self, cfg: DaemonConfig) -> None:
        self.trigger = make_trigger(cfg.controller)
        #: periodic MPC re-plans on the sample at the period: a sample a little early counts
        periodic = cfg.controller.trigger == "periodic"
        self._slack_s = PERIODIC_SLACK_S if periodic else 0.0
        #: periodic MPC plans from each sample, as the classical baseline does: its period is
        #: the re-plan rate (a committed horizon would stretch it)
        self._committing = not periodic
        self.full = cfg.vehicle_model == "full"
        self.evaluators: list[PlanEvaluator | None] = [None, None, None]
        #: each axis' plan before the current one: the reference until the current one starts
        self._previous: list[PlanEvaluator | None] = [None, None, None]
        #: axes whose report the planner has not answered, and that report
        self.awaiting: dict[int, EventReport] = {}
        # the paper's terminal mode, to hold the target with when the planner is silent
        self._hold = [
            dual_mode_triple_integrator(cfg.controller, jerk)[0].solver(MODE_LQR, MODE_LQR)
            for jerk in cfg.max_jerk_m_s3
        ]
        self._planner_timeout_s = cfg.planner_timeout_s
        #: plans made here because the planner did not answer (the outage's record)
        self.local_holds: list[tuple[float, int]] = []  # (vehicle time, axis)
        self._launch: list[QuinticReference] | None = None
        #: |p - p*| over the axes at the newest checked sample (m), and its largest on the
        #: plans of the current leg (the launch's quintics not counted)
        self.divergence_m = 0.0
        self.max_divergence_m = 0.0

    # -- plans in -------------------------------------------------------------------------------
    def request_plans(self, link: PlanLink, t: float, x: np.ndarray) -> None:
        """Ask for the first plans of a leg from the state ``x`` (3 axes x (p, v, a))."""
        self._launch = None
        self._previous = [None, None, None]
        self.divergence_m = self.max_divergence_m = 0.0
        for axis in range(3):
            self._send(link, axis, _report(0, t, x[axis], START))

    def _send(self, link: PlanLink, axis: int, report: EventReport) -> None:
        link.send_report(axis, report)
        self.awaiting[axis] = report

    def accept(self, link: PlanLink) -> list[Answered]:
        """Take every plan that arrived: what each answered (the events, for the record)."""
        out = []
        for axis, plan in link.plans_for_executor():
            old = self.evaluators[axis]
            report = self.awaiting.pop(axis, None)
            self.evaluators[axis] = PlanEvaluator(plan)
            self._previous[axis] = old
            if report is not None:
                out.append(Answered(axis, report, 0 if old is None else old.plan.q, plan))
        return out

    def launch(
        self,
        st: StateSample,
        end: tuple[tuple[float, float, float], ...],
        t0: float,
        duration_s: float,
    ) -> None:
        """Follow quintics from the state ``st`` to ``end`` (rows p, v, a; NED, absolute) over
        ``duration_s`` from vehicle time ``t0``, instead of plans, until the next leg."""
        start = np.vstack([st.pos_ned_m, st.vel_ned_m_s, st.acc_ned_m_s2])
        goal = np.asarray(end, dtype=float)
        self._launch = [QuinticReference(t0, duration_s, start[:, i], goal[:, i]) for i in range(3)]

    @property
    def launching(self) -> bool:
        return self._launch is not None

    @property
    def has_plans(self) -> bool:
        return all(ev is not None for ev in self.evaluators)

    def modes(self) -> tuple[int, int, int]:
        """The current mode q of each axis (0: no plan, or launching)."""
        if self._launch is not None:
            return (0, 0, 0)
        q = [0 if ev is None else ev.plan.q for ev in self.evaluators]
        return (q[0], q[1], q[2])

    # -- reference out --------------------------------------------------------------------------
    def reference(self, t: float) -> list[Reference]:
        """(p, v, a, jerk) of each axis at vehicle time t (hover before the first plan)."""
        if self._launch is not None:
            out = []
            for q in self._launch:
                x, j = q.reference(t)
                out.append((float(x[0]), float(x[1]), float(x[2]), float(j)))
            return out
        evs = self.evaluators
        if evs[0] is None or evs[1] is None or evs[2] is None:
            return list(HOVER)
        out = []
        for ev, prev in zip(evs, self._previous, strict=True):
            assert ev is not None
            out.append(prev.at(t) if prev is not None and t < ev.t0 else ev.at(t))
        return out

    # -- the trigger ----------------------------------------------------------------------------
    def check(
        self, st: StateSample, link: PlanLink, committed: Commitment = NOTHING_COMMITTED
    ) -> int:
        """Evaluate the trigger on a state sample; reports go on ``link``. Returns how many.
        Also measures the divergence from the reference (plans or launch). ``committed``: how
        far past the sample the setpoints already sent fly the current plans (the report's
        time and state are there)."""
        if self._launch is not None or self.has_plans:
            ref = self.reference(st.t_s)
            self.divergence_m = math.sqrt(
                sum((float(st.x[i, 0]) - ref[i][0]) ** 2 for i in range(3))
            )
        if self._launch is not None or not self.has_plans:
            return 0
        self.max_divergence_m = max(self.max_divergence_m, self.divergence_m)
        if not self._committing:
            committed = NOTHING_COMMITTED
        if self.full:
            return self._check_full(st, link, committed)
        sent = 0
        for axis in range(3):
            ev = self.evaluators[axis]
            assert ev is not None
            if axis in self.awaiting:
                self._hold_if_silent(axis, ev, st)
                continue
            if st.t_s < ev.t0:  # the plan not started: the setpoints until then are sent
                continue
            p, v, a, _ = ev.at(st.t_s)
            x = st.x[axis]
            tau = st.t_s - ev.t0 + self._slack_s
            reason = self.trigger.check(tau, ev.eta, x, np.array([p, v, a]))
            if reason is not None:
                k = committed.acc_decay_1_s[axis]
                t, x_ahead = _committed(ev, st.t_s, x, committed.ahead_s, k)
                self._send(link, axis, _report(ev.plan.seq, t, x_ahead, reason))
                sent += 1
        return sent

    def _hold_if_silent(self, axis: int, ev: PlanEvaluator, st: StateSample) -> None:
        """A report the planner has not answered for ``session.planner_timeout_s``: fly the
        current plan to its end, then hold the target with the LQR law (the paper's terminal
        mode) from the state now; the next trigger asks the planner again."""
        silent = st.t_s - self.awaiting[axis].t > self._planner_timeout_s
        if not silent or st.t_s - ev.t0 < ev.eta:
            return
        x = st.x[axis]
        trajectory = self._hold[axis].solve(np.array([float(x[0]), float(x[1]), float(x[2])]))
        local = Plan(-(len(self.local_holds) + 1), float(st.t_s), MODE_LQR, MODE_LQR, trajectory)
        self.evaluators[axis] = PlanEvaluator(local)
        self.awaiting.pop(axis)
        self.local_holds.append((float(st.t_s), axis))

    def _check_full(self, st: StateSample, link: PlanLink, committed: Commitment) -> int:
        """The 9-state trigger: the weighted error over all axes, the earliest timer."""
        evs = [ev for ev in self.evaluators if ev is not None]
        if self.awaiting or any(st.t_s < ev.t0 for ev in evs):
            return 0
        reason = None
        err2 = 0.0
        w = self.trigger.weights or (1.0, 1.0, 1.0)
        for axis, ev in enumerate(evs):
            if self.trigger.timer_function(st.t_s - ev.t0 + self._slack_s, ev.eta) >= 0:
                reason = TIMER
            ref = ev.at(st.t_s)
            err2 += sum(w[k] * (float(st.x[axis, k]) - ref[k]) ** 2 for k in range(3))
        delta = isinstance(self.trigger, Trigger) and math.sqrt(err2) >= self.trigger.delta
        if reason is None and delta:
            reason = DELTA
        if reason is None:
            return 0
        for axis, ev in enumerate(evs):
            k = committed.acc_decay_1_s[axis]
            t, x_ahead = _committed(ev, st.t_s, st.x[axis], committed.ahead_s, k)
            self._send(link, axis, _report(ev.plan.seq, t, x_ahead, reason))
        return 3
