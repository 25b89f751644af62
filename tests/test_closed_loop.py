"""The closed loop (10) reproduces the paper's figure 1; events are true roots of the jump sets."""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from etmav.control.controller import EventTriggeredController, Planner, dual_mode_triple_integrator
from etmav.core.controller_config import ControllerConfig, PaperConfig
from etmav.core.errors import AssumptionError
from etmav.hybrid.closed_loop import I_TAU, I_X, ClosedLoop, Sinusoid, free_error
from etmav.tools.paper import run_paper

X0 = (-0.2949, 0.1868, 0.1704)
T_MIN = 1.619474  # the minimum time, as Ruckig computes it


@pytest.fixture(scope="module")
def runs() -> dict[float, object]:
    return dict(run_paper(PaperConfig()))


@pytest.mark.parametrize("rho", [0.0, 0.01])
def test_first_switch_is_the_timer_at_T(runs: dict, rho: float) -> None:
    events = runs[rho].events
    first_switch = next(e for e in events if e.mode_before != e.mode_after)
    assert first_switch.reason == "timer"
    assert (first_switch.mode_before, first_switch.mode_after) == (1, 2)
    assert abs(first_switch.t - T_MIN) <= 0.005
    assert all(e.reason == "timer" for e in events)  # no send-on-delta event at all
    assert events[0] is first_switch


def test_rho_zero_tracks_exactly(runs: dict) -> None:
    assert np.max(runs[0.0].tracking_error()) < 1e-3
    assert np.max(runs[0.0].tracking_error()) < 1e-9  # exact flows: zero up to rounding


def test_rho_tenth_has_delta_events_and_bounded_error(runs: dict) -> None:
    res = runs[0.1]
    deltas = [e for e in res.events if e.reason == "delta"]
    assert len(deltas) >= 3
    assert np.max(res.tracking_error()) <= 0.05 + 1e-9


@pytest.mark.parametrize("rho", [0.0, 0.01, 0.1])
def test_every_event_is_a_true_root(runs: dict, rho: float) -> None:
    res = runs[rho]
    cfg = ControllerConfig()
    for jump in res.solution.jumps:
        xi = jump.xi_before
        plan = res.loop.plan_of(xi)
        err = float(np.linalg.norm(xi[I_X] - plan.trajectory.state_at(float(xi[I_TAU]))))
        if 1 in jump.active:
            assert abs(xi[I_TAU] - plan.eta) < 1e-9  # τ = η
        else:
            assert abs(err - cfg.delta) < 1e-9  # |x − x*| = δ
        # after the jump: x̂ = x, τ = 0, error 0
        assert np.array_equal(jump.xi_after[:3], jump.xi_after[3:6])
        assert jump.xi_after[I_TAU] == 0.0


def test_exact_flow_matches_numerical_integration() -> None:
    """The closed-form tracking error equals solve_ivp on ė = Ae + B ρ sin(ωt)."""
    d = Sinusoid(0.1, 0.2 * np.pi)
    t0, e0 = 1.3, np.array([0.01, -0.02, 0.03])
    ts = np.linspace(t0, t0 + 2.0, 21)
    exact = free_error(e0, ts - t0) + d.error_response(t0, ts)
    sol = solve_ivp(
        lambda t, e: [e[1], e[2], float(d(t))], (t0, ts[-1]), e0, t_eval=ts, rtol=1e-12, atol=1e-14
    )
    np.testing.assert_allclose(exact, sol.y.T, atol=1e-10)


def test_numerical_flow_agrees_with_the_exact_one() -> None:
    cfg = ControllerConfig()
    graph, trigger = dual_mode_triple_integrator(cfg)
    runs = []
    for exact in (True, False):
        loop = ClosedLoop(Planner(graph), trigger, Sinusoid(0.1), exact=exact)
        runs.append(loop.run(X0, 4.0))
    a, b = (r.events for r in runs)
    assert [e.reason for e in a] == [e.reason for e in b]
    np.testing.assert_allclose([e.t for e in a], [e.t for e in b], atol=1e-5)


def test_sampled_controller_matches_the_hybrid_loop_at_rho_zero() -> None:
    """The daemon's object (sampled) makes the same events as the exact loop when x = x*."""
    ctl = EventTriggeredController.triple_integrator()
    ctl.start(0.0, X0)
    assert ctl.mode == 1
    dt = 1e-3
    for k in range(1, 4001):
        t = k * dt
        x_ref, _ = ctl.reference(t)
        ctl.update(t, x_ref)
    ev = ctl.events[0]
    assert (ev.reason, ev.mode_before, ev.mode_after) == ("timer", 1, 2)
    assert abs(ev.t - (T_MIN - 1e-4)) <= dt
    assert [e.reason for e in ctl.events] == ["timer"] * len(ctl.events)
    assert len(ctl.events) == 3  # 1.619, 2.619, 3.619


def test_sampled_controller_fires_delta_on_a_kick() -> None:
    ctl = EventTriggeredController.triple_integrator()
    ctl.start(0.0, X0)
    x_ref, u_ref = ctl.reference(0.5)
    assert u_ref in (-1.0, 1.0)
    assert ctl.update(0.5, x_ref + np.array([0.0, 0.0, 0.049])) is None
    ev = ctl.update(0.5, x_ref + np.array([0.0, 0.0, 0.051]))
    assert ev is not None and ev.reason == "delta" and ev.mode_after == 1
    assert ctl.plan.t0 == 0.5 and np.allclose(ctl.plan.x_hat, x_ref + [0, 0, 0.051])


def test_random_jump_rule_is_seeded() -> None:
    def events(seed: int) -> list:
        cfg = replace(
            PaperConfig(), controller=ControllerConfig(jump_rule="random", seed=seed), rhos=(0.1,)
        )
        return [(e.t, e.mode_after) for e in run_paper(cfg)[0][1].events]

    assert events(3) == events(3)


def test_controller_conditions_are_checked() -> None:
    with pytest.raises(AssumptionError, match="input limit"):
        EventTriggeredController.triple_integrator(max_jerk=0.3)
    with pytest.raises(AssumptionError, match="delta"):
        EventTriggeredController.triple_integrator(ControllerConfig(delta=0.2))
    with pytest.raises(ValueError, match="x must be a finite 3-vector"):
        EventTriggeredController.triple_integrator().start(0.0, [np.nan, 0, 0])


def test_no_zeno_loop_with_a_high_jerk_limit() -> None:
    """A short min-time arc must not leave a zero timer (the margin is capped by the arc)."""
    ctl_cfg = ControllerConfig()
    graph, trigger = dual_mode_triple_integrator(ctl_cfg, 5000.0)
    res = ClosedLoop(Planner(graph), trigger).run([0.5, 0.0, 0.0], 2.0, max_jumps=50)
    assert res.solution.status == "horizon"
    first_lqr = next(e for e in res.events if e.mode_after == 2)
    assert first_lqr.t < 0.3  # min time from (0.5, 0, 0) at jerk 5000 is ~0.147 s
    assert len(res.events) < 10
    assert all(b.t - a.t > 1e-5 for a, b in itertools.pairwise(res.events))


def test_jump_functions_on_a_whole_solution() -> None:
    """Evaluated over samples that span many plans, g_δ stays <= 0 and g_τ <= 0 (flow in C)."""
    res = dict(run_paper(PaperConfig()))[0.1]
    g = res.loop.system.jump_functions(res.solution.t, res.solution.xi)
    assert g.shape == (res.solution.t.size, 2)
    assert np.max(g) <= 1e-12


def test_paper_conditions_are_reported() -> None:
    from etmav.control.controller import sufficient_conditions

    c = sufficient_conditions(ControllerConfig())
    assert c["tau_bar_min"] > 4e4  # the paper's τ̄ = 1 runs outside the conservative rule
    assert 0.038 < c["theorem1_delta_max"] < 0.039
