"""LQR mode against python-control and the closed form; mode graph and Assumption 1."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from etmav.control.controller import TRIPLE_INTEGRATOR_A as A
from etmav.control.controller import TRIPLE_INTEGRATOR_B as B
from etmav.control.lqr import lqr
from etmav.control.modes import Everywhere, Mode, ModeGraph, Sublevel, Superlevel
from etmav.control.ocp import LqrSolver
from etmav.core.errors import AssumptionError

Q = np.diag([1.0, 1e-2, 1e-4])


def test_gain_and_riccati_match_reference_and_python_control() -> None:
    g = lqr(A, B, Q, 1.0)
    # the paper's numbers, checked against python-control
    np.testing.assert_allclose(g.K, [[1.0, 2.003346, 2.001697]], atol=1e-6)
    np.testing.assert_allclose(
        g.P,
        [[2.003346, 2.001697, 1.0], [2.001697, 3.010092, 2.003346], [1.0, 2.003346, 2.001697]],
        atol=1e-6,
    )
    # the Riccati equation (19) itself, independently of python-control
    res = g.P @ A + A.T @ g.P + Q - g.P @ B @ B.T @ g.P
    assert np.max(np.abs(res)) < 1e-9
    K2, _P2, _ = control.lqr(A, B, Q, 1.0)
    np.testing.assert_allclose(g.K, K2, rtol=1e-12)
    np.testing.assert_allclose(
        scipy.linalg.solve_continuous_are(A, B, Q, np.eye(1)), g.P, atol=1e-9
    )


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-2, 2), min_size=3, max_size=3),
    st.floats(0, 20),
)
def test_prediction_is_the_matrix_exponential(x: list[float], tau: float) -> None:
    g = lqr(A, B, Q, 1.0)
    want = scipy.linalg.expm(g.closed_loop * tau) @ np.array(x)
    np.testing.assert_allclose(g.predict(np.array(x), tau), want, atol=1e-10)
    np.testing.assert_allclose(g.input(np.array(x), tau), -g.K @ want, atol=1e-10)


def test_prediction_vectorised_and_V_decreases() -> None:
    g = lqr(A, B, Q, 1.0)
    x = np.array([0.1, -0.05, 0.02])
    taus = np.linspace(0, 5, 101)
    xs = g.predict(x, taus)
    assert xs.shape == (101, 3)
    V = np.einsum("ij,jk,ik->i", xs, g.P, xs)
    assert np.all(np.diff(V) < 0)


def test_input_constraint_over_the_ellipsoid() -> None:
    g = lqr(A, B, Q, 1.0)
    level = 0.1
    bound = float(g.input_bound(level)[0])
    # sample the ellipsoid's surface: no input exceeds the bound, and the bound is attained
    rng = np.random.default_rng(1)
    L = np.linalg.cholesky(np.linalg.inv(g.P))
    d = rng.normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    xs = (L @ d.T).T * np.sqrt(level)
    u = np.abs(xs @ g.K.T)
    assert u.max() <= bound + 1e-12
    assert u.max() > 0.99 * bound
    g.check_input_constraint(level, 1.0)
    with pytest.raises(AssumptionError, match="input limit"):
        g.check_input_constraint(level, 0.4)


def test_lqr_rejects_bad_matrices() -> None:
    with pytest.raises(ValueError, match="Q must be symmetric"):
        lqr(A, B, [[1, 1, 0], [0, 1, 0], [0, 0, 1]], 1.0)
    with pytest.raises(ValueError, match="R must be positive definite"):
        lqr(A, B, Q, -1.0)
    with pytest.raises(ValueError, match="B must be a 3xn"):
        lqr(A, [[0, 1]], Q, 1.0)


# -- mode graph -------------------------------------------------------------------------------

P = lqr(A, B, Q, 1.0).P
SOLVER = LqrSolver(lqr(A, B, Q, 1.0), 1.0)


def two_modes(**kw: object) -> ModeGraph:
    modes = [Mode(1, Superlevel(P, 0.05)), Mode(2, Sublevel(P, 0.1))]
    edges = {(1, 2): SOLVER, (2, 2): SOLVER}
    return ModeGraph(modes, edges, [2], dim=3)


def test_paper_graph_is_valid_and_the_jump_map_prefers_the_target() -> None:
    g = two_modes()
    x_far = np.array([1.0, 0.0, 0.0])
    x_both = np.array([0.0, 0.0, 1.0]) * np.sqrt(0.075 / P[2, 2])  # V = 0.075: in U1 and U2
    x_near = np.zeros(3)
    assert g.choose(x_far) == (g.choose(x_far).__class__(1, 2))
    assert (g.choose(x_both).q, g.choose(x_both).p) == (2, 2)
    assert (g.choose(x_near).q, g.choose(x_near).p) == (2, 2)
    # seeded random rule: both modes appear where the sets overlap, reproducibly
    draws = [g.choose(x_both, np.random.default_rng(s)).q for s in range(40)]
    assert set(draws) == {1, 2}
    assert draws == [g.choose(x_both, np.random.default_rng(s)).q for s in range(40)]


def test_assumption_violations_are_named() -> None:
    with pytest.raises(AssumptionError, match="cycle"):
        ModeGraph(
            [Mode(1, Everywhere()), Mode(2, Superlevel(P, 1)), Mode(3, Sublevel(P, 1))],
            {(1, 2): SOLVER, (2, 1): SOLVER, (1, 3): SOLVER, (3, 3): SOLVER},
            [3],
            dim=3,
        )
    with pytest.raises(AssumptionError, match="no directed walk from mode 1"):
        ModeGraph(
            [Mode(1, Superlevel(P, 0.05)), Mode(2, Sublevel(P, 0.1))], {(2, 2): SOLVER}, [2], dim=3
        )
    with pytest.raises(AssumptionError, match="must be bounded"):
        ModeGraph(
            [Mode(1, Sublevel(P, 0.05)), Mode(2, Superlevel(P, 0.01))],
            {(1, 2): SOLVER, (2, 2): SOLVER},
            [2],
            dim=3,
        )
    with pytest.raises(AssumptionError, match="do not cover"):
        ModeGraph(
            [Mode(1, Superlevel(P, 0.2)), Mode(2, Sublevel(P, 0.1))],
            {(1, 2): SOLVER, (2, 2): SOLVER},
            [2],
            dim=3,
        )
    with pytest.raises(AssumptionError, match="self-loop"):
        ModeGraph(
            [Mode(1, Superlevel(P, 0.05)), Mode(2, Sublevel(P, 0.1))],
            {(1, 2): SOLVER},
            [2],
            dim=3,
        )
    with pytest.raises(AssumptionError, match="Q0"):
        ModeGraph([Mode(1, Everywhere())], {}, [], dim=3)
    # U of a target needs P positive definite
    semi = np.diag([1.0, 1.0, 0.0])
    with pytest.raises(AssumptionError, match="bounded"):
        ModeGraph(
            [Mode(1, Superlevel(P, 0.05)), Mode(2, Sublevel(semi, 0.1))],
            {(1, 2): SOLVER, (2, 2): SOLVER},
            [2],
            dim=3,
        )


def test_three_mode_chain_follows_the_graph() -> None:
    """N modes: far -> middle -> target; the jump map walks toward Q0."""
    modes = [
        Mode(1, Superlevel(P, 1.0)),
        Mode(2, Superlevel(P, 0.05)),
        Mode(3, Sublevel(P, 0.1)),
    ]
    g = ModeGraph(
        modes, {(1, 2): SOLVER, (2, 3): SOLVER, (1, 3): SOLVER, (3, 3): SOLVER}, [3], dim=3
    )
    far = np.array([3.0, 0, 0])
    mid = np.array([0.0, 0, 1]) * np.sqrt(0.5 / P[2, 2])
    # far is in U1 and U2, both one edge from Q0: the lower label wins and takes its short edge
    assert (g.choose(far).q, g.choose(far).p) == (1, 3)
    assert (g.choose(mid).q, g.choose(mid).p) == (2, 3)
    assert g.choose_successor(1) == 3  # shortest walk to Q0
    # without the shortcut, U2 (one edge from Q0) beats U1 (two edges)
    chain = ModeGraph(modes, {(1, 2): SOLVER, (2, 3): SOLVER, (3, 3): SOLVER}, [3], dim=3)
    assert (chain.choose(far).q, chain.choose(far).p) == (2, 3)
    assert chain.choose_successor(1) == 2


def test_lqr_rejects_a_gain_that_does_not_stabilise() -> None:
    with pytest.raises(ValueError, match="does not stabilise"):
        lqr(A, B, np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="does not stabilise"):
        lqr(A, B, np.diag([0.0, 0.0, 1.0]), 1.0)


def test_region_dimension_must_match_the_graph() -> None:
    with pytest.raises(AssumptionError, match="2x2"):
        ModeGraph(
            [Mode(1, Superlevel(np.eye(2), 0.05)), Mode(2, Sublevel(np.eye(2), 0.1))],
            {(1, 2): SOLVER, (2, 2): SOLVER},
            [2],
            dim=3,
        )
