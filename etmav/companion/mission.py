"""The controller's side of one flight: each leg started on the executor (the take-off to the
start, the launch along a quintic, the scenario), the planner served through the plan link, and
after every state sample the trace and the trigger.

The daemon's shell calls it with the vehicle's time and the estimate; the flight state machine
decides when (:mod:`etmav.companion.flight`). The planner is reached only through the plan link:
in this process (:class:`~etmav.companion.planner.AxisPlanner`, served here) or in another one
that answers on the link. Pure: no clock read, no socket.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from etmav.companion import actions as act
from etmav.companion.executor import AxisExecutor
from etmav.companion.plan_delay import Commitment
from etmav.companion.planner import AxisPlanner
from etmav.companion.recorder import Recorder
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget
from etmav.scheduler.plan_link import PlanLink
from etmav.vehicle.estimation import StateEstimator, StateSample

log = logging.getLogger("etmav.companion.mission")

Leg = act.FlyTo | act.Launch | act.StartScenario


class Mission:
    """The legs, plans and trigger of one vehicle (``planner``: None when the plan link is
    served elsewhere)."""

    def __init__(
        self,
        cfg: DaemonConfig,
        target: DaemonTarget,
        executor: AxisExecutor,
        planner: AxisPlanner | None,
        plan_link: PlanLink,
        recorder: Recorder,
    ) -> None:
        self.cfg, self.target, self.recorder = cfg, target, recorder
        self.executor, self.planner, self.plan_link = executor, planner, plan_link

    def start(
        self,
        leg: Leg,
        est: StateEstimator,
        vt: float,
        launch_t0: float | None,
        scenario_t0: float | None,
    ) -> None:
        """Start ``leg`` at vehicle time ``vt``: the take-off to a point, the launch (from
        ``launch_t0``), the scenario (from ``scenario_t0``)."""
        tgt, ex, link = self.target, self.executor, self.plan_link
        ex.leg = (
            "launch"
            if isinstance(leg, act.Launch)
            else "takeoff"
            if isinstance(leg, act.FlyTo)
            else "scenario"
        )
        if isinstance(leg, act.Launch):
            assert tgt.initial_state is not None
            t0 = vt if launch_t0 is None else launch_t0
            ex.launch(est.state(), tgt.initial_state, t0, tgt.launch_s)
            ex.plan_handover(link, tgt.initial_state, tgt.target_ned_m, vt)
            est.target_ned_m = np.zeros(3)  # the quintics are absolute
            return
        goal = leg.target_ned_m if isinstance(leg, act.FlyTo) else tgt.target_ned_m
        est.target_ned_m = np.asarray(goal, dtype=float)
        scenario = isinstance(leg, act.StartScenario)
        t = scenario_t0 if scenario else vt
        assert t is not None
        st = est.state(t)
        ex.request_plans(link, t, st.x, until=t + tgt.duration_s if scenario else math.inf)
        self.serve(vt, t if scenario else None)
        if scenario:
            self.recorder.on_scenario_start(st, list(ex.evaluators))

    def serve(self, vt: float | None, scenario_t0: float | None) -> None:
        """The in-process planner's turn (if it is here), then the executor takes the plans at
        vehicle time ``vt``; with ``scenario_t0`` (the scenario flying) each answered delta or
        timer report is an event for the record."""
        if self.planner is not None:
            self.planner.serve(self.plan_link)
        for answered in self.executor.accept(self.plan_link, vt):
            if scenario_t0 is not None:
                self.recorder.on_event(answered, scenario_t0)

    def after_sample(self, st: StateSample, committed: Commitment) -> None:
        """A state sample, once its setpoint is out: the trace, then the trigger (reports go on
        the plan link). ``committed``: how far past the sample the setpoints sent fly the
        current plans."""
        ex = self.executor
        self.recorder.on_sample(st, ex.evaluators, ex.launching)
        holds = len(ex.local_holds)
        ex.check(st, self.plan_link, committed)
        if len(ex.local_holds) > holds:
            _, axis = ex.local_holds[-1]
            log.warning(
                "%s: the planner has not answered for %.2f s: axis %s holds the target with the "
                "LQR law",
                self.target.name,
                self.cfg.planner_timeout_s,
                "ned"[axis],
            )
