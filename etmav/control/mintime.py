"""Time-optimal control of the triple integrator to the origin (Athans & Falb), in closed form.

One axis: x = (x1, x2, x3) = (position, velocity, acceleration), ẋ1 = x2, ẋ2 = x3, ẋ3 = u,
|u| <= max_jerk. The time-optimal control to the origin is bang-bang with at most two switches:
jerk s·U, −s·U, s·U on three arcs of durations t1, t2, t3 >= 0 (U = max_jerk, s = ±1).

Derivation (U scaled out: y = x / U, u = ±1; then s = +1 after mirroring z = s·y).
Along an arc of jerk j the quantities v − a²/(2j) and p − v·a/j + a³/(3j²) are constant. With
F = v − a²/2 and P = p − v·a + a³/3 of the start state, A = a + t1 the acceleration at the first
switch and w = t3, the terminal conditions read

    w² − A² = F,        A·(F + w²) + w³ + P = 0,

and with σ = t2 = A + w (so that A − w = −F/σ) they reduce to the depressed quartic

    σ⁴ + 4F·σ² + 4P·σ − F² = 0.

Its largest real root is t2 (the quartic is convex to the right of the admissible root, and the
extremal is unique), then t1 = (σ − F/σ)/2 − a, t3 = (σ + F/σ)/2 and T = t1 + t2 + t3 = 2σ − a.
The quartic is solved by Ferrari's method. Its resolvent cubic m·((m + 2F)² + F²) = 2P² is solved
by Cardano (a small root is recomputed as 2P² over the squared modulus of the complex pair, free
of cancellation) or by Viète; where Ferrari's last step cancels, one guarded Newton step on the
quartic polishes σ. The sign s of the first arc comes from the switching surface (the states that
reach the origin with at most one switch); should rounding pick the wrong side (the first or last
arc then comes out clearly negative), the other sign is taken. States whose size would over- or
underflow the 12th powers in the formulas are first normalised by a power of two (exact: the
problem is homogeneous, T(λ³p, λ²v, λa) = λ·T(p, v, a)).

Conditioning, which no algorithm can beat: the minimum time is only Hölder continuous where an arc
vanishes. Within a relative distance δ of the switching surface on the side where the last arc is
short, T moves by about √δ; within δ of the one-arc curves (and of the origin), by about ∛δ. At
rounding distance (δ ~ 1e-16) that is 1e-8 and 5e-6 relative, respectively.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MinTimeSolution", "integrate", "solve"]

# An arc shorter than this fraction of the duration is merged into its neighbour (its switch is
# dropped): that moves the end state by less than this fraction of its natural scale, whereas
# keeping it could put switches on top of each other (or on the final time) after rounding. The
# duration is not changed.
ARC_MERGE_RELATIVE = 1e-13

# The smaller quadratic factor of Ferrari's split holds the admissible root when that root is
# (nearly) double; rounding can make its discriminant slightly negative. Discriminants above
# -DISCRIMINANT_SLACK times their magnitude count as zero.
DISCRIMINANT_SLACK = 1e-10

# A Newton step is taken only where |g|·|g''| / g'^2 is below this bound (well inside the
# quadratic convergence region); elsewhere (near double roots) the closed form is kept.
NEWTON_SAFETY = 0.1

# A profile whose first or last arc comes out negative by more than this fraction of the duration
# (before clamping) is the wrong one: the other sign of the first arc is tried.
VIOLATION_TOLERANCE = 1e-12

_INF = math.inf
_sqrt = math.sqrt
_cbrt = math.cbrt
_NDARRAY = np.ndarray
_cos = math.cos
_acos = math.acos


@dataclass(frozen=True, slots=True)
class MinTimeSolution:
    """The time-optimal bang-bang trajectory from ``x0`` to the origin.

    ``switch_times`` are measured from the start, ascending, strictly inside (0, duration);
    ``jerk`` holds the jerk on each arc (±max_jerk), one more entry than ``switch_times``.
    At the origin: ``duration`` 0, no switches, ``jerk == (0.0,)``.
    """

    x0: tuple[float, float, float]
    max_jerk: float
    duration: float
    switch_times: tuple[float, ...]
    jerk: tuple[float, ...]

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """State (position, velocity, acceleration) at time ``t`` on the optimal trajectory.

        Scalar ``t`` gives shape (3,), ``t`` of shape S gives S + (3,). Times are clipped to
        [0, duration]: ``x0`` before the start, the end state (the origin up to rounding) after.
        Exact piecewise-cubic evaluation, vectorised over ``t``.
        """
        if isinstance(t, (float, int)):  # the per-tick case: plain floats, same bits
            return np.array(self._state_at(float(t)))
        tt = _times(t)
        starts, states = self._arcs()
        tt = np.minimum(tt, self.duration)
        idx = np.searchsorted(starts[1:], tt, side="right")
        p, v, a = integrate(
            states[idx, 0],
            states[idx, 1],
            states[idx, 2],
            np.asarray(self.jerk)[idx],
            tt - starts[idx],
        )
        return np.stack((p, v, a), axis=-1)

    def jerk_at(self, t: ArrayLike) -> Any:
        """Jerk at time ``t`` (float for scalar ``t``, else an array of the same shape).

        Right-continuous at the switches, 0 from ``duration`` on; ``t < 0`` counts as 0.
        """
        if isinstance(t, (float, int)):
            if math.isnan(t):
                raise ValueError(f"t must not be NaN, got {t!r}")
            if t >= self.duration:
                return 0.0
            for switch, jerk in zip(self.switch_times, self.jerk, strict=False):
                if t < switch:
                    return jerk
            return self.jerk[-1]
        tt = _times(t)
        idx = np.searchsorted(np.asarray(self.switch_times, dtype=float), tt, side="right")
        u = np.where(tt < self.duration, np.asarray(self.jerk)[idx], 0.0)
        return float(u) if u.ndim == 0 else u

    def _state_at(self, t: float) -> tuple[float, float, float]:
        """``at`` for one float time, with the same operations as the vectorised path."""
        if math.isnan(t):
            raise ValueError(f"t must not be NaN, got {t!r}")
        if t <= 0.0:
            return self.x0
        t = min(t, self.duration)
        state = self.x0
        start = 0.0
        last = len(self.jerk) - 1
        for k, (end, j) in enumerate(
            zip((*self.switch_times, self.duration), self.jerk, strict=True)
        ):
            if t < end or k == last:
                return integrate(state[0], state[1], state[2], j, t - start)
            state = integrate(state[0], state[1], state[2], j, end - start)
            start = end
        return state  # (not reached: the last arc returns)

    def arcs(self) -> tuple[tuple[float, tuple[float, float, float], float], ...]:
        """(start time, start state, jerk) of each arc, the start states integrated from ``x0``
        arc by arc with :func:`integrate` (the same operations as :meth:`at`, so the same bits)."""
        starts = (0.0, *self.switch_times)
        ends = (*self.switch_times, self.duration)
        state = self.x0
        out = []
        for t0, t1, j in zip(starts, ends, self.jerk, strict=True):
            out.append((t0, state, j))
            state = integrate(state[0], state[1], state[2], j, t1 - t0)
        return tuple(out)

    def end_state(self) -> tuple[float, float, float]:
        """The state at ``duration`` (the origin up to rounding)."""
        return self._state_at(self.duration)

    def _arcs(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Start times (n,) and start states (n, 3) of the n arcs."""
        arcs = self.arcs()
        return np.asarray([a[0] for a in arcs]), np.asarray([a[1] for a in arcs], dtype=float)


def integrate(p: Any, v: Any, a: Any, j: Any, dt: Any) -> tuple[Any, Any, Any]:
    """State after ``dt`` at constant jerk ``j`` from (p, v, a); floats or broadcasting arrays.
    The one implementation of the triple integrator's constant-jerk flow in etmav."""
    return (
        p + dt * (v + dt * (0.5 * a + dt * (j / 6.0))),
        v + dt * (a + dt * (0.5 * j)),
        a + dt * j,
    )


def _times(t: ArrayLike) -> NDArray[np.float64]:
    tt = np.asarray(t, dtype=float)
    if np.isnan(tt).any():
        raise ValueError(f"t must not be NaN, got {t!r}")
    return np.asarray(np.maximum(tt, 0.0), dtype=float)


def _show(x: Any) -> str:
    try:
        values = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        return repr(x)
    if values.ndim != 1:
        return f"{x!r} (shape {values.shape})"
    return "[" + ", ".join(f"{value:g}" for value in values) + "]"


def _check_max_jerk(max_jerk: Any) -> float:
    try:
        u = float(max_jerk)
    except (TypeError, ValueError):
        u = math.nan
    if not (u > 0.0 and u < math.inf):
        raise ValueError(f"max_jerk must be a finite number > 0, got {max_jerk!r}")
    return u


def solve(x: ArrayLike, max_jerk: float = 1.0) -> MinTimeSolution:  # noqa: C901, PLR0912, PLR0915
    """Time-optimal bang-bang trajectory from state ``x`` (position, velocity, acceleration)
    to the origin with |jerk| <= ``max_jerk``.

    Closed form on Python floats (no numpy in the computation): cheap enough to call per control
    event. Raises ValueError for a non-finite or wrongly shaped ``x`` or a bad ``max_jerk``.

    Written out: one pass over plain floats with the checks inline (a call costs about a third
    of Ruckig's, ``bench/mintime.py``); helper calls per branch would double that.
    """
    values: Any = x
    if values.__class__ is _NDARRAY:
        if values.shape != (3,):
            raise ValueError(f"x must be a finite 3-vector, got {_show(x)}")
        values = values.tolist()  # (Python floats: faster from here on)
    try:
        x1, x2, x3 = values
        x1 = float(x1)
        x2 = float(x2)
        x3 = float(x3)
    except (TypeError, ValueError):
        raise ValueError(f"x must be a finite 3-vector, got {_show(x)}") from None
    x0 = (x1, x2, x3)
    if max_jerk.__class__ is float and max_jerk == 1.0:
        u = 1.0
    else:
        u = _check_max_jerk(max_jerk)
        x1 /= u
        x2 /= u
        x3 /= u
    if x1 == 0.0 and x2 == 0.0 and x3 == 0.0:
        return _make(x0, u, 0.0, (), (0.0,))
    aa = x3 * x3
    size = aa * aa * aa + x2 * x2 * abs(x2) + x1 * x1  # ~ (time scale)⁶
    scale = 1.0
    if not _SIZE_LOW < size < _SIZE_HIGH:
        # Non-finite input lands here too (size is then inf or nan).
        if not (math.isfinite(x0[0]) and math.isfinite(x0[1]) and math.isfinite(x0[2])):
            raise ValueError(f"x must be a finite 3-vector, got {_show(x)}")
        # The formulas reach the 12th power of the time scale: normalise by a power of two
        # (exact, since the problem is homogeneous: T(λ³p, λ²v, λa) = λ·T(p, v, a)).
        if x1 * 0.0 + x2 * 0.0 + x3 * 0.0 != 0.0:
            raise ValueError(
                f"x / max_jerk must be finite, got x = {_show(x0)}, max_jerk = {max_jerk!r}"
            )
        k = _scale_exponent(x1, x2, x3)
        scale = math.ldexp(1.0, k)
        x1 = math.ldexp(x1, -3 * k)
        x2 = math.ldexp(x2, -2 * k)
        x3 = math.ldexp(x3, -k)
        aa = x3 * x3

    # Switching surface: the states reaching the origin with jerk -r then +r (r = ±1), given
    # as position over (v, a); the first arc has s = +1 below it. On it, the s = r solution
    # (first arc 0, a simple root) is taken rather than the s = -r one (last arc 0, a double
    # root).
    if x2 + 0.5 * x3 * abs(x3) >= 0.0:
        r = 1.0
        g = 0.5 * aa + x2
        gap = aa * x3 * (1.0 / 6.0) - g * (x3 + _sqrt(g)) - x1
    else:
        r = -1.0
        g = 0.5 * aa - x2
        gap = aa * x3 * (1.0 / 6.0) + g * (_sqrt(g) - x3) - x1
    s = 1.0 if gap > 0.0 else -1.0 if gap < 0.0 else r
    if s > 0.0:
        t1, t2, rest, bad = _profile(x1, x2, x3)
    else:
        t1, t2, rest, bad = _profile(-x1, -x2, -x3)
    if bad > VIOLATION_TOLERANCE:  # rounding put s on the wrong side: keep the better one
        u1, u2, u3, other = _profile(-s * x1, -s * x2, -s * x3)
        if other < bad:
            s, t1, t2, rest = -s, u1, u2, u3
    if scale != 1.0:
        t1 *= scale
        t2 *= scale
        rest *= scale

    total = t2 + rest
    merge = ARC_MERGE_RELATIVE * total
    j = s * u
    if t2 <= merge:
        return _make(x0, u, total, (), (j,))
    t12 = t1 + t2
    if t1 > merge:
        if rest - t1 > merge:
            return _make(x0, u, total, (t1, t12), (j, -j, j))
        return _make(x0, u, total, (t1,), (j, -j))
    if rest - t1 > merge:
        return _make(x0, u, total, (t12,), (-j, j))
    return _make(x0, u, total, (), (-j,))


# Outside this range of |a|⁶ + |v|³ + p² (units of max_jerk) the state is normalised first.
_SIZE_LOW = 1e-120
_SIZE_HIGH = 1e120


def _scale_exponent(x1: float, x2: float, x3: float) -> int:
    """k with 2**k near the time scale max(|x3|, |x2|^(1/2), |x1|^(1/3)) of a state."""
    tau = max(abs(x3), math.sqrt(abs(x2)), math.cbrt(abs(x1)))
    return math.frexp(tau)[1]


_Maker = Callable[
    [tuple[float, float, float], float, float, tuple[float, ...], tuple[float, ...]],
    MinTimeSolution,
]


def _make_solution() -> _Maker:
    # The generated __init__ of a frozen dataclass goes through object.__setattr__ per field
    # (~0.7 µs); writing the slots directly builds the same object in half the time.
    new = object.__new__
    cls = MinTimeSolution
    slots = cls.__dict__
    set_x0 = slots["x0"].__set__
    set_u = slots["max_jerk"].__set__
    set_t = slots["duration"].__set__
    set_sw = slots["switch_times"].__set__
    set_j = slots["jerk"].__set__

    def make(
        x0: tuple[float, float, float],
        max_jerk: float,
        duration: float,
        switch_times: tuple[float, ...],
        jerk: tuple[float, ...],
    ) -> MinTimeSolution:
        obj = new(cls)
        set_x0(obj, x0)
        set_u(obj, max_jerk)
        set_t(obj, duration)
        set_sw(obj, switch_times)
        set_j(obj, jerk)
        return obj

    return make


_make = _make_solution()


def _profile(p: float, v: float, a: float) -> tuple[float, float, float, float]:  # noqa: C901, PLR0912, PLR0915
    """t1, t2 and t1 + t3 of the profile +1, -1, +1 from (p, v, a) to the origin, and by how much
    (relative to the duration) the unclamped t1 or t3 came out negative.

    Written out: Ferrari's method with its guards in one body of float arithmetic, the hot
    path of every plan.
    """
    # (Constant expressions such as 26.0 / 27.0 are folded by the compiler; conditional
    # expressions stand in for min/max, which cost ~80 ns more per call on this hot path.)
    sqrt = _sqrt
    big_f = v - 0.5 * a * a
    big_p = p + a * (a * a * (1.0 / 3.0) - v)
    f2 = big_f * big_f

    # Resolvent cubic m·((m + 2F)² + F²) = 2P², largest real root, with m = y − 4F/3.
    p2 = big_p * big_p
    hq = (26.0 / 27.0) * f2 * big_f + p2
    disc = hq * hq - f2 * f2 * f2 * (1.0 / 729.0)
    if disc >= 0.0:  # one real root: Cardano
        c = _cbrt(hq + sqrt(disc)) if hq >= 0.0 else _cbrt(hq - sqrt(disc))
        if c != 0.0:
            c2 = f2 / (9.0 * c)
            m = c + c2 - (4.0 / 3.0) * big_f
            if m < abs(big_f):
                # m = y − 4F/3 lost digits to cancellation; 2P² over the squared modulus of
                # the complex pair of roots has none.
                re = 0.5 * m + 2.0 * big_f
                m = 2.0 * p2 / (re * re + 0.75 * (c - c2) * (c - c2))
        else:
            m = -(4.0 / 3.0) * big_f
    else:  # three real roots (F < 0, and then m > |F|): Viète
        cos3 = -27.0 * hq / (big_f * f2)
        cos3 = 1.0 if cos3 > 1.0 else -1.0 if cos3 < -1.0 else cos3  # noqa: FURB136
        m = -(2.0 / 3.0) * big_f * (_cos(_acos(cos3) * (1.0 / 3.0)) + 2.0)

    # Ferrari: with k = √(2m) the quartic splits into σ² − kσ + 2F + m + 2P/k and
    # σ² + kσ + 2F + m − 2P/k. Their discriminants are base ± root_h with root_h = 8|P|/k
    # (= 4√((m + 2F)² + F²) by the resolvent, the form used when k = 0).
    k = sqrt(2.0 * m)
    if k > 0.0:
        root_h = 8.0 * abs(big_p) / k
    else:
        mf = m + 2.0 * big_f
        root_h = 4.0 * sqrt(mf * mf + f2)
    base = -2.0 * m - 8.0 * big_f
    tk = k if big_p <= 0.0 else -k
    d = base + root_h
    sigma = 0.5 * (tk + sqrt(d)) if d > 0.0 else 0.5 * tk
    if big_f < 0.0:  # else the other factor has complex roots (its discriminant is < 0)
        d_b = base - root_h
        if d_b > -DISCRIMINANT_SLACK * (abs(base) + root_h):
            sigma_b = 0.5 * (sqrt(d_b) - tk) if d_b > 0.0 else -0.5 * tk
            if sigma_b > sigma:
                sigma = sigma_b
                d = d_b

    if 2.0 * sigma < k or 8.0 * d < root_h:
        # Cancellation in the last step: one guarded Newton step on the quartic
        # g(σ) = σ⁴ + 4Fσ² + 4Pσ − F².
        s2 = sigma * sigma
        gval = (s2 + 4.0 * big_f) * s2 + 4.0 * big_p * sigma - f2
        gder = 4.0 * (sigma * (s2 + 2.0 * big_f) + big_p)
        if gder > 0.0 and abs(gval) * (12.0 * s2 + 8.0 * big_f) < NEWTON_SAFETY * gder * gder:
            sigma -= gval / gder

    # T = t1 + t2 + t3 = 2σ − a depends on σ alone; the split of σ − a into t1 and t3 is
    # ill-conditioned near the one-arc curves (σ -> 0, where it does not matter), so it is
    # clamped into [0, σ − a] without touching T.
    if sigma <= 0.0:
        sigma = 0.0
        t1 = 0.0
    else:
        t1 = 0.5 * (sigma - big_f / sigma) - a
    rest = sigma - a
    if rest <= 0.0:  # T = 2σ − a <= σ: not this sign
        return 0.0, sigma, 0.0, _INF
    if t1 < 0.0:
        return 0.0, sigma, rest, -t1 / (sigma + rest)
    if t1 > rest:
        return rest, sigma, rest, (t1 - rest) / (sigma + rest)
    return t1, sigma, rest, 0.0
