"""Tests of etmav.control.mintime: closed forms, invariants, seeded sweeps, Ruckig as an oracle."""

from __future__ import annotations

import itertools
import math
from fractions import Fraction
from typing import Any

import numpy as np
import pytest
import ruckig  # the test extra installs it: a missing oracle fails, never skips
from hypothesis import given, settings
from hypothesis import strategies as st

from etmav.control.mintime import MinTimeSolution, solve
from etmav.control.mintime_durations import durations

# Ruckig with velocity and acceleration limits this large solves the pure jerk-limited problem.
RUCKIG_LIMIT = 1e6

REFERENCE_X0 = (-0.2949, 0.1868, 0.1704)


class RuckigOracle:
    """One Ruckig instance reused for many single-axis problems to the origin."""

    def __init__(self) -> None:
        self.otg = ruckig.Ruckig(1)
        self.inp = ruckig.InputParameter(1)
        self.trajectory = ruckig.Trajectory(1)
        self.inp.target_position = [0.0]
        self.inp.target_velocity = [0.0]
        self.inp.target_acceleration = [0.0]
        self.inp.max_velocity = [RUCKIG_LIMIT]
        self.inp.max_acceleration = [RUCKIG_LIMIT]

    def __call__(self, x, max_jerk: float) -> Any:
        self.inp.max_jerk = [max_jerk]
        self.inp.current_position = [float(x[0])]
        self.inp.current_velocity = [float(x[1])]
        self.inp.current_acceleration = [float(x[2])]
        result = self.otg.calculate(self.inp, self.trajectory)
        assert result == ruckig.Result.Working, (x, max_jerk, result)
        return self.trajectory

    def duration(self, x, max_jerk: float) -> float:
        return self(x, max_jerk).duration

    def arcs(self, x, max_jerk: float) -> tuple[list[float], list[float]]:
        """Switch times and jerk per arc from Ruckig's 7-phase profile (zero phases dropped)."""
        trajectory = self(x, max_jerk)
        profile = trajectory.profiles[0][0]
        assert profile.brake.duration == 0.0
        tiny = 1e-12 * trajectory.duration
        times: list[float] = []
        jerks: list[float] = []
        elapsed = 0.0
        for t, j in zip(profile.t, profile.j, strict=True):
            if t <= tiny:
                continue
            if jerks and math.copysign(1.0, j) == math.copysign(1.0, jerks[-1]):
                elapsed += t
                continue
            if jerks:
                times.append(elapsed)
            jerks.append(j)
            elapsed += t
        return times, jerks


@pytest.fixture(scope="module")
def oracle() -> RuckigOracle:
    return RuckigOracle()


def random_states(seed: int, n: int, scale: float) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-scale, scale, size=(n, 3))


def state_scale(solution: MinTimeSolution) -> np.ndarray:
    """Natural size of position, velocity and acceleration along a solution."""
    t = solution.duration
    u = solution.max_jerk
    return np.abs(np.asarray(solution.x0)) + np.array([u * t**3, u * t**2, u * t])


def back_integrate(sign: int, arc_times: list[Fraction]) -> list[float]:
    """The start state (rounded to floats) from which jerk sign, -sign, sign for the given exact
    times ends at the origin (max_jerk 1)."""
    p = v = a = Fraction(0)
    for j, t in zip((sign, -sign, sign)[::-1], arc_times[::-1], strict=True):
        dt = -t
        p, v, a = p + dt * (v + dt * (a / 2 + dt * j / 6)), v + dt * (a + dt * j / 2), a + dt * j
    return [float(p), float(v), float(a)]


# --- the reference numbers ---------------------------------------------------------------------


def test_reference_state_matches_paper_and_ruckig(oracle: RuckigOracle) -> None:
    solution = solve(REFERENCE_X0)
    assert solution.duration == pytest.approx(1.619474, abs=1e-6)
    assert solution.jerk == (1.0, -1.0, 1.0)
    assert solution.switch_times == pytest.approx((0.180815, 0.180815 + 0.894937), abs=1e-5)
    assert solution.duration - solution.switch_times[1] == pytest.approx(0.543722, abs=1e-5)
    assert solution.duration == pytest.approx(oracle.duration(REFERENCE_X0, 1.0), rel=1e-12)
    times, jerks = oracle.arcs(REFERENCE_X0, 1.0)
    assert solution.switch_times == pytest.approx(times, rel=1e-12)
    assert list(solution.jerk) == jerks


def test_closed_forms() -> None:
    # One arc of jerk +1 for 3 s ends at the origin from (-4.5, 4.5, -3) (all exact floats).
    one_arc = solve((-4.5, 4.5, -3.0))
    assert one_arc.duration == pytest.approx(3.0, rel=1e-14)
    assert one_arc.switch_times == ()
    assert one_arc.jerk == (1.0,)
    # A pure position offset -2 takes the symmetric profile +1, -1, +1 for 1, 2, 1 s.
    rest_to_rest = solve((-2.0, 0.0, 0.0))
    assert rest_to_rest.duration == pytest.approx(4.0, rel=1e-14)
    assert rest_to_rest.switch_times == pytest.approx((1.0, 3.0), rel=1e-14)
    assert rest_to_rest.jerk == (1.0, -1.0, 1.0)


def test_origin() -> None:
    solution = solve((0.0, 0.0, 0.0))
    assert solution.duration == 0.0
    assert solution.switch_times == ()
    assert solution.jerk == (0.0,)
    assert np.array_equal(solution.at(1.0), np.zeros(3))
    assert solution.jerk_at(0.0) == 0.0
    assert durations(np.zeros((2, 3))).tolist() == [0.0, 0.0]


# --- Ruckig as oracle --------------------------------------------------------------------------


@pytest.mark.parametrize("scale", [1.0, 10.0])
@pytest.mark.parametrize("max_jerk", [1.0, 2.5])
def test_durations_match_ruckig(oracle: RuckigOracle, scale: float, max_jerk: float) -> None:
    states = random_states(int(10 * scale + 4 * max_jerk), 2000, scale)
    expected = np.array([oracle.duration(x, max_jerk) for x in states])
    ours = np.array([solve(x, max_jerk).duration for x in states])
    # Observed agreement is ~1e-14; the brief asks for 1e-6.
    np.testing.assert_allclose(ours, expected, rtol=1e-9, atol=0.0)
    np.testing.assert_allclose(durations(states, max_jerk), expected, rtol=1e-9, atol=0.0)


@pytest.mark.parametrize("scale", [1.0, 10.0])
@pytest.mark.parametrize("max_jerk", [1.0, 2.5])
def test_switch_times_match_ruckig(oracle: RuckigOracle, scale: float, max_jerk: float) -> None:
    for x in random_states(int(100 * scale + max_jerk), 500, scale):
        solution = solve(x, max_jerk)
        times, jerks = oracle.arcs(x, max_jerk)
        assert list(solution.jerk) == jerks, x
        np.testing.assert_allclose(
            solution.switch_times, times, rtol=0.0, atol=1e-9 * solution.duration
        )


def test_states_follow_ruckig_trajectory(oracle: RuckigOracle) -> None:
    for x in random_states(7, 50, 3.0):
        solution = solve(x, 2.5)
        trajectory = oracle(x, 2.5)
        for t in np.linspace(0.0, solution.duration, 9):
            expected = np.ravel(trajectory.at_time(t))
            np.testing.assert_allclose(
                solution.at(t), expected, rtol=0.0, atol=1e-9 * state_scale(solution).max()
            )


# --- invariants --------------------------------------------------------------------------------


def check_structure(solution: MinTimeSolution) -> None:
    u = solution.max_jerk
    assert len(solution.jerk) == len(solution.switch_times) + 1 <= 3
    assert all(j in (u, -u) for j in solution.jerk)
    assert all(a == -b for a, b in itertools.pairwise(solution.jerk))
    bounds = (0.0, *solution.switch_times, solution.duration)
    assert all(a < b for a, b in itertools.pairwise(bounds))
    end = solution.at(solution.duration)
    assert np.all(np.abs(end) <= 1e-9 * state_scale(solution)), (solution, end)


@pytest.mark.parametrize("scale", [1e-3, 1.0, 10.0, 1e3])
@pytest.mark.parametrize("max_jerk", [1.0, 2.5])
def test_trajectories_end_at_origin(scale: float, max_jerk: float) -> None:
    for x in random_states(3, 1000, scale):
        check_structure(solve(x, max_jerk))


@settings(max_examples=300, derandomize=True, deadline=None, database=None)
@given(
    x=st.tuples(*[st.floats(-20.0, 20.0, allow_subnormal=False)] * 3),
    max_jerk=st.sampled_from([1.0, 2.5, 0.3]),
)
def test_structure_property(x: tuple[float, float, float], max_jerk: float) -> None:
    solution = solve(x, max_jerk)
    if solution.duration == 0.0:
        assert x == (0.0, 0.0, 0.0)
        return
    check_structure(solution)
    assert durations(np.array([x]), max_jerk)[0] == pytest.approx(solution.duration, rel=1e-13)


def test_resolving_on_the_optimal_arcs_gives_the_remaining_time() -> None:
    # The first arc runs through the interior of a region: well conditioned. The second arc runs
    # on the switching surface, where T(x) is only Hölder-1/2 on one side, and the last on a
    # one-arc curve, where it is Hölder-1/3: rounding of at(t) alone (1e-16) moves the exact
    # minimum time by up to ~1e-7 and ~1e-4 of T there.
    tolerance = (1e-12, 1e-6, 1e-3)
    rng = np.random.default_rng(11)
    for x in random_states(5, 500, 10.0):
        max_jerk = float(rng.choice([1.0, 2.5]))
        solution = solve(x, max_jerk)
        bounds = (0.0, *solution.switch_times, solution.duration)
        first = 3 - len(solution.jerk)  # profile arcs of zero length come first
        for k in range(len(solution.jerk)):
            t = bounds[k] + rng.uniform(0.05, 0.95) * (bounds[k + 1] - bounds[k])
            remaining = solve(solution.at(t), max_jerk).duration
            limit = tolerance[first + k]
            assert remaining == pytest.approx(solution.duration - t, abs=limit * solution.duration)


def test_symmetry_and_homogeneity() -> None:
    for x in random_states(9, 300, 2.0):
        base = solve(x)
        mirrored = solve(-x)
        assert mirrored.duration == pytest.approx(base.duration, rel=1e-12)
        assert mirrored.jerk == tuple(-j for j in base.jerk)
        # Scaling time by λ maps (p, v, a) to (λ³p, λ²v, λa): exact for powers of two.
        for k in (-90, -30, -3, 3, 30, 90):
            lam = math.ldexp(1.0, k)
            scaled = (x[0] * lam**3, x[1] * lam**2, x[2] * lam)
            assert solve(scaled).duration == pytest.approx(lam * base.duration, rel=1e-13)
            assert durations([scaled])[0] == pytest.approx(lam * base.duration, rel=1e-13)
        # max_jerk scales out: T(x, U) = T(x / U, 1).
        assert solve(x * 2.5, 2.5).duration == pytest.approx(base.duration, rel=1e-13)


@pytest.mark.parametrize("kind", ["surface", "last_arc_short", "first_arc_short", "one_arc"])
def test_near_degenerate_profiles(kind: str) -> None:
    # Start states built backward from exact arc times, then rounded to floats. Rounding moves
    # them off the switching surface (or one-arc curve) by ~1e-16, which the minimum time feels
    # as ~1e-8 (surface) or ~1e-5 (curve) relative: the tolerances below.
    rng = np.random.default_rng(
        ["surface", "last_arc_short", "first_arc_short", "one_arc"].index(kind)
    )
    tolerance = {"surface": 1e-6, "last_arc_short": 1e-6, "first_arc_short": 1e-12, "one_arc": 1e-3}
    for _ in range(200):
        sign = int(rng.choice([-1, 1]))
        times = [Fraction(float(t)) for t in rng.uniform(0.01, 2.0, 3)]
        if kind == "surface":
            times[int(rng.choice([0, 2]))] = Fraction(0)
        elif kind == "last_arc_short":
            times[2] *= Fraction(10) ** -int(rng.integers(3, 12))
        elif kind == "first_arc_short":
            times[0] *= Fraction(10) ** -int(rng.integers(3, 12))
        else:
            times[1] = Fraction(0)
        x = back_integrate(sign, times)
        solution = solve(x)
        assert solution.duration == pytest.approx(float(sum(times)), rel=tolerance[kind])
        check_structure(solution)


def test_durations_equal_solve() -> None:
    for scale, max_jerk in ((1.0, 1.0), (10.0, 2.5), (1e-4, 1.0), (1e4, 0.5)):
        states = random_states(21, 5000, scale)
        expected = [solve(x, max_jerk).duration for x in states]
        # Equal up to the last bit of numpy's cbrt/arccos versus math's.
        np.testing.assert_allclose(durations(states, max_jerk), expected, rtol=1e-13, atol=0.0)
    assert durations(np.empty((0, 3))).shape == (0,)
    # Rows of very different sizes in one array (some are normalised first, some not).
    rng = np.random.default_rng(22)
    lam = 10.0 ** rng.uniform(-40, 40, size=3000)
    mixed = random_states(23, 3000, 1.0) * np.stack((lam**3, lam**2, lam), axis=1)
    mixed[::100] = 0.0
    expected = [solve(x).duration for x in mixed]
    np.testing.assert_allclose(durations(mixed), expected, rtol=1e-13, atol=0.0)


# --- trajectory evaluation ---------------------------------------------------------------------


def test_at_shapes_and_clipping() -> None:
    solution = solve(REFERENCE_X0)
    assert solution.at(0.3).shape == (3,)
    assert solution.at(np.linspace(0.0, 1.0, 7)).shape == (7, 3)
    assert solution.at(np.zeros((2, 5))).shape == (2, 5, 3)
    assert solution.at([0.1, 0.2]).shape == (2, 3)
    assert np.array_equal(solution.at(-1.0), np.asarray(REFERENCE_X0))
    assert np.array_equal(solution.at(0.0), np.asarray(REFERENCE_X0))
    end = solution.at(solution.duration)
    assert np.array_equal(solution.at(solution.duration + 5.0), end)
    assert np.array_equal(solution.at(math.inf), end)
    times = np.array([-1.0, 0.5, 1.0, 2.0, 10.0])
    stacked = solution.at(times)
    for row, t in zip(stacked, times, strict=True):
        assert np.array_equal(row, solution.at(t))


def test_scalar_and_vector_evaluation_agree_bitwise() -> None:
    rng = np.random.default_rng(17)
    for x in random_states(19, 100, 4.0):
        solution = solve(x, 2.5)
        special = [*solution.switch_times, solution.duration]
        times = np.array(
            [
                -1.0,
                0.0,
                *special,
                *(math.nextafter(t, -math.inf) for t in special),
                *(math.nextafter(t, math.inf) for t in special),
                *rng.uniform(0.0, 1.2 * solution.duration, 10),
            ]
        )
        states = solution.at(times)
        jerks = solution.jerk_at(times)
        for t, state, jerk in zip(times, states, jerks, strict=True):
            assert np.array_equal(solution.at(float(t)), state)
            assert solution.jerk_at(float(t)) == jerk


def test_at_integrates_the_jerk() -> None:
    # Finite differences of at() reproduce velocity, acceleration and jerk_at() inside the arcs.
    solution = solve((1.3, -0.4, 0.9), 2.5)
    bounds = (0.0, *solution.switch_times, solution.duration)
    h = 1e-4
    for k in range(len(solution.jerk)):
        t = 0.5 * (bounds[k] + bounds[k + 1])
        before, here, after = solution.at([t - h, t, t + h])
        derivative = (after - before) / (2 * h)
        np.testing.assert_allclose(derivative[:2], here[1:], rtol=0.0, atol=1e-7)
        assert (after[2] - before[2]) / (2 * h) == pytest.approx(solution.jerk_at(t), rel=1e-9)


def test_at_is_continuous_across_switches() -> None:
    for x in random_states(13, 200, 5.0):
        solution = solve(x, 1.0)
        scale = state_scale(solution)
        for tau in solution.switch_times:
            left = solution.at(math.nextafter(tau, -math.inf))
            right = solution.at(tau)
            assert np.all(np.abs(left - right) <= 1e-13 * scale)


def test_jerk_at() -> None:
    solution = solve(REFERENCE_X0, 2.5)
    t1, t2 = solution.switch_times
    assert solution.jerk == (2.5, -2.5, 2.5)
    assert solution.jerk_at(0.0) == 2.5
    assert solution.jerk_at(-3.0) == 2.5
    assert solution.jerk_at(t1) == -2.5  # right-continuous
    assert solution.jerk_at(math.nextafter(t1, 0.0)) == 2.5
    assert solution.jerk_at(t2) == 2.5
    assert solution.jerk_at(solution.duration) == 0.0
    assert solution.jerk_at(solution.duration + 1.0) == 0.0
    assert isinstance(solution.jerk_at(0.1), float)
    values = solution.jerk_at(np.array([0.0, t1, t2, solution.duration]))
    assert values.tolist() == [2.5, -2.5, 2.5, 0.0]


def test_solution_is_frozen_and_accepts_sequences() -> None:
    solution = solve(np.array(REFERENCE_X0))
    assert solution == solve(list(REFERENCE_X0)) == solve(REFERENCE_X0, 1)
    assert isinstance(solution.x0, tuple) and all(type(c) is float for c in solution.x0)
    with pytest.raises(AttributeError):
        solution.duration = 1.0  # type: ignore[misc]


# --- validation --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "x",
    [
        (math.nan, 0.0, 0.0),
        (0.0, math.inf, 0.0),
        (0.0, 0.0, -math.inf),
        (1.0, 2.0),
        (1.0, 2.0, 3.0, 4.0),
        np.zeros((3, 1)),
        np.zeros(4),
        "abc",
        None,
        ("a", 0.0, 0.0),
    ],
)
def test_solve_rejects_bad_states(x: object) -> None:
    with pytest.raises(ValueError, match=r"^x must be a finite 3-vector, got "):
        solve(x)  # type: ignore[arg-type]


def test_solve_error_message_shows_the_value() -> None:
    with pytest.raises(ValueError, match=r"x must be a finite 3-vector, got \[nan, 0, 0\]"):
        solve([math.nan, 0, 0])


@pytest.mark.parametrize("max_jerk", [0.0, -1.0, math.nan, math.inf, "fast", None])
def test_rejects_bad_max_jerk(max_jerk: object) -> None:
    with pytest.raises(ValueError, match=r"^max_jerk must be a finite number > 0, got "):
        solve((1.0, 0.0, 0.0), max_jerk)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"^max_jerk must be a finite number > 0, got "):
        durations([(1.0, 0.0, 0.0)], max_jerk)  # type: ignore[arg-type]


def test_rejects_overflowing_scaled_states() -> None:
    with pytest.raises(ValueError, match=r"x / max_jerk must be finite"):
        solve((1e300, 0.0, 0.0), 1e-300)
    with pytest.raises(ValueError, match=r"X / max_jerk must be finite"):
        durations([(1e300, 0.0, 0.0)], 1e-300)


def test_durations_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match=r"^X must be an \(N, 3\) array of states, got shape"):
        durations(np.zeros(3))
    with pytest.raises(ValueError, match=r"^X must be an \(N, 3\) array of states, got shape"):
        durations(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"^X must be finite, got \[0, nan, 0\] in row 1"):
        durations([(0.0, 0.0, 0.0), (0.0, math.nan, 0.0)])


def test_at_rejects_nan_times() -> None:
    with pytest.raises(ValueError, match=r"^t must not be NaN"):
        solve(REFERENCE_X0).at([0.0, math.nan])
