"""The planner side of the plan link: one :class:`~etmav.control.controller.Planner` per axis
(the paper's dual-mode MPC), solving only when an event report arrives.

Mode logic. The event-triggered controller takes the jump map G at every event: the target
mode (LQR) as soon as the state is in U2. A minimum-time arc is left at its timer η, deep in
U2, or by a send-on-delta event. Periodic MPC (``controller.trigger: periodic``) re-plans every
period; if G were taken at each of its re-plans, it would switch to the LQR mode at U2's
boundary, where the LQR plans converge slowly. Its final error would then grow with its rate
(a faster sampler finds the boundary sooner). Periodic MPC here is given the event-triggered
controller's logic instead: a periodic re-plan inside the arc's timer re-solves the arc's
edge from the state predicted (even where the state has left the arc's set, as the
event-triggered arc flies on there too), and G is taken once the re-solved arc's timer has run
out or the state has come to where an arc ends: x + δB inside M2, the condition the timer η
stands for. (Without the second rule a minimum-time arc re-solved near the origin, a few
millimetres off, is a new bang-bang arc of a few tenths of a second at every period, and it
never ends.) In a still world a
re-plan from a state on the arc is the same arc (Bellman's principle), so the baseline is as
accurate as the controller it is compared with, and only the messages differ."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from etmav.control.controller import (
    MODE_LQR,
    EventReport,
    Plan,
    Planner,
    dual_mode_triple_integrator,
)
from etmav.control.trigger import TIMER
from etmav.core.daemon_config import DaemonConfig
from etmav.scheduler.plan_link import PlanLink


@dataclass(frozen=True)
class PlannedEvent:
    """One event served: the report, the mode before it and the plan it got."""

    axis: int
    report: EventReport
    mode_before: int
    plan: Plan


class AxisPlanner:
    """Three planners, one per axis (n, e, d), each with its axis' max jerk."""

    def __init__(self, cfg: DaemonConfig) -> None:
        self.planners: list[Planner] = []
        #: per axis: P and the level of x'Px below which x + δB lies in M2 (an arc's end)
        self._settled: list[tuple[np.ndarray, float]] = []
        c = cfg.controller
        for jerk in cfg.max_jerk_m_s3:
            graph, trigger = dual_mode_triple_integrator(c, jerk)
            self.planners.append(Planner(graph, rule=c.jump_rule, seed=c.seed))
            P = graph.modes[MODE_LQR].region.P  # type: ignore[attr-defined]
            r = math.sqrt(c.eps) - c.delta * math.sqrt(trigger.unit_ball_P_bound(P))
            self._settled.append((P, max(r, 0.0) ** 2))
        self.modes = [0, 0, 0]
        self.periodic = c.trigger == "periodic"
        #: per axis: the transient arc flown (its edge) and when its timer runs out
        self._arcs: list[tuple[tuple[int, int], float] | None] = [None, None, None]

    def plan(self, axis: int, t: float, x: np.ndarray, reason: str = "") -> Plan:
        """The plan from ``x`` at ``t`` for a report with ``reason``: G's mode, or for a
        periodic re-plan on a transient arc the arc's edge (module docstring)."""
        edge = self._held_edge(axis, t, np.asarray(x, dtype=float), reason)
        plan = self.planners[axis].plan(t, x, edge=edge)
        self.modes[axis] = plan.q
        self._arcs[axis] = ((plan.q, plan.p), plan.t0 + plan.eta) if plan.q != plan.p else None
        return plan

    def _held_edge(self, axis: int, t: float, x: np.ndarray, reason: str) -> tuple[int, int] | None:
        """The arc's edge while periodic re-plans are on it: before its timer and before the
        state has reached where an arc ends (x + δB in M2, the timer's own condition)."""
        arc = self._arcs[axis]
        if not self.periodic or reason != TIMER or arc is None or t >= arc[1]:
            return None
        P, level = self._settled[axis]
        return arc[0] if float(x @ P @ x) > level else None

    def serve(self, link: PlanLink) -> list[PlannedEvent]:
        """Answer every report waiting on the link with a plan: events (``delta``, ``timer``)
        and the first plans of a leg (``start``)."""
        out = []
        for axis, report in link.reports_for_planner():
            before = self.modes[axis]
            plan = self.plan(axis, report.t, np.asarray(report.x), report.reason)
            link.send_plan(axis, plan)
            out.append(PlannedEvent(axis, report, before, plan))
        return out
