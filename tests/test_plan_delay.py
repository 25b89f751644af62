"""The plan link's delay: the prediction against an integration of the vehicle it models, and
the executor's use of it (reports ahead by the measured round trip, plans acting at their
start)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from etmav.companion.executor import AxisExecutor
from etmav.companion.plan_delay import (
    MIN_PREDICTED_S,
    Commitment,
    PlanLinkDelay,
    carried,
    state_ahead,
)
from etmav.companion.planner import AxisPlanner
from etmav.core.daemon_config import DaemonConfig
from etmav.scheduler.plan_link import InProcessPlanLink
from etmav.vehicle.estimation import StateSample


def _ref(t: float) -> np.ndarray:
    """A smooth reference (p, v, a) and its jerk."""
    return np.array([math.sin(t), math.cos(t), -math.sin(t), -math.cos(t)])


@pytest.mark.parametrize("k", [0.0, 12.0])
@pytest.mark.parametrize("d", [0.02, 0.1, 0.3])
def test_the_prediction_is_the_vehicle_that_flies_the_reference_with_its_deviation(
    k: float, d: float
) -> None:
    """The model: the setpoints command the reference's acceleration, the feedback removes an
    acceleration error at the rate k (0: it stays), velocity and position integrate; no
    feedback on p, v. Integrated here by scipy, independently of the closed form."""
    t0, e0 = 0.4, np.array([0.05, -0.03, 0.2])

    def f(t: float, x: np.ndarray) -> np.ndarray:
        r = _ref(t)
        return np.array([x[1], x[2], r[3] - k * (x[2] - r[2])])

    sol = solve_ivp(f, (t0, t0 + d), _ref(t0)[:3] + e0, rtol=1e-10, atol=1e-12)
    got = state_ahead(_ref(t0)[:3] + e0, _ref(t0), _ref(t0 + d), d, k)
    assert np.allclose(got, sol.y[:, -1], atol=1e-7), (got, sol.y[:, -1])
    assert carried(e0, 0.0, k) == pytest.approx(tuple(e0))


def test_the_round_trip_is_smoothed_and_ignored_when_small() -> None:
    delay = PlanLinkDelay(0.25)
    assert delay.horizon_s == 0.0
    delay.observe(MIN_PREDICTED_S / 2)
    assert delay.horizon_s == 0.0  # in process: nothing predicted
    for _ in range(30):
        delay.observe(0.12)
    assert delay.horizon_s == pytest.approx(0.12, rel=1e-3)
    delay.observe(5.0)  # a plan after an outage: capped at the planner's time-out / 2
    assert delay.horizon_s == 0.25 and delay.max_rtt_s == 5.0
    delay.observe(math.nan)
    delay.observe(-1.0)
    assert delay.last_rtt_s == 5.0


def _sample(t: float, x: np.ndarray) -> StateSample:
    z = np.zeros(3)
    return StateSample(t, x, np.eye(3), z, z, z)


def test_on_a_slow_link_reports_predict_and_plans_act_at_their_start() -> None:
    cfg = DaemonConfig(hover_thrust=0.5)
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    x = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]])
    ex.request_plans(link, 0.0, x)
    planner.serve(link)
    ex.accept(link, 0.1)  # the first plans, 100 ms after their reports
    assert ex.delay.last_rtt_s == pytest.approx(0.1)
    first = ex.evaluators[1]
    assert first is not None
    # an event on e at t = 0.3, the setpoints sent committing 50 ms: its report is for
    # t = 0.3 + 0.1 + 0.05, from the state predicted to then
    committed = Commitment(0.05, (12.0, 12.0, 0.0))
    t = 0.3
    off = np.array([r[:3] for r in ex.reference(t)])
    off[1, 1] += 0.1  # 10 cm/s too fast
    assert ex.check(_sample(t, off), link, committed) == 1
    ((axis, report),) = link.reports_for_planner()
    assert axis == 1 and report.t == pytest.approx(0.45)
    ahead = first.at(0.45)
    assert report.x[1] == pytest.approx(ahead[1] + 0.1)
    assert report.x[0] == pytest.approx(ahead[0] + 0.1 * 0.15)  # 10 cm/s for 150 ms
    link.send_plan(1, planner.plan(1, report.t, np.asarray(report.x)))
    ex.accept(link, 0.43)  # arrives 20 ms early: waits for its start
    [pending] = ex.pending[1]
    assert ex.evaluators[1] is first
    assert ex.reference(0.44)[1] == first.at(0.44)
    assert ex.reference(0.45)[1] == pending.at(0.45)
    # no second report on the axis while its plan waits, then the plan flies
    still_off = np.array([r[:3] for r in ex.reference(0.44)])
    still_off[1, 1] += 0.1
    assert ex.check(_sample(0.44, still_off), link, committed) == 0
    ex.check(_sample(0.45, np.array([r[:3] for r in ex.reference(0.45)])), link, committed)
    assert ex.pending[1] == [] and ex.evaluators[1] is pending


def test_periodic_mpc_plans_ahead_over_a_slow_link_as_the_event_trigger_does() -> None:
    """Periodic MPC's reports look as far ahead as the event-triggered executor's: the
    setpoints' commitment plus the plan link's round trip, measured; on the plan, the state
    reported is the plan's own there."""
    ctl = dataclasses.replace(DaemonConfig().controller, trigger="periodic", period_s=0.1)
    cfg = DaemonConfig(hover_thrust=0.5, controller=ctl)
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    x = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]])
    ex.request_plans(link, 0.0, x, Commitment(0.05))
    assert {r.t for _, r in link._to_planner} == {0.05}  # no round trip measured yet
    planner.serve(link)
    ex.accept(link, 0.2)  # late: flown at once; a round trip of 0.2 s measured
    assert ex.has_plans and ex.pending == [[], [], []]
    ahead = 0.05 + ex.delay.horizon_s
    assert ex.delay.horizon_s > 0.0
    sample = np.array([r[:3] for r in ex.reference(0.3)])
    assert ex.check(_sample(0.3, sample), link, Commitment(0.05)) == 3
    reports = link.reports_for_planner()
    assert [r.t for _, r in reports] == [pytest.approx(0.3 + ahead)] * 3
    for axis, r in reports:
        assert r.x == pytest.approx(ex.reference(0.3 + ahead)[axis][:3], abs=1e-12)
