"""Periodic MPC as a fair baseline: the event-triggered controller's mode logic for its re-plans
(etmav.companion.planner's docstring): a minimum-time arc is re-solved on its own edge until
its timer runs out or the state has come to where an arc ends, then the jump map G decides."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from etmav.companion.planner import AxisPlanner
from etmav.control.controller import MODE_LQR
from etmav.control.trigger import DELTA, TIMER
from etmav.core.daemon_config import DaemonConfig

START_X = np.array([1.0, 0.0, 0.0])


def _planner(trigger: str) -> AxisPlanner:
    ctl = dataclasses.replace(DaemonConfig().controller, trigger=trigger, period_s=0.02)
    return AxisPlanner(DaemonConfig(hover_thrust=0.5, controller=ctl))


def _late_on_the_arc(planner: AxisPlanner) -> tuple[float, np.ndarray, float]:
    """A time and state on the first arc where x has left U1 (so G alone would pick the LQR
    mode) but x + δB is not yet inside M2; and the arc's timer."""
    arc = planner.plan(0, 0.0, START_X, "start")
    assert arc.q != arc.p  # a minimum-time arc
    hold = planner._holds[0]
    P, level = hold.P, hold.level
    eps = DaemonConfig().controller.eps
    for tau in np.linspace(0.0, arc.eta, 2001)[::-1]:
        x = arc.state_at(float(tau))
        if level < float(x @ P @ x) < eps:
            return float(tau), x, arc.eta
    raise AssertionError("no such point on the arc")


def test_a_periodic_re_plan_stays_on_the_arc_where_g_would_already_switch() -> None:
    periodic, event = _planner("periodic"), _planner("event")
    t, x, _ = _late_on_the_arc(periodic)
    _late_on_the_arc(event)
    assert event.plan(0, t, x, DELTA).q == MODE_LQR  # G: the target mode, x is in U2
    first = _planner("periodic").plan(0, 0.0, START_X)
    held = periodic.plan(0, t, x, TIMER)
    assert (held.q, held.p) == (first.q, first.p)
    # re-solved from a state on the arc, the arc ends where the first one did (Bellman)
    assert t + held.eta == pytest.approx(first.eta, abs=1e-3)


def test_g_decides_once_the_arc_has_ended_or_the_state_is_where_arcs_end() -> None:
    periodic = _planner("periodic")
    t, x, eta = _late_on_the_arc(periodic)
    assert periodic.plan(0, eta + 0.01, x, TIMER).q == MODE_LQR  # the timer has run out
    periodic = _planner("periodic")
    _late_on_the_arc(periodic)
    near = x * 1e-3  # x + δB inside M2: where the event-triggered arc ends too
    assert periodic.plan(0, t, near, TIMER).q == MODE_LQR
    # only a periodic re-plan holds the arc: a start report is G's
    periodic = _planner("periodic")
    _late_on_the_arc(periodic)
    assert periodic.plan(0, t, x, "start").q == MODE_LQR
