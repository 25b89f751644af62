"""The periodic (time-triggered) trigger and the closed loop (10) running periodic MPC on it; the
closed loop's jump-set functions are the trigger's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etmav.control.controller import ArcHold, Planner, dual_mode_triple_integrator
from etmav.control.trigger import NO_DELTA, TIMER, PeriodicTrigger, Trigger
from etmav.core.controller_config import ControllerConfig, PaperConfig
from etmav.hybrid.closed_loop import I_TAU, I_X, I_XHAT, ClosedLoop, Sinusoid
from etmav.hybrid.simulation import HybridSystem

X0 = PaperConfig().x0


def _loop(trigger: PeriodicTrigger | Trigger, rho: float) -> ClosedLoop:
    graph, _ = dual_mode_triple_integrator(ControllerConfig())
    return ClosedLoop(Planner(graph), trigger, Sinusoid(rho))


def test_periodic_trigger_rejects_bad_periods() -> None:
    for bad in (0.0, -0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="period_s"):
            PeriodicTrigger(bad)


def test_periodic_jump_set_functions() -> None:
    trig = PeriodicTrigger(0.1)
    x = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    # no send-on-delta, however far x is from x*
    assert trig.delta_function(x[0], -x[0]) == NO_DELTA < 0
    np.testing.assert_array_equal(trig.delta_function(x, -x), [NO_DELTA, NO_DELTA])
    # the timer is the period, whatever the plan's own η
    taus = np.array([0.0, 0.05, 0.1, 0.3])
    np.testing.assert_allclose(trig.timer_function(taus, 123.0), taus - 0.1)
    assert trig.check(0.0999, 0.01, x[0], -x[0]) is None
    assert trig.check(0.1, 123.0, x[0], x[0]) == TIMER


@pytest.mark.parametrize(("period", "rho"), [(0.1, 0.0), (0.05, 0.1), (0.25, 0.01)])
def test_periodic_jumps_land_on_the_period_grid(period: float, rho: float) -> None:
    horizon = 3.0 + period / 2  # not a multiple of the period: no jump at the horizon's edge
    res = _loop(PeriodicTrigger(period), rho).run(X0, horizon)
    assert res.solution.status == "horizon"
    times = np.array([e.t for e in res.events])
    k = np.arange(1, int(horizon / period) + 1)
    assert times.size == k.size
    np.testing.assert_allclose(times, k * period, rtol=0, atol=1e-9)
    assert all(e.reason == TIMER for e in res.events)


def test_periodic_loop_replans_from_the_sampled_state_every_period() -> None:
    loop = _loop(PeriodicTrigger(0.1), 0.1)
    res = loop.run(X0, 2.05)
    jumps = res.solution.jumps
    assert len(jumps) == 20
    seqs = [loop.plan_of(j.xi_after).seq for j in jumps]
    assert seqs == list(range(seqs[0], seqs[0] + len(jumps)))  # one new plan per period
    for jump in jumps:
        assert np.array_equal(jump.xi_after[I_XHAT], jump.xi_before[I_X])  # x̂ = x at the jump
        assert jump.xi_after[I_TAU] == 0.0
        assert jump.xi_before[I_TAU] == pytest.approx(0.1, abs=1e-9)
        plan = loop.plan_of(jump.xi_after)
        assert plan.t0 == jump.t and plan.x_hat == tuple(jump.xi_before[I_X])


def test_periodic_mpc_without_disturbance_tracks_exactly_and_reaches_lqr() -> None:
    """Re-planning from a state on the optimal arc gives the rest of that arc (Bellman): no
    tracking error at ρ = 0, and the loop ends in the LQR mode near the origin."""
    res = _loop(PeriodicTrigger(0.1), 0.0).run(X0, 10.0)
    assert np.max(res.tracking_error()) < 1e-9
    assert res.events[-1].mode_after == 2
    assert np.linalg.norm(res.solution.final[I_X]) < 0.05


@pytest.mark.parametrize("period", [0.1, 0.02])
def test_with_the_arc_hold_periodic_mpc_switches_where_the_event_trigger_does(
    period: float,
) -> None:
    """G at every periodic jump takes the LQR mode at U2's boundary, before the minimum-time
    arc has ended, and ends farther from the origin; with the event-triggered mode logic the
    periodic loop leaves the arc at its end, as the event-triggered loop does, and ends as near
    the origin (ρ = 0)."""
    graph, trigger = dual_mode_triple_integrator(ControllerConfig())
    P = graph.modes[2].region.P  # type: ignore[attr-defined]

    def switch_and_final(loop: ClosedLoop) -> tuple[float, float]:
        res = loop.run(X0, 10.0)
        t = next(e.t for e in res.events if e.mode_before != e.mode_after)
        return t, float(np.linalg.norm(res.solution.final[I_X]))

    ev_t, ev_x = switch_and_final(ClosedLoop(Planner(graph), trigger, Sinusoid(0.0)))
    g_t, g_x = switch_and_final(ClosedLoop(Planner(graph), PeriodicTrigger(period), Sinusoid(0.0)))
    held = ClosedLoop(
        Planner(graph), PeriodicTrigger(period), Sinusoid(0.0), arc_hold=ArcHold(P, 0.0)
    )
    h_t, h_x = switch_and_final(held)
    assert g_t < ev_t - 0.3 and g_x > 100 * ev_x  # G alone: early, and far
    assert abs(h_t - ev_t) <= period + 1e-6  # the first sample at or after the arc's end
    assert h_x <= ev_x + 1e-9


@pytest.mark.parametrize("trigger", [Trigger(0.05), PeriodicTrigger(0.1)])
def test_closed_loop_jump_functions_are_the_triggers(trigger: Trigger | PeriodicTrigger) -> None:
    loop = _loop(trigger, 0.1)
    res = loop.run(X0, 4.0)
    sol = res.solution
    g = loop.system.jump_functions(sol.t, sol.xi)
    xstar = res.reference()
    want_delta = trigger.delta_function(sol.xi[:, I_X], xstar)
    want_timer = [trigger.timer_function(xi[I_TAU], loop.plan_of(xi).eta) for xi in sol.xi]
    np.testing.assert_array_equal(g[:, 0], want_delta)
    np.testing.assert_array_equal(g[:, 1], want_timer)


@pytest.mark.parametrize("trigger", [Trigger(0.05), PeriodicTrigger(0.1)])
def test_g_along_the_exact_flow_equals_g_of_the_flow(trigger: Trigger | PeriodicTrigger) -> None:
    """The closed form the event search uses agrees with g evaluated on the flow's samples."""
    loop = _loop(trigger, 0.1)
    res = loop.run(X0, 4.0)
    system = loop.system
    assert system.exact_flow is not None and system.exact_jump_functions is not None
    for jump in res.solution.jumps[:6]:
        t0, xi0 = jump.t, jump.xi_after
        for ts in (np.array([t0 + 0.037]), t0 + np.linspace(0.0, 0.5, 51)):
            direct = system.jump_functions(ts, system.exact_flow(t0, xi0, ts))
            along = system.exact_jump_functions(t0, xi0, ts)
            np.testing.assert_allclose(along, direct, rtol=0, atol=1e-12)


def test_exact_jump_functions_need_an_exact_flow() -> None:
    def g(ts: np.ndarray, xis: np.ndarray) -> np.ndarray:
        return np.zeros((ts.size, 1))

    with pytest.raises(ValueError, match="exact_jump_functions"):
        HybridSystem(
            jump_functions=g,
            jump_map=lambda t, xi: xi,
            flow_map=lambda t, xi: np.zeros_like(xi),
            exact_jump_functions=lambda t0, xi0, ts: np.zeros((ts.size, 1)),
        )
