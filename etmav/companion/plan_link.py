"""The plan link between the planner and the executors: the seam the scheduler works on.

:class:`InProcessPlanLink` is the default: a mailbox each way in one process that accounts for
every message (count, and the size a compact JSON document of it would have). Planner and
executor talk through nothing else.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Protocol

from etmav.control.controller import EventReport, Plan


@dataclass
class LinkAccount:
    messages: int = 0
    bytes: int = 0

    def add(self, size: int) -> None:
        self.messages += 1
        self.bytes += size


class PlanLink(Protocol):
    """Executor side: :meth:`send_report`, :meth:`plans_for_executor`; planner side:
    :meth:`reports_for_planner`, :meth:`send_plan`. ``axis`` is 0, 1, 2 for n, e, d."""

    plans: LinkAccount
    reports: LinkAccount

    def send_report(self, axis: int, report: EventReport) -> None: ...

    def send_plan(self, axis: int, plan: Plan) -> None: ...

    def reports_for_planner(self) -> list[tuple[int, EventReport]]: ...

    def plans_for_executor(self) -> list[tuple[int, Plan]]: ...


@dataclass
class InProcessPlanLink:
    """Both ends in one process; sizes as compact JSON."""

    plans: LinkAccount = field(default_factory=LinkAccount)
    reports: LinkAccount = field(default_factory=LinkAccount)
    _to_planner: list[tuple[int, EventReport]] = field(default_factory=list)
    _to_executor: list[tuple[int, Plan]] = field(default_factory=list)

    def send_report(self, axis: int, report: EventReport) -> None:
        body = [axis, report.plan_seq, report.t, report.x, report.reason]
        self.reports.add(len(json.dumps(body)))
        self._to_planner.append((axis, report))

    def send_plan(self, axis: int, plan: Plan) -> None:
        body = [axis, plan.seq, plan.t0, plan.q, plan.p, plan.x_hat, plan.eta]
        self.plans.add(len(json.dumps(body)))
        self._to_executor.append((axis, plan))

    def reports_for_planner(self) -> list[tuple[int, EventReport]]:
        out, self._to_planner = self._to_planner, []
        return out

    def plans_for_executor(self) -> list[tuple[int, Plan]]:
        out, self._to_executor = self._to_executor, []
        return out
