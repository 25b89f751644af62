"""The planner side of the plan link: one :class:`~etmav.control.controller.Planner` per axis
(the paper's dual-mode MPC), solving only when an event report arrives. Periodic MPC's re-plans
(``controller.trigger: periodic``, reason ``timer``) follow the event-triggered controller's
mode logic (:class:`~etmav.control.controller.ArcHold`); every other report is G's."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from etmav.control.controller import (
    MODE_LQR,
    ArcHold,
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
        self._holds: list[ArcHold] = []
        c = cfg.controller
        for jerk in cfg.max_jerk_m_s3:
            graph, trigger = dual_mode_triple_integrator(c, jerk)
            self.planners.append(Planner(graph, rule=c.jump_rule, seed=c.seed))
            P = graph.modes[MODE_LQR].region.P  # type: ignore[attr-defined]
            self._holds.append(ArcHold.of(P, c.eps, trigger))
        self.modes = [0, 0, 0]
        self.periodic = c.trigger == "periodic"
        self._last: list[Plan | None] = [None, None, None]

    def plan(self, axis: int, t: float, x: np.ndarray, reason: str = "") -> Plan:
        """The plan from ``x`` at ``t`` for a report with ``reason``."""
        held = self.periodic and reason == TIMER
        edge = self._holds[axis].edge(self._last[axis], t, x) if held else None
        plan = self.planners[axis].plan(t, x, edge=edge)
        self.modes[axis] = plan.q
        self._last[axis] = plan
        return plan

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
