"""The planner side of the plan link: one :class:`~etmav.control.controller.Planner` per axis
(the paper's dual-mode MPC), solving only when an event report arrives."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from etmav.companion.plan_link import PlanLink
from etmav.control.controller import EventReport, Plan, Planner, dual_mode_triple_integrator
from etmav.core.daemon_config import DaemonConfig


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
        for jerk in cfg.max_jerk_m_s3:
            graph, _ = dual_mode_triple_integrator(cfg.controller, jerk)
            c = cfg.controller
            self.planners.append(Planner(graph, rule=c.jump_rule, seed=c.seed))
        self.modes = [0, 0, 0]

    def plan(self, axis: int, t: float, x: np.ndarray) -> Plan:
        plan = self.planners[axis].plan(t, x)
        self.modes[axis] = plan.q
        return plan

    def serve(self, link: PlanLink) -> list[PlannedEvent]:
        """Answer every report waiting on the link with a plan: events (``delta``, ``timer``)
        and the first plans of a leg (``start``)."""
        out = []
        for axis, report in link.reports_for_planner():
            before = self.modes[axis]
            plan = self.plan(axis, report.t, np.asarray(report.x))
            link.send_plan(axis, plan)
            out.append(PlannedEvent(axis, report, before, plan))
        return out
