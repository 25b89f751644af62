"""The plan link's delay: the prediction against an integration of the vehicle it models, and
the executor's use of it (reports ahead by the measured round trip, plans acting at their
start)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from etmav.companion.executor import AxisExecutor
from etmav.companion.plan_delay import MIN_PREDICTED_S, PlanLinkDelay
from etmav.companion.planner import AxisPlanner
from etmav.core.daemon_config import DaemonConfig
from etmav.scheduler.plan_link import InProcessPlanLink
from etmav.vehicle.estimation import StateSample


def _ref(t: float) -> np.ndarray:
    """A smooth reference (p, v, a) and its jerk."""
    return np.array([math.sin(t), math.cos(t), -math.sin(t), -math.cos(t)])


@pytest.mark.parametrize("lag_s", [0.0, 0.05])
@pytest.mark.parametrize("d", [0.02, 0.1, 0.3])
def test_the_prediction_is_the_vehicle_that_flies_the_reference_with_its_deviation(
    lag_s: float, d: float
) -> None:
    """The model: the acceleration follows the reference's through a first-order lag (the
    setpoints command it), velocity and position integrate; no feedback on p, v."""
    t0, e0 = 0.4, np.array([0.05, -0.03, 0.2])
    x0 = _ref(t0)[:3] + e0

    def f(t: float, x: np.ndarray) -> np.ndarray:
        r = _ref(t)
        da = r[3] if lag_s == 0.0 else (r[2] - x[2]) / lag_s + r[3]
        return np.array([x[1], x[2], da])

    if lag_s == 0.0:  # the acceleration error is gone at once: start on the reference's
        x0 = np.array([x0[0], x0[1], _ref(t0)[2]])
    sol = solve_ivp(f, (t0, t0 + d), x0, rtol=1e-10, atol=1e-12)
    truth = sol.y[:, -1]
    delay = PlanLinkDelay(lag_s, 1.0)
    got = delay.predict(_ref(t0)[:3] + e0, _ref(t0), _ref(t0 + d), d)
    assert np.allclose(got, truth, atol=1e-6), (got, truth)


def test_the_round_trip_is_smoothed_and_ignored_when_small() -> None:
    delay = PlanLinkDelay(0.05, 0.25)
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
    # an event on e at t = 0.3: its report is for t = 0.4, from the state predicted to then
    t = 0.3
    off = np.array([r[:3] for r in ex.reference(t)])
    off[1, 1] += 0.1  # 10 cm/s too fast
    assert ex.check(_sample(t, off), link) == 1
    ((axis, report),) = link.reports_for_planner()
    assert axis == 1 and report.t == pytest.approx(0.4)
    ahead = first.at(0.4)
    assert report.x[1] == pytest.approx(ahead[1] + 0.1)
    assert report.x[0] == pytest.approx(ahead[0] + 0.1 * 0.1)  # 10 cm/s for 100 ms
    link.send_plan(1, planner.plan(1, report.t, np.asarray(report.x)))
    ex.accept(link, 0.38)  # arrives 20 ms early: waits for its start
    assert ex.pending[1] is not None and ex.evaluators[1] is first
    assert ex.reference(0.39)[1] == first.at(0.39)
    assert ex.reference(0.4)[1] == ex.pending[1].at(0.4)
    # no second report on the axis while its plan waits, then the plan flies
    still_off = np.array([r[:3] for r in ex.reference(0.39)])
    still_off[1, 1] += 0.1
    assert ex.check(_sample(0.39, still_off), link) == 0
    ex.check(_sample(0.4, np.array([r[:3] for r in ex.reference(0.4)])), link)
    assert ex.pending[1] is None and ex.evaluators[1] is not first
    assert ex.evaluators[1].t0 == pytest.approx(0.4)
