"""The hybrid simulator on systems with known solutions: events are true roots, hybrid time is
right."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etmav.hybrid.simulation import HybridSystem, simulate

G = 9.81


def ball(exact: bool, restitution: float = 0.8) -> HybridSystem:
    """Bouncing ball: ξ = (h, v); D = {h <= 0 and v <= 0} as the single function g = −h (v < 0)."""

    def g(ts: np.ndarray, xis: np.ndarray) -> np.ndarray:
        return np.where(xis[:, 1] <= 0, -xis[:, 0], -1.0)[:, None]

    def jump(t: float, xi: np.ndarray) -> np.ndarray:
        return np.array([0.0, -restitution * xi[1]])

    def exact_flow(t0: float, xi0: np.ndarray, ts: np.ndarray) -> np.ndarray:
        dt = ts - t0
        return np.stack([xi0[0] + xi0[1] * dt - G * dt**2 / 2, xi0[1] - G * dt], axis=1)

    def flow(t: float, xi: np.ndarray) -> np.ndarray:
        return np.array([xi[1], -G])

    if exact:
        return HybridSystem(g, jump, exact_flow=exact_flow)
    return HybridSystem(g, jump, flow_map=flow)


def bounce_times(h0: float, e: float, n: int) -> list[float]:
    t = math.sqrt(2 * h0 / G)
    out = [t]
    v = math.sqrt(2 * G * h0)
    for _ in range(n - 1):
        v *= e
        t += 2 * v / G
        out.append(t)
    return out


@pytest.mark.parametrize("exact", [True, False])
def test_bounces_are_located_at_the_true_roots(exact: bool) -> None:
    sol = simulate(ball(exact), [1.0, 0.0], (0.0, 3.0), max_step=0.05)
    want = [t for t in bounce_times(1.0, 0.8, 20) if t <= 3.0]
    got = [jump.t for jump in sol.jumps]
    assert len(got) == len(want)
    tol = 1e-10 if exact else 1e-6
    np.testing.assert_allclose(got, want, atol=tol)
    for jump in sol.jumps:
        assert abs(jump.xi_before[0]) < (1e-9 if exact else 1e-6)  # h = 0 at every jump
    assert sol.status == "horizon"


def test_hybrid_time_domain() -> None:
    sol = simulate(ball(True), [1.0, 0.0], (0.0, 2.0))
    assert np.all(np.diff(sol.t) >= 0)
    assert np.all(np.diff(sol.j) >= 0)
    # each jump appears as two samples with equal t and consecutive j
    for k, jump in enumerate(sol.jumps):
        idx = np.flatnonzero((sol.t == jump.t) & (sol.j == k + 1))
        assert idx.size == 1
        assert sol.j[idx[0] - 1] == k


def test_max_jumps_stops_with_status() -> None:
    sol = simulate(ball(True), [1.0, 0.0], (0.0, 100.0), max_jumps=3)
    assert sol.status == "max_jumps"
    assert len(sol.jumps) == 3
    assert "3 jumps" in sol.message


def test_priority_on_the_boundary() -> None:
    """Start inside C ∩ D with g = 0 and g decreasing: jump priority jumps, flow priority flows."""

    def g(ts: np.ndarray, xis: np.ndarray) -> np.ndarray:
        return (-xis[:, 0] - ts)[:, None]  # g = −ξ − t: 0 at (0, 0), negative after a jump or flow

    def flow(t0: float, xi0: np.ndarray, ts: np.ndarray) -> np.ndarray:
        return np.repeat(xi0[None, :], ts.size, axis=0)

    def jump(t: float, xi: np.ndarray) -> np.ndarray:
        return xi + 1

    sys_ = HybridSystem(g, jump, exact_flow=flow)
    assert len(simulate(sys_, [0.0], (0.0, 1.0), priority="jump").jumps) == 1
    assert len(simulate(sys_, [0.0], (0.0, 1.0), priority="flow").jumps) == 0


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="priority"):
        simulate(ball(True), [1.0, 0.0], (0.0, 1.0), priority="x")
    with pytest.raises(ValueError, match="t_span"):
        simulate(ball(True), [1.0, 0.0], (1.0, 0.0))
    with pytest.raises(ValueError, match="xi0"):
        simulate(ball(True), [np.nan, 0.0], (0.0, 1.0))
    with pytest.raises(ValueError, match="exactly one"):
        HybridSystem(lambda t, x: x, lambda t, x: x)


@pytest.mark.parametrize("width", [1e-3, 1e-5])
def test_excursion_between_two_samples_is_found(width: float) -> None:
    """g rises above 0 and falls back inside one sample step: still a jump, at the true root."""
    peak_t, height = 0.505, 1e-6
    curv = height / width**2

    def g(ts: np.ndarray, xis: np.ndarray) -> np.ndarray:
        return np.where(xis[:, 0] == 0, height - curv * (ts - peak_t) ** 2, -1.0)[:, None]

    def flow(t0: float, xi0: np.ndarray, ts: np.ndarray) -> np.ndarray:
        return np.repeat(xi0[None, :], ts.size, axis=0)

    sys_ = HybridSystem(g, lambda t, xi: xi + 1, exact_flow=flow)
    sol = simulate(sys_, [0.0], (0.0, 1.0), max_step=0.01)
    assert len(sol.jumps) == 1
    assert sol.jumps[0].t == pytest.approx(peak_t - width, abs=1e-9)
