"""The companion's pure parts, each on its own: the pacer, the time-base monitor, the setpoint
composer, the executor's two trigger strategies and the plan link, the recorder and its sink;
then the setpoint stream and the vehicle's parts together."""

from __future__ import annotations

import dataclasses
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from etmav.companion import actions as act
from etmav.companion.executor import START, AxisExecutor, Commitment
from etmav.companion.outputs import OutputsWriter
from etmav.companion.pacer import StreamPacer
from etmav.companion.parts import VehicleParts
from etmav.companion.planner import AxisPlanner
from etmav.companion.recorder import TRACE_COLUMNS, Recorder
from etmav.companion.setpoint import (
    TYPE_MASK_ATTITUDE_THRUST,
    TYPE_MASK_RATES_THRUST,
    Composed,
    Rejected,
    SetpointComposer,
    wire_values,
)
from etmav.companion.telemetry import TELEMETRY, UNUSED_STREAMS, VehicleTelemetry, stream_requests
from etmav.companion.timebase import RTT_KEPT, TimeBaseMonitor
from etmav.control.controller import MODE_LQR, EventReport
from etmav.core.daemon_config import DaemonConfig
from etmav.core.file_worker import FileWorker
from etmav.core.scenario import DaemonTarget
from etmav.mav.link import Link
from etmav.mav.signing import timestamp
from etmav.scheduler.messages import GainBook, PlanLinkCodec, ReportMessage
from etmav.scheduler.plan_link import InProcessPlanLink
from etmav.tools.fly import STAMP_MARGIN
from etmav.vehicle.estimation import StateSample
from etmav.vehicle.flatness import quat_to_rot, yaw_rad

LEVEL = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


# -- pacer ----------------------------------------------------------------------------------------


def test_pacer_sends_on_samples_at_the_rate_and_falls_back_to_its_timer() -> None:
    p = StreamPacer(50.0)
    assert not p.sample_due(0.0, 0.0) and p.timer_deadline(True) == math.inf  # not streaming
    p.start()
    assert p.sample_due(0.0, 0.0)
    p.sent(0.0, 0.0)
    assert not p.sample_due(0.0175, 0.0175)  # 0.875 period newer: not yet
    assert p.sample_due(0.0181, 0.0181)  # 0.9 period newer
    assert not p.sample_due(1.0, 0.005)  # a burst of late samples cannot double the rate
    assert p.timer_deadline(controlled=True) == pytest.approx(0.025)
    assert p.timer_deadline(controlled=False) == pytest.approx(0.02)
    p.sent(0.027, None, deadline=0.025)  # a timer send 2 ms late keeps the grid
    assert p.timer_deadline(controlled=False) == pytest.approx(0.045)
    p.sent(0.2, None, deadline=0.045)  # far behind: the grid restarts from now
    assert p.timer_deadline(controlled=False) == pytest.approx(0.22)
    p.stop()
    assert p.timer_deadline(True) == math.inf


# -- time base ------------------------------------------------------------------------------------


def test_timesync_disagreeing_with_the_time_stamps_raises_one_alarm_per_episode() -> None:
    tb = TimeBaseMonitor()
    offset = 9.0  # the samples say local = vehicle + 9 s
    now = 10.0
    for i, (shift, alarms) in enumerate(((0.0, 0), (0.5, 1), (0.6, 1), (0.0, 1), (0.4, 2))):
        ts1 = tb.request(now)
        assert ts1 is not None
        back = now + 0.002  # a 2 ms round trip
        remote = 0.5 * (now + back) - offset - shift
        kept = tb.on_reply(ts1, remote, back, offset, vehicle_t=1.0)
        if i >= RTT_KEPT - 1:
            assert tb.request(now + 0.5) is None  # compared, a full window: one a second
        assert len(tb.alarms) == alarms, shift
        assert kept == (now, remote)  # within a second: the vehicle's boot clock
        now += 1.0
    assert tb.alarms[0].disagreement_s == pytest.approx(-0.5, abs=1e-6)
    assert tb.on_reply(12345, 0.0, now, offset, None) is None  # not ours


def test_timesync_asks_four_times_a_second_until_a_comparison_and_a_full_window() -> None:
    tb = TimeBaseMonitor()
    first = tb.request(10.0)
    assert first is not None and tb.request(10.1) is None
    second = tb.request(10.25)
    assert second is not None
    assert tb.on_reply(second, 1.25, 10.252, None, None) is None  # no offset yet: no comparison
    assert tb.request(10.5) is not None  # still four a second
    third = tb.request(10.75)
    assert third is not None
    tb.on_reply(third, 0.5 * (10.75 + 10.752) - 9.0, 10.752, 9.0, None)
    assert tb.request(11.0) is not None  # compared, but two round trips of three: four a second
    fourth = tb.request(11.25)
    assert fourth is not None
    tb.on_reply(fourth, 0.5 * (11.25 + 11.252) - 9.0, 11.252, 9.0, None)
    assert tb.request(11.5) is None and tb.request(12.25) is not None  # then one a second


def test_the_links_delay_is_unknown_until_a_full_window_and_one_slow_reply_is_no_trend() -> None:
    """Behind a router that is still starting (MAVProxy on a loaded machine), the first reply
    may take 300 ms; the latency failsafe must not fire on it alone."""
    tb = TimeBaseMonitor()
    for i, rtt in enumerate((0.304, 0.004, 0.006)):
        assert tb.one_way_delay_s is None  # fewer than RTT_KEPT round trips: not judged yet
        t = 10.0 + 0.25 * i
        ts1 = tb.request(t)
        assert ts1 is not None
        tb.on_reply(ts1, t - 9.0, t + rtt, 9.0, None)
    assert tb.one_way_delay_s == pytest.approx(0.003)  # half the median round trip
    for i, rtt in enumerate((0.4, 0.5), start=1):  # a delay that builds up is one
        t = 12.0 + i
        ts1 = tb.request(t)
        assert ts1 is not None
        tb.on_reply(ts1, t - 9.0, t + rtt, 9.0, None)
    assert tb.one_way_delay_s == pytest.approx(0.2)


def test_a_slow_round_trip_is_recorded_but_not_judged() -> None:
    tb = TimeBaseMonitor()
    ts1 = tb.request(10.0)
    assert ts1 is not None
    tb.on_reply(ts1, 0.5 * (10.0 + 10.3) - 9.0 - 0.4, 10.3, 9.0, None)  # 300 ms round trip
    assert tb.disagreement_s == pytest.approx(-0.4) and tb.alarms == []


# -- telemetry ------------------------------------------------------------------------------------


def test_the_streams_asked_for_at_their_rates_then_the_unused_ones_off() -> None:
    cfg = DaemonConfig(telemetry_rates_hz=(("LOCAL_POSITION_NED", 40.0),))
    first = stream_requests(cfg)
    assert first[0] == (32, 40.0)  # the configured rate, the others at their defaults
    assert [i for i, _ in first] == [*TELEMETRY, *UNUSED_STREAMS]
    assert all(hz == 0.0 for i, hz in first if i in UNUSED_STREAMS)
    assert stream_requests(cfg, (32,)) == [(32, 40.0)]  # asked again: that stream alone
    quiet = dataclasses.replace(cfg, unused_streams_off=False)
    assert [i for i, _ in stream_requests(quiet)] == list(TELEMETRY)


def test_the_hover_thrust_is_taken_from_the_parameters_once_unless_configured() -> None:
    tel = VehicleTelemetry(DaemonConfig(hover_thrust=None), (0.0, 0.0, -3.0))
    assert not tel.take_hover_thrust({}) and tel.estimator is None
    assert tel.take_hover_thrust({"MPC_THR_HOVER": 0.45}) and tel.hover_thrust == 0.45
    assert tel.estimator is not None and tel.composer is not None
    assert not tel.take_hover_thrust({"MPC_THR_HOVER": 0.6}) and tel.hover_thrust == 0.45
    configured = VehicleTelemetry(DaemonConfig(hover_thrust=0.5), (0.0, 0.0, -3.0))
    assert not configured.take_hover_thrust({"MPC_THR_HOVER": 0.45})
    assert configured.hover_thrust == 0.5


def test_each_plausibility_alarm_is_handed_out_once() -> None:
    tel = VehicleTelemetry(DaemonConfig(hover_thrust=0.5), (0.0, 0.0, -3.0))
    est = tel.estimator
    assert est is not None and tel.new_alarms() == []
    assert est.on_position(1.0, 1.0, (0.0, 0.0, -3.0), (0.0, 0.0, 0.0))
    assert not est.on_position(1.02, 1.02, (1e6, 0.0, -3.0), (0.0, 0.0, 0.0))  # beyond bounds
    alarms = tel.new_alarms()
    assert [k for k, _ in alarms] == ["beyond_bounds"]
    assert tel.new_alarms() == []


# -- setpoint composer ------------------------------------------------------------------------


def test_composer_rejects_a_non_finite_plan_and_clips_an_over_limit_one() -> None:
    cfg = DaemonConfig(hover_thrust=0.5)
    comp = SetpointComposer(cfg, 0.5)
    nan = (math.nan,) * 4
    out = comp.compose(lambda t: [nan, nan, nan], 1.0, 1.0, LEVEL, 0.0)
    assert isinstance(out, Rejected)
    huge = (0.0, 0.0, 50.0, 1e4)
    out = comp.compose(lambda t: [huge, huge, (0.0,) * 4], 1.0, 1.0, LEVEL, 0.0)
    assert isinstance(out, Composed)
    lim, sp = cfg.limits, out.setpoint
    assert max(abs(r) for r in sp.rates_frd_rad_s[:2]) <= lim.max_roll_pitch_rate_rad_s
    assert lim.thrust_norm_min <= sp.thrust_norm <= lim.thrust_norm_max
    assert {"tilt", "roll_rate"} <= set(sp.clipped)


def test_composer_takes_the_leads_ahead_and_the_feedback_at_the_attitude_time() -> None:
    cfg = DaemonConfig(hover_thrust=0.5, rate_lead_s=0.07, thrust_lead_s=0.04)
    comp = SetpointComposer(cfg, 0.5)
    asked: list[float] = []

    def ref(t: float) -> list[tuple[float, float, float, float]]:
        asked.append(t)
        return [(0.0, 0.0, 0.0, 0.0)] * 3

    comp.compose(ref, 10.0, 9.99, LEVEL, 0.0)
    half = 0.5 / cfg.setpoint_rate_hz
    assert asked == pytest.approx([9.99, 10.0 + half + 0.07, 10.0 + half + 0.04])


def test_hover_is_the_hover_thrust_level() -> None:
    comp = SetpointComposer(DaemonConfig(hover_thrust=0.42), 0.42)
    out = comp.compose(lambda t: [(0.0,) * 4] * 3, 1.0, 1.0, LEVEL, 0.0)
    assert isinstance(out, Composed)
    assert out.setpoint.thrust_norm == pytest.approx(0.42) and out.setpoint.rates_frd_rad_s == (
        0.0,
        0.0,
        0.0,
    )


# -- executor, planner, plan link ------------------------------------------------------------------


def _sample(t: float, x: np.ndarray) -> StateSample:
    z = np.zeros(3)
    return StateSample(t, x, np.eye(3), z, z, z)


def test_a_launch_hands_over_to_plans_asked_for_from_its_end_state() -> None:
    """The scenario's first plans are asked for when the launch starts, from the state it ends
    in: before its end the reference is the launch's, from its end on the plans' (so that the
    setpoints' leads see the first plan's jerk in time); the trigger waits for the leg."""
    cfg = DaemonConfig(hover_thrust=0.5)
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    end = ((0.5, -1.0, -5.5), (0.3, 0.0, -0.2), (0.1, -0.4, 0.0))  # rows p, v, a (NED)
    target = (0.0, -1.1, -5.0)
    here = StateSample(0.0, np.zeros((3, 3)), np.eye(3), np.zeros(3), np.zeros(3), np.zeros(3))
    ex.launch(here, end, 10.0, 3.0)
    ex.plan_handover(link, end, target, now=10.0)
    reports = [r for _, r in link.reports_for_planner()]
    assert [r.t for r in reports] == [13.0] * 3
    np.testing.assert_allclose(
        [r.x for r in reports], [[0.5, 0.3, 0.1], [0.1, 0.0, -0.4], [-0.5, -0.2, 0.0]]
    )
    link2 = InProcessPlanLink()
    ex2 = AxisExecutor(cfg)
    ex2.launch(here, end, 10.0, 3.0)
    ex2.plan_handover(link2, end, target, now=10.0)
    planner.serve(link2)
    ex2.accept(link2, 10.02)
    assert ex2.launching and ex2.modes() == (0, 0, 0)
    quintic = ex2.reference(12.9)
    # absolute, the launch's: 0.1 s before its end at 0.3 m/s, short of 0.5 m by 3 cm
    assert quintic[0][0] == pytest.approx(0.5 - 0.3 * 0.1, abs=0.002)
    ref = ex2.reference(13.05)
    for axis, ev in enumerate(ex2.evaluators):
        assert ev is not None and ev.t0 == 13.0 and ref[axis] == ev.at(13.05)
    assert ref[0][3] != 0.0  # the first plan's jerk, where the launch has none
    assert ex2.check(_sample(13.02, np.zeros((3, 3))), link2) == 0  # still the launch's leg
    ex2.request_plans(link2, 13.02, np.zeros((3, 3)))  # the leg starts: with those plans
    assert not ex2.launching and not link2.reports_for_planner()
    assert ex2.reference(13.05) == ref
    # a launch interrupted (the stream stopped: the autopilot went away) hands over nothing: the
    # leg after it starts from the state then
    ex.cancel_handover()
    assert ex.reference(13.05)[0][3] == 0.0  # the launch's, past its end
    x = np.array([[0.2, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 0.0]])
    flown = ex.reference(15.0)  # the launch's end state, held: the setpoints' acceleration
    ex.request_plans(link, 15.0, x)
    assert not ex.launching
    sampled = [(row[0], row[1], r[2]) for row, r in zip(x, flown, strict=True)]
    np.testing.assert_allclose([r.x for _, r in link.reports_for_planner()], sampled, atol=1e-12)
    assert flown[0][2] != 0.0  # (so that the sample's own acceleration would differ)


@pytest.mark.parametrize("model", ["per_axis", "full"])
def test_executor_and_planner_talk_only_through_the_link(model: str) -> None:
    cfg = DaemonConfig(hover_thrust=0.5, vehicle_model=model)
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    x = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]])
    ex.request_plans(link, 0.0, x)
    assert ex.check(_sample(0.0, x), link) == 0  # no plan yet: no trigger, hover
    assert ex.reference(0.0) == [(0.0, 0.0, 0.0, 0.0)] * 3
    served = planner.serve(link)
    assert [e.report.reason for e in served] == [START] * 3
    assert ex.accept(link) and ex.has_plans and not ex.awaiting
    assert link.reports.messages == 3 and link.plans.messages == 3
    ref = ex.reference(0.5)
    for axis, ev in enumerate(ex.evaluators):
        assert ev is not None and ref[axis] == ev.at(0.5)
    # on the plan: no event; off it by more than delta on one axis:
    on = np.array([r[:3] for r in ex.reference(0.3)])
    assert ex.check(_sample(0.3, on), link) == 0
    off = on.copy()
    off[1, 0] += 0.06
    sent = ex.check(_sample(0.3, off), link)
    assert sent == (3 if model == "full" else 1)
    # near the leg's end no plan is asked for: it would start after the end, or be answered
    # after the last sample, with nobody listening
    for until, reports in ((0.35, 0), (12.0, 3 if model == "full" else 1)):
        leg, ex_leg = InProcessPlanLink(), AxisExecutor(cfg)
        ex_leg.request_plans(leg, 0.0, x, until=until)
        planner.serve(leg)
        assert ex_leg.accept(leg) and ex_leg.has_plans
        assert ex_leg.check(_sample(0.34, off), leg) == reports, until
    assert ex.check(_sample(0.31, off), link) == 0  # one report per axis in flight
    events = planner.serve(link)
    assert {e.report.reason for e in events} == {"delta"}
    assert [e.axis for e in events] == ([0, 1, 2] if model == "full" else [1])
    ex.accept(link)
    assert not ex.awaiting


def test_the_full_model_fires_on_the_joint_error_below_each_axis_threshold() -> None:
    cfg = DaemonConfig(hover_thrust=0.5, vehicle_model="full")
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    x = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]])
    ex.request_plans(link, 0.0, x)
    planner.serve(link)
    ex.accept(link)
    on = np.array([r[:3] for r in ex.reference(0.3)])
    off = on + np.array([[0.04, 0, 0], [0.04, 0, 0], [0.0, 0, 0]])  # 0.057 > delta jointly
    assert ex.check(_sample(0.3, off), link) == 3


def test_the_largest_divergence_of_every_leg_is_kept() -> None:
    """|p - p*| of the reference in force at each checked sample (what the divergence failsafe
    sees); the largest is kept per leg, and over the flight: a new leg does not forget it."""
    cfg = DaemonConfig(hover_thrust=0.5)
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    ex.request_plans(link, 0.0, np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]]))
    planner.serve(link)
    ex.accept(link)
    for t, dp in ((0.1, (0.03, 0.0, 0.0)), (0.2, (0.03, 0.04, 0.0)), (0.3, (0.0, 0.0, 0.01))):
        x = np.array([r[:3] for r in ex.reference(t)])
        x[:, 0] += dp
        ex.check(_sample(t, x), link)
        assert ex.divergence_m == pytest.approx(math.hypot(*dp))
    assert ex.max_divergence_m == pytest.approx(0.05)
    assert ex.max_divergence == {"scenario": pytest.approx(0.05)}
    ex.leg = "takeoff"
    ex.request_plans(link, 1.0, np.zeros((3, 3)))
    assert ex.divergence_m == 0.0 and ex.max_divergence_m == pytest.approx(0.05)


def _flying(cfg: DaemonConfig) -> tuple[InProcessPlanLink, AxisExecutor, AxisPlanner]:
    """An executor flying its first plans, from a state off the target on every axis."""
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    ex.request_plans(link, 0.0, np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]]))
    planner.serve(link)
    ex.accept(link)
    return link, ex, planner


@pytest.mark.parametrize(("model", "k"), [("per_axis", 0.0), ("full", 0.0), ("per_axis", 12.0)])
def test_a_report_starts_the_new_plan_where_the_committed_setpoints_end(
    model: str, k: float
) -> None:
    """With the setpoints sent flying the plan L past the sample, the report carries t + L and
    the state there (the error carried by the triple integrator under the plan's jerk, the
    acceleration error decaying at k as the feedback removes it); the old plan stays the
    reference, and the axis' trigger waits, until the new plan starts. (The sample's own
    acceleration, ``plan_acceleration: modelled``; the commanded one: the next test.)"""
    cfg = DaemonConfig(hover_thrust=0.5, vehicle_model=model, plan_acceleration="modelled")
    link, ex, planner = _flying(cfg)
    old = [ev for ev in ex.evaluators if ev is not None]
    t, L = 0.3, 0.12
    committed = Commitment(L, (0.0, k, 0.0))
    x = np.array([r[:3] for r in ex.reference(t)])
    e = np.array([0.03, 0.05, -0.02])  # axis e off by more than delta
    x[1] += e
    assert ex.check(_sample(t, x), link, committed) >= 1
    report = ex.awaiting[1]
    # the error flown open loop for L, its acceleration part e2 exp(-k s): integrated by scipy
    from scipy.integrate import quad

    def e2(s: float) -> float:
        return float(e[2] * math.exp(-k * s))

    v_gain = quad(e2, 0.0, L)[0]
    p_gain = quad(lambda u: quad(e2, 0.0, u)[0], 0.0, L)[0]
    q = old[1].at(t + L)
    want = (q[0] + e[0] + L * e[1] + p_gain, q[1] + e[1] + v_gain, q[2] + e[2] * math.exp(-k * L))
    assert report.t == pytest.approx(t + L) and report.x == pytest.approx(want, abs=1e-12)
    planner.serve(link)
    ex.accept(link)
    [new] = ex.pending[1]  # taken, to act from its start
    assert new.t0 == pytest.approx(t + L)
    assert ex.reference(t + 0.05)[1] == old[1].at(t + 0.05)  # before its start: the old plan
    assert ex.reference(t + L + 0.01)[1] == new.at(t + L + 0.01)
    far = np.array([r[:3] for r in ex.reference(t + 0.06)])
    far[1, 0] += 0.5
    assert ex.check(_sample(t + 0.06, far), link, committed) == 0  # committed: no trigger yet
    later = np.array([r[:3] for r in ex.reference(t + L + 0.02)])
    later[1, 0] += 0.5
    assert ex.check(_sample(t + L + 0.02, later), link, committed) >= 1


@pytest.mark.parametrize("model", ["per_axis", "full"])
def test_the_commanded_acceleration_is_what_the_trigger_sees_and_the_report_carries(
    model: str,
) -> None:
    """``plan_acceleration: commanded`` (the default): the sample's p and v, the reference's a.
    An acceleration error alone (the attitude loop's lag) fires nothing; a velocity error fires
    the trigger, and the report carries the plan's acceleration there, not the sample's."""
    cfg = DaemonConfig(hover_thrust=0.5, vehicle_model=model)
    assert cfg.plan_acceleration == "commanded"
    link, ex, planner = _flying(cfg)
    old = [ev for ev in ex.evaluators if ev is not None]
    t, L = 0.3, 0.12
    committed = Commitment(L, (0.0, 0.0, 0.0))
    x = np.array([r[:3] for r in ex.reference(t)])
    x[1, 2] += 2.0  # far beyond delta at any weight, in the acceleration only
    assert ex.check(_sample(t, x), link, committed) == 0
    x[1, 1] += 0.08
    assert ex.check(_sample(t, x), link, committed) >= 1
    report = ex.awaiting[1]
    q = old[1].at(t + L)
    want = (q[0] + 0.08 * L, q[1] + 0.08, q[2])
    assert report.x == pytest.approx(want, abs=1e-12)
    # and the modelled one carries the sample's: the same sample fires on the acceleration
    cfg_m = DaemonConfig(hover_thrust=0.5, vehicle_model=model, plan_acceleration="modelled")
    link_m, ex_m, _ = _flying(cfg_m)
    y = np.array([r[:3] for r in ex_m.reference(t)])
    y[1, 2] += 2.0
    assert ex_m.check(_sample(t, y), link_m, committed) >= 1


def test_periodic_mpc_plans_where_its_plan_will_act_and_queues_the_plans_on_their_way() -> None:
    """Periodic MPC is given the event-triggered executor's prediction: each report carries the
    time its plan will act (sample + commitment) and the state predicted there along the plan
    flown; with a horizon longer than the period several plans are on their way, and each one
    flies from its start until the next one's (none is lost by a newer one's arrival)."""
    ctl = DaemonConfig().controller
    cfg = DaemonConfig(hover_thrust=0.5, controller=type(ctl)(trigger="periodic", period_s=0.05))
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    ex.request_plans(link, 0.0, np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]]))
    planner.serve(link)
    ex.accept(link, 0.0)
    first = ex.evaluators[0]
    assert first is not None
    committed, L = Commitment(0.12, (12.0, 12.0, 0.0)), 0.12
    for t in (0.05, 0.1):  # two periods, both reports on their way before either is answered
        x = np.array([r[:3] for r in ex.reference(t)])
        assert ex.check(_sample(t, x), link, committed) == 3
    reports = link.reports_for_planner()
    assert [r.t for axis, r in reports if axis == 0] == [pytest.approx(0.05 + L), 0.1 + L]
    at = first.at(0.05 + L)  # on the plan: the state there is the plan's own
    assert [r.x for axis, r in reports if axis == 0][0] == pytest.approx(at[:3], abs=1e-12)
    for axis, r in reports:
        link.send_report(axis, r)
    planner.serve(link)
    assert ex.accept(link, 0.11)  # both arrive before either starts: both queued
    assert [q.t0 for q in ex.pending[0]] == [pytest.approx(0.05 + L), pytest.approx(0.1 + L)]
    a, b = ex.pending[0]
    link.send_plan(0, b.plan)  # the same plan again (a duplicated datagram): still two queued
    ex.accept(link, 0.11)
    assert len(ex.pending[0]) == 2
    a, b = ex.pending[0]
    assert ex.reference(0.05 + L + 0.01)[0] == a.at(0.05 + L + 0.01)
    assert ex.reference(0.1 + L + 0.01)[0] == b.at(0.1 + L + 0.01)
    ex.take_due(0.1 + L)
    assert ex.evaluators[0] is b and ex.pending[0] == []
    # each plan's round trip is measured from its own report's send time
    assert ex.delay.max_rtt_s == pytest.approx(0.11 - 0.05)
    assert ex.delay.last_rtt_s == pytest.approx(0.11 - 0.1)


class _WireLink(InProcessPlanLink):
    """The in-process link whose reports must also pack into the dialect (as over UDP)."""

    def __init__(self, cfg: DaemonConfig) -> None:
        super().__init__()
        self.codec = PlanLinkCodec(GainBook.for_controller(cfg.controller), 1, 192)

    def send_report(self, axis: int, report: EventReport) -> None:
        self.codec.pack(ReportMessage(1, axis, report))
        super().send_report(axis, report)


def test_a_silent_planner_the_plan_is_flown_to_its_end_then_the_axis_holds_with_lqr() -> None:
    cfg = DaemonConfig(hover_thrust=0.5, planner_timeout_s=0.5)
    link, ex, planner = _WireLink(cfg), AxisExecutor(cfg), AxisPlanner(cfg)
    x = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]])
    ex.request_plans(link, 0.0, x)
    planner.serve(link)
    ex.accept(link)
    first = ex.evaluators[1]
    assert first is not None and math.isfinite(first.eta)
    # axis e off its plan: a report the planner never answers
    t = 0.3
    off = np.array([r[:3] for r in ex.reference(t)])
    off[1, 0] += 0.06
    assert ex.check(_sample(t, off), link) == 1 and 1 in ex.awaiting
    while t < first.t0 + first.eta:  # the plan flown to its end, however long silent
        t += 0.02
        on = np.array([r[:3] for r in ex.reference(t)])
        ex.check(_sample(t, on), link)
        if t < first.t0 + first.eta - 1e-9:
            assert ex.evaluators[1] is first
    t += 0.02
    on = np.array([r[:3] for r in ex.reference(t)])
    ex.check(_sample(t, on), link)
    hold = ex.evaluators[1]
    assert hold is not None and hold is not first and hold.plan.q == MODE_LQR
    assert 1 in [axis for _, axis in ex.local_holds] and 1 not in ex.awaiting
    # the hold converges to the target from where the axis was
    assert abs(hold.at(t + 30.0)[0]) < 1e-3
    # the next trigger asks the planner again, on no plan of its (plan_seq 0), and packs
    far = np.array([r[:3] for r in ex.reference(t + 0.02)])
    far[1, 0] += 0.2
    assert ex.check(_sample(t + 0.02, far), link) == 1
    assert ex.awaiting[1].plan_seq == 0


def test_periodic_mpc_samples_on_its_clock_answered_or_not_and_refuses_stale_plans() -> None:
    ctl = dataclasses.replace(DaemonConfig().controller, trigger="periodic", period_s=0.1)
    cfg = DaemonConfig(hover_thrust=0.5, controller=ctl)
    link, ex, planner = InProcessPlanLink(), AxisExecutor(cfg), AxisPlanner(cfg)
    x = np.array([[1.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.2, 0.1, 0.0]])
    ex.request_plans(link, 0.0, x)
    planner.serve(link)
    ex.accept(link)
    # the planner stops answering: every axis still reports once a period, on its own clock
    sent = []
    for k in range(1, 46):  # to t = 0.9 (the d axis's first plan ends at 1 s)
        t = 0.02 * k
        sent.append(ex.check(_sample(t, np.array([r[:3] for r in ex.reference(t)])), link))
    assert sum(sent) == 3 * 9 and all(n in (0, 3) for n in sent)
    assert sent.index(3) == 4  # t = 0.1: the first period after the plan
    # the oldest unanswered report is the one awaited (the outage's start)
    assert ex.awaiting[0].t == pytest.approx(0.1)
    # answers in order: each newer plan taken; one that arrives after a newer one is stale
    reports = link.reports_for_planner()
    newest = [r for a, r in reports if a == 0][-1]
    oldest = [r for a, r in reports if a == 0][0]
    link.send_plan(0, planner.plan(0, newest.t, np.asarray(newest.x)))
    link.send_plan(0, planner.plan(0, oldest.t, np.asarray(oldest.x)))
    ex.accept(link)
    ex.take_due(1.0)
    ev = ex.evaluators[0]
    assert ev is not None and ev.t0 == pytest.approx(newest.t)
    assert ex.stale_plans == 1 and 0 not in ex.awaiting


# -- recorder and outputs --------------------------------------------------------------------------


def test_recorder_streams_rows_to_the_sink_and_returns_a_frozen_result(tmp_path: Path) -> None:
    target = DaemonTarget("v", (0.0, 0.0, -5.0))
    out = OutputsWriter(tmp_path, "v")
    rec = Recorder(target, sink=out)
    comp = SetpointComposer(DaemonConfig(hover_thrust=0.5), 0.5)
    composed = comp.compose(lambda t: [(0.0,) * 4] * 3, 1.0, 1.0, LEVEL, 0.0)
    assert isinstance(composed, Composed)
    st = _sample(1.0, np.zeros((3, 3)))
    for k in range(5):
        rec.on_setpoint(composed, 0.02 * k, (2, 2, 2), (0.0, 0.0, -5.0))
        rec.on_sample(st, [None, None, None], launching=False)
        rec.on_latency(0.0004 + k * 1e-5)
    rec.on_tilt(math.cos(math.radians(12.0)), flying=True)
    rec.on_tilt(math.cos(math.radians(20.0)), flying=False)
    out.flush()
    out.wait()
    rows = (tmp_path / "v_trace.csv").read_text().splitlines()
    assert rows[0].split(",") == list(TRACE_COLUMNS) and len(rows) == 6
    assert len(rec.latencies_s) == 5
    res = rec.result(exit_code=0)
    assert res["max_tilt_deg"] == pytest.approx(20.0) and res[
        "max_tilt_flying_deg"
    ] == pytest.approx(12.0)
    assert res["latency"]["n"] == 5 and res["exit_code"] == 0
    assert res.as_json()["final_position_error_m"] is None  # NaN becomes null
    out.write_result(res)
    out.close()
    assert (tmp_path / "v.json").exists() and not (tmp_path / "v.json.tmp").exists()


def test_the_delay_prediction_turns_the_attitude_by_the_rates_sent_as_scipy_does() -> None:
    from scipy.spatial.transform import Rotation

    comp = SetpointComposer(DaemonConfig(hover_thrust=0.5), 0.5)
    rng = np.random.default_rng(4)
    start = Rotation.from_rotvec(rng.normal(size=3) * 0.3)
    rates = [tuple(float(v) for v in rng.normal(size=3)) for _ in range(10)]
    for k, w in enumerate(rates):
        comp.sent(1.0 + 0.02 * k, w)  # type: ignore[arg-type]
    rows = tuple(tuple(float(v) for v in r) for r in start.as_matrix())
    got = np.array(comp.predicted(rows, 1.05, 1.17))  # from inside the 3rd hold to the 9th
    want = start
    for k, w in enumerate(rates):
        t0, t1 = max(1.0 + 0.02 * k, 1.05), min(1.0 + 0.02 * (k + 1), 1.17)
        if t1 > t0:
            want = want * Rotation.from_rotvec(np.array(w) * (t1 - t0))
    np.testing.assert_allclose(got, want.as_matrix(), atol=1e-12)
    # before the first setpoint nothing was sent: nothing turns
    assert np.array(comp.predicted(rows, 0.5, 0.9)).tolist() == np.array(rows).tolist()


def test_below_the_threshold_a_delay_changes_nothing() -> None:
    comp = SetpointComposer(DaemonConfig(hover_thrust=0.5), 0.5)
    comp.sent(0.99, (0.5, -0.3, 0.1))

    def ref(t: float) -> list[tuple[float, float, float, float]]:
        return [(0.0, 0.0, 0.3 * t, 0.2)] * 3

    a = comp.compose(ref, 1.0, 0.995, LEVEL, 0.0)
    b = comp.compose(ref, 1.0, 0.995, LEVEL, 0.0, delay_s=0.001)
    assert isinstance(a, Composed) and isinstance(b, Composed) and a.setpoint == b.setpoint
    c = comp.compose(ref, 1.0, 0.995, LEVEL, 0.0, delay_s=0.1)
    assert isinstance(c, Composed) and c.setpoint != a.setpoint
    # when each acts on the vehicle (the thrust model's input time): one round trip later
    assert (a.acts_t_s, b.acts_t_s, c.acts_t_s) == (1.0, 1.0, pytest.approx(1.1))


def test_the_attitude_mode_sends_the_plans_attitude_ahead_of_the_onboard_loop() -> None:
    """setpoint.mode attitude: the attitude that tilts the thrust onto a* - g (drag included) at
    acts + hold + attitude_lead_s, the heading held, the measured attitude unused; on the wire a
    quaternion with type_mask 7 (PX4 ignores the rates)."""
    cfg = DaemonConfig(
        hover_thrust=0.5, setpoint_mode="attitude", attitude_lead_s=0.15, linear_drag_1_s=1.0
    )
    comp = SetpointComposer(cfg, 0.5)

    def ref(t: float) -> list[tuple[float, float, float, float]]:
        return [(0.0, 0.2, 0.5 * t, 0.5), (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0)]

    tilted = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # yawed 90 deg: not used
    got = comp.compose(ref, 2.0, 1.99, tilted, 0.3, delay_s=0.1)
    assert isinstance(got, Composed) and got.acts_t_s == pytest.approx(2.1)
    sp = got.setpoint
    assert sp.quat_wxyz is not None
    rot = quat_to_rot(np.array(sp.quat_wxyz))
    t_att = 2.1 + 0.01 + 0.15  # acts + half a period (50 Hz) + the lead
    a_n = 0.5 * t_att + 0.2  # a* + drag x v*
    b = np.array([a_n, 0.0, -9.80665]) / math.hypot(a_n, 9.80665)
    np.testing.assert_allclose(rot @ np.array([0.0, 0.0, -1.0]), b, atol=1e-12)
    assert yaw_rad(rot) == pytest.approx(0.3)
    assert got.reference[0][2] == pytest.approx(0.5 * 2.1)  # the trace: the plan when it acts
    same = comp.compose(ref, 2.0, 1.99, LEVEL, 0.3, delay_s=0.1)
    assert isinstance(same, Composed) and same.setpoint == sp  # no feedback on the attitude
    values = wire_values(sp, 2000, 1, 1)
    assert values[1:5] == sp.quat_wxyz and values[5:8] == (0.0, 0.0, 0.0)
    assert values[-1] == TYPE_MASK_ATTITUDE_THRUST == 7
    rates = SetpointComposer(DaemonConfig(hover_thrust=0.5), 0.5).compose(
        ref, 2.0, 1.99, LEVEL, 0.3
    )
    assert isinstance(rates, Composed) and rates.setpoint.quat_wxyz is None
    assert wire_values(rates.setpoint, 2000, 1, 1)[-1] == 128


# -- the setpoint stream and the vehicle's parts together -----------------------------------------


def _ready_parts() -> VehicleParts:
    """The parts of a vehicle hovering level at 3 m, its estimate fed one of each sample."""
    parts = VehicleParts.build(
        DaemonConfig(hover_thrust=0.5),
        DaemonTarget("v", (0.0, 0.0, -3.0)),
        executor=AxisExecutor(DaemonConfig(hover_thrust=0.5)),
        planner=None,
    )
    est = parts.telemetry.estimator
    assert est is not None
    assert est.on_position(1.0, 1.0, (0.0, 0.0, -3.0), (0.0, 0.0, 0.0))
    assert est.on_attitude(1.0, 1.0, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert parts.telemetry.ready
    return parts


def test_the_stream_books_a_setpoint_only_once_it_is_sent() -> None:
    parts = _ready_parts()
    stream, counters = parts.stream, parts.setpoints
    parts.carry_out(act.StartStream(), 1.0)
    assert parts.pacer.streaming
    values = stream.compose(1.0, 0.0, (1, 1))
    assert values is not None
    assert values[0] == 1000 and values[-3:] == (1, 1, TYPE_MASK_RATES_THRUST)  # ms, to 1:1
    assert values[5:9] == pytest.approx((0.0, 0.0, 0.0, 0.5))  # before the controller: hover
    assert counters.sent == 0 and parts.pacer.sample_due(1.0, 1.0)  # composed, not yet sent
    stream.sent(1.0, 51)
    assert (counters.sent, counters.bytes) == (1, 51)
    assert not parts.pacer.sample_due(1.01, 1.01)  # the pacer saw it
    with pytest.raises(RuntimeError, match="nothing to book"):
        stream.sent(1.02, 51)  # nothing composed since: nothing to book


def test_a_rejected_setpoint_is_counted_and_never_handed_out() -> None:
    parts = _ready_parts()
    parts.telemetry.yaw_ref_rad = math.nan  # a heading to hold that is no number
    assert parts.stream.compose(1.0, 0.0, (1, 1)) is None
    assert parts.setpoints.rejected == 1 and parts.setpoints.rejected_in_row == 1
    assert "not finite" in parts.setpoints.last_rejection and parts.setpoints.sent == 0
    with pytest.raises(RuntimeError, match="nothing to book"):
        parts.stream.sent(1.0, 51)  # nothing to book


def test_the_parts_carry_out_their_actions_and_refuse_the_sessions() -> None:
    parts = _ready_parts()
    parts.carry_out(act.StartStream(), 1.0)
    parts.carry_out(act.StopStream(), 1.1)
    assert not parts.pacer.streaming
    for session_action in (act.Arm(), act.RequestStreams(), act.ConfirmHeartbeat()):
        with pytest.raises(TypeError, match="not an action of the vehicle's parts"):
            parts.carry_out(session_action, 1.2)


def test_the_outputs_wait_for_no_disk_and_lose_no_row(tmp_path: Path) -> None:
    files = FileWorker("test-files")
    stalled, moving = threading.Event(), threading.Event()

    def stall() -> None:
        stalled.set()
        moving.wait()

    out = OutputsWriter(tmp_path, "v", files=files)
    files.submit(stall)
    assert stalled.wait(10)
    for k in range(100):
        out.trace((0.02 * k,) + (0.0,) * (len(TRACE_COLUMNS) - 1))
        out.latency(0.0005)
    out.flush()
    out.write_progress("flying", finished=False)  # all returned with the disk stalled
    assert not files.wait(0.0) and not (tmp_path / "v.progress.json").exists()
    moving.set()
    out.close()
    rows = (tmp_path / "v_trace.csv").read_text().splitlines()
    assert len(rows) == 101 and rows[-1].startswith("1.98,")
    assert len((tmp_path / "v_latency.csv").read_text().splitlines()) == 101
    assert OutputsWriter.in_progress(tmp_path, "v") == "flying"


@pytest.mark.sitl  # opens sockets (loopback)
def test_a_restarted_daemon_signs_from_its_last_runs_newest_timestamp(tmp_path: Path) -> None:
    """The progress file records the newest signature timestamp sent; a daemon started again
    with the same --out signs from beyond it even when its clock was set back a day (else a
    restarted autopilot, or one that kept its streams, would take its frames for replays)."""
    key = bytes(range(32))
    now = 1.79e9
    first = Link("udpin:127.0.0.1:0", signing=(key, 1, now), wall_clock=lambda: now)
    out = OutputsWriter(tmp_path, "v")
    out.write_progress("flying", finished=False, signing_timestamp=first.signing_timestamp)
    out.close()
    saved = OutputsWriter.signing_timestamp(tmp_path, "v")
    assert saved == first.signing_timestamp == timestamp(now)
    back = now - 86_400.0  # the companion's clock a day behind at the restart
    second = Link("udpin:127.0.0.1:0", signing=(key, 1, back), wall_clock=lambda: back)
    second.sign_from(saved + STAMP_MARGIN)
    assert second.signing_timestamp == saved + STAMP_MARGIN
    second.sign_from(0)  # never back
    assert second.signing_timestamp == saved + STAMP_MARGIN
    unsigned = Link("udpin:127.0.0.1:0")
    unsigned.sign_from(saved)
    assert unsigned.signing_timestamp is None
    for link in (first, second, unsigned):
        link.close()
    assert OutputsWriter.signing_timestamp(tmp_path / "none", "v") is None
