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
extremal is unique), then t1 = (σ − F/σ)/2 − a and t3 = (σ + F/σ)/2. The quartic is solved by
Ferrari's method; its resolvent cubic m·((m + 2F)² + F²) = 2P² is solved by Cardano or
Viète, and one guarded Newton step on each polishes the roots. The sign s of the first arc comes
from the switching surface (the states that reach the origin with at most one switch).

Conditioning, which no algorithm can beat: the minimum time is only Hölder continuous where an arc
vanishes. Within a relative distance δ of the switching surface on the side where the last arc is
short, T moves by about √δ; within δ of the one-arc curves (and of the origin), by about ∛δ. At
rounding distance (δ ~ 1e-16) that is 1e-8 and 5e-6 relative, respectively.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["MinTimeSolution", "durations", "solve"]

# Arcs shorter than this fraction of the total time are dropped: they move the end state by less
# than this fraction of its natural scale, and keeping them would put switches on top of each
# other (or on the final time) after rounding.
ARC_DROP_RELATIVE = 1e-13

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

_THIRD = 1.0 / 3.0
_CARDANO_C = 26.0 / 27.0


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

    @overload
    def at(self, t: float) -> NDArray[np.float64]: ...
    @overload
    def at(self, t: ArrayLike) -> NDArray[np.float64]: ...

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """State (position, velocity, acceleration) at time ``t`` on the optimal trajectory.

        Scalar ``t`` gives shape (3,), ``t`` of shape S gives S + (3,). Times are clipped to
        [0, duration]: ``x0`` before the start, the end state (the origin up to rounding) after.
        Exact piecewise-cubic evaluation, vectorised over ``t``.
        """
        tt = _times(t)
        starts, states = self._arcs()
        tt = np.minimum(tt, self.duration)
        idx = np.searchsorted(starts[1:], tt, side="right")
        p, v, a = _integrate(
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
        tt = _times(t)
        idx = np.searchsorted(np.asarray(self.switch_times, dtype=float), tt, side="right")
        u = np.where(tt < self.duration, np.asarray(self.jerk)[idx], 0.0)
        return float(u) if u.ndim == 0 else u

    def _arcs(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Start times (n,) and start states (n, 3) of the n arcs."""
        starts = (0.0, *self.switch_times)
        ends = (*self.switch_times, self.duration)
        state = self.x0
        states = []
        for t0, t1, j in zip(starts, ends, self.jerk, strict=True):
            states.append(state)
            state = _integrate(state[0], state[1], state[2], j, t1 - t0)
        return np.asarray(starts), np.asarray(states, dtype=float)


def _integrate(p: Any, v: Any, a: Any, j: Any, dt: Any) -> tuple[Any, Any, Any]:
    """State after ``dt`` at constant jerk ``j`` from (p, v, a); floats or broadcasting arrays."""
    return (
        p + dt * (v + dt * (0.5 * a + dt * (j / 6.0))),
        v + dt * (a + dt * (0.5 * j)),
        a + dt * j,
    )


def _times(t: ArrayLike) -> NDArray[np.float64]:
    tt = np.asarray(t, dtype=float)
    if np.isnan(tt).any():
        raise ValueError(f"t must not be NaN, got {t!r}")
    return np.maximum(tt, 0.0)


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


def solve(x: ArrayLike, max_jerk: float = 1.0) -> MinTimeSolution:
    """Time-optimal bang-bang trajectory from state ``x`` (position, velocity, acceleration)
    to the origin with |jerk| <= ``max_jerk``.

    Closed form on Python floats (no numpy in the computation): cheap enough to call per control
    event. Raises ValueError for a non-finite or wrongly shaped ``x`` or a bad ``max_jerk``.
    """
    if isinstance(x, np.ndarray) and x.shape != (3,):
        raise ValueError(f"x must be a finite 3-vector, got {_show(x)}")
    try:
        x1, x2, x3 = x  # type: ignore[misc]
        x1 = float(x1)
        x2 = float(x2)
        x3 = float(x3)
    except (TypeError, ValueError):
        raise ValueError(f"x must be a finite 3-vector, got {_show(x)}") from None
    if not (math.isfinite(x1) and math.isfinite(x2) and math.isfinite(x3)):
        raise ValueError(f"x must be a finite 3-vector, got {_show(x)}")
    if max_jerk == 1.0:
        u = 1.0
        p, v, a = x1, x2, x3
    else:
        u = _check_max_jerk(max_jerk)
        p, v, a = x1 / u, x2 / u, x3 / u
    x0 = (x1, x2, x3)
    if p == 0.0 and v == 0.0 and a == 0.0:
        return MinTimeSolution(x0, u, 0.0, (), (0.0,))

    s, t1, t2, t3 = _arcs_scalar(p, v, a)

    # Zero (or negligible) arcs are dropped; a dropped middle arc merges its neighbours.
    drop = ARC_DROP_RELATIVE * (t1 + t2 + t3)
    j = s * u
    if t2 <= drop:
        return MinTimeSolution(x0, u, t1 + t2 + t3, (), (j,))
    if t1 <= drop:
        if t3 <= drop:
            return MinTimeSolution(x0, u, t2, (), (-j,))
        return MinTimeSolution(x0, u, t2 + t3, (t2,), (-j, j))
    if t3 <= drop:
        return MinTimeSolution(x0, u, t1 + t2, (t1,), (j, -j))
    return MinTimeSolution(x0, u, t1 + t2 + t3, (t1, t1 + t2), (j, -j, j))


def _arcs_scalar(p: float, v: float, a: float) -> tuple[float, float, float, float]:
    """Sign s of the first arc and the arc durations t1, t2, t3 >= 0 for |u| <= 1, x != 0."""
    # Switching surface: the states reaching the origin with jerk -r then +r (r = ±1), given
    # as position over (v, a); s = +1 below it. On it, the s = r solution (first arc 0, a simple
    # root) is taken rather than the s = -r one (last arc 0, a double root).
    f = v + 0.5 * a * abs(a)
    r = 1.0 if f >= 0.0 else -1.0
    g = 0.5 * a * a + r * v
    gap = a * a * a / 6.0 - r * g * (r * a + math.sqrt(g)) - p
    s = 1.0 if gap > 0.0 else -1.0 if gap < 0.0 else r
    t1, t2, t3, bad = _profile(s * p, s * v, s * a)
    if bad > VIOLATION_TOLERANCE:  # rounding put s on the wrong side: keep the better one
        u1, u2, u3, other = _profile(-s * p, -s * v, -s * a)
        if other < bad:
            return -s, u1, u2, u3
    return s, t1, t2, t3


def _profile(p: float, v: float, a: float) -> tuple[float, float, float, float]:
    """Arc durations t1, t2, t3 >= 0 of the profile +1, -1, +1 from (p, v, a) to the origin, and
    by how much (relative to the duration) the unclamped t1 or t3 came out negative."""
    sqrt = math.sqrt
    big_f = v - 0.5 * a * a
    big_p = p + a * (a * a * _THIRD - v)
    f2 = big_f * big_f

    # Resolvent cubic m·((m + 2F)² + F²) = 2P², largest real root, with m = y − 4F/3.
    hq = _CARDANO_C * f2 * big_f + big_p * big_p
    disc = hq * hq - f2 * f2 * f2 / 729.0
    if disc >= 0.0:
        c = math.cbrt(hq + math.copysign(sqrt(disc), hq))
        y = c + f2 / (9.0 * c) if c != 0.0 else 0.0
    else:  # three real roots (F < 0): Viète
        abs_f = -big_f
        cos3 = min(1.0, max(-1.0, 27.0 * hq / (abs_f * f2)))
        y = (2.0 * _THIRD) * abs_f * math.cos(math.acos(cos3) * _THIRD)
    m = y - 4.0 * _THIRD * big_f
    # Newton on the resolvent: Cardano loses m to cancellation when m << |F|.
    mf = m + 2.0 * big_f
    hres = m * (mf * mf + f2) - 2.0 * big_p * big_p
    hder = (3.0 * m + 5.0 * big_f) * (m + big_f)
    if hder > 0.0 and abs(hres) * abs(6.0 * m + 8.0 * big_f) < NEWTON_SAFETY * hder * hder:
        m -= hres / hder
    m = m if m > 0.0 else 0.0  # (a branch is cheaper than max() on this hot path)

    # Ferrari: the quartic splits into σ² ∓ kσ + ... with k = √(2m); P/k = ±√H/2 avoids
    # dividing by a small k.
    k = sqrt(2.0 * m)
    mf = m + 2.0 * big_f
    root_h = 4.0 * sqrt(mf * mf + f2)
    base = -2.0 * m - 8.0 * big_f
    tk = k if big_p <= 0.0 else -k
    d_a = base + root_h
    sigma = 0.5 * (tk + sqrt(d_a)) if d_a > 0.0 else 0.5 * tk
    d_b = base - root_h
    if d_b > -DISCRIMINANT_SLACK * (abs(base) + root_h):
        sigma_b = 0.5 * (-tk + sqrt(d_b)) if d_b > 0.0 else -0.5 * tk
        sigma = sigma_b if sigma_b > sigma else sigma

    # Newton polish on g(σ) = σ⁴ + 4Fσ² + 4Pσ − F².
    s2 = sigma * sigma
    gval = (s2 + 4.0 * big_f) * s2 + 4.0 * big_p * sigma - f2
    gder = 4.0 * (sigma * (s2 + 2.0 * big_f) + big_p)
    if gder > 0.0 and abs(gval) * (12.0 * s2 + 8.0 * big_f) < NEWTON_SAFETY * gder * gder:
        sigma -= gval / gder

    # T = t1 + t2 + t3 = 2σ − a depends on σ alone; the split of σ − a into t1 and t3 is
    # ill-conditioned near the one-arc curves (σ -> 0, where it does not matter), so it is
    # clamped into [0, σ − a] without touching T.
    sigma = sigma if sigma > 0.0 else 0.0
    rest = sigma - a
    if rest <= 0.0:
        return 0.0, sigma, 0.0, (-rest + 1.0) / (sigma + 1e-300)
    t1 = 0.5 * (sigma - big_f / sigma) - a if sigma > 0.0 else 0.0
    if t1 < 0.0:
        return 0.0, sigma, rest, -t1 / (sigma + rest)
    if t1 > rest:
        return rest, sigma, 0.0, (t1 - rest) / (sigma + rest)
    return t1, sigma, rest - t1, 0.0


def durations(X: ArrayLike, max_jerk: float = 1.0) -> NDArray[np.float64]:
    """Minimum times to the origin for the states in the rows of ``X`` (shape (N, 3)).

    Vectorised twin of ``solve(x, max_jerk).duration`` (same formulas, numpy arrays).
    """
    xs = np.asarray(X, dtype=float)
    if xs.ndim != 2 or xs.shape[1] != 3:
        raise ValueError(f"X must be an (N, 3) array of states, got shape {xs.shape}")
    bad = ~np.isfinite(xs).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"X must be finite, got {_show(xs[row])} in row {row}")
    u = _check_max_jerk(max_jerk)
    ys = xs / u if u != 1.0 else xs
    with np.errstate(all="ignore"):
        t1, t2, t3 = _arcs_array(ys[:, 0], ys[:, 1], ys[:, 2])
    drop = ARC_DROP_RELATIVE * (t1 + t2 + t3)
    keep1 = (t1 > drop) & (t2 > drop)
    keep3 = (t3 > drop) & (t2 > drop)
    # A dropped middle arc merges its neighbours (solve keeps all of t1 + t2 + t3 then).
    merged = t2 <= drop
    total = np.where(keep1, t1, 0.0) + np.where(t2 > drop, t2, 0.0) + np.where(keep3, t3, 0.0)
    return np.where(merged, t1 + t2 + t3, total)


def _arcs_array(
    p: NDArray[np.float64], v: NDArray[np.float64], a: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``_arcs_scalar`` on arrays (t1, t2, t3 only); the origin gives zeros."""
    f = v + 0.5 * a * np.abs(a)
    r = np.where(f >= 0.0, 1.0, -1.0)
    g = 0.5 * a * a + r * v
    surface = a * a * a / 6.0 - r * g * (r * a + np.sqrt(g))
    s = np.where(surface > p, 1.0, np.where(surface < p, -1.0, r))
    p = s * p
    v = s * v
    a = s * a

    big_f = v - 0.5 * a * a
    big_p = p + a * (a * a * _THIRD - v)
    f2 = big_f * big_f

    hq = _CARDANO_C * f2 * big_f + big_p * big_p
    disc = hq * hq - f2 * f2 * f2 / 729.0
    c = np.cbrt(hq + np.copysign(np.sqrt(disc), hq))
    y_cardano = np.where(c != 0.0, c + f2 / (9.0 * c), 0.0)
    abs_f = -big_f
    cos3 = np.clip(27.0 * hq / (abs_f * f2), -1.0, 1.0)
    y_viete = (2.0 * _THIRD) * abs_f * np.cos(np.arccos(cos3) * _THIRD)
    y = np.where(disc >= 0.0, y_cardano, y_viete)
    m = y - 4.0 * _THIRD * big_f
    mf = m + 2.0 * big_f
    hres = m * (mf * mf + f2) - 2.0 * big_p * big_p
    hder = (3.0 * m + 5.0 * big_f) * (m + big_f)
    newton = (hder > 0.0) & (
        np.abs(hres) * np.abs(6.0 * m + 8.0 * big_f) < NEWTON_SAFETY * hder * hder
    )
    m = np.where(newton, m - hres / hder, m)
    m = np.maximum(m, 0.0)

    k = np.sqrt(2.0 * m)
    mf = m + 2.0 * big_f
    root_h = 4.0 * np.sqrt(mf * mf + f2)
    base = -2.0 * m - 8.0 * big_f
    tk = np.where(big_p <= 0.0, k, -k)
    d_a = base + root_h
    sigma = 0.5 * (tk + np.sqrt(np.maximum(d_a, 0.0)))
    d_b = base - root_h
    sigma_b = 0.5 * (-tk + np.sqrt(np.maximum(d_b, 0.0)))
    use_b = (d_b > -DISCRIMINANT_SLACK * (np.abs(base) + root_h)) & (sigma_b > sigma)
    sigma = np.where(use_b, sigma_b, sigma)

    s2 = sigma * sigma
    gval = (s2 + 4.0 * big_f) * s2 + 4.0 * big_p * sigma - f2
    gder = 4.0 * (sigma * (s2 + 2.0 * big_f) + big_p)
    newton = (gder > 0.0) & (
        np.abs(gval) * (12.0 * s2 + 8.0 * big_f) < NEWTON_SAFETY * gder * gder
    )
    sigma = np.where(newton, sigma - gval / gder, sigma)

    sigma = np.maximum(sigma, 0.0)
    rest = np.maximum(sigma - a, 0.0)
    t1 = np.where(sigma > 0.0, 0.5 * (sigma - big_f / sigma) - a, 0.0)
    t1 = np.minimum(np.maximum(t1, 0.0), rest)
    return t1, sigma, rest - t1
