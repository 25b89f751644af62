"""Minimum times of many states at once: :func:`durations` runs the closed form of
:func:`etmav.control.mintime.solve` (the derivation is there) on numpy arrays, durations only,
for sweeps and benchmarks over hundreds of thousands of states.

Pure mathematics: no I/O, no clock.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from etmav.control.mintime import (
    _SIZE_HIGH,
    _SIZE_LOW,
    DISCRIMINANT_SLACK,
    NEWTON_SAFETY,
    VIOLATION_TOLERANCE,
    _check_max_jerk,
    _show,
)

__all__ = ["durations"]


def durations(X: ArrayLike, max_jerk: float = 1.0) -> NDArray[np.float64]:
    """Minimum times to the origin for the states in the rows of ``X`` (shape (N, 3)).

    Vectorised twin of ``solve(x, max_jerk).duration``: the same formulas on numpy arrays, equal
    to it up to rounding (numpy's cbrt and arccos may differ from math's in the last bit).
    """
    xs = np.asarray(X, dtype=float)
    if xs.ndim != 2 or xs.shape[1] != 3:
        raise ValueError(f"X must be an (N, 3) array of states, got shape {xs.shape}")
    bad = ~np.isfinite(xs).all(axis=1)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise ValueError(f"X must be finite, got {_show(xs[row])} in row {row}")
    u = _check_max_jerk(max_jerk)
    with np.errstate(all="ignore"):
        ys = (xs / u if u != 1.0 else xs).T
        if not np.isfinite(ys).all():
            row = int(np.flatnonzero(~np.isfinite(ys).all(axis=0))[0])
            raise ValueError(
                f"X / max_jerk must be finite, got {_show(xs[row])} in row {row}, "
                f"max_jerk = {max_jerk!r}"
            )
        out = np.empty(len(xs))
        for i in range(0, len(xs), _CHUNK):
            out[i : i + _CHUNK] = _durations_chunk(
                ys[0, i : i + _CHUNK], ys[1, i : i + _CHUNK], ys[2, i : i + _CHUNK]
            )
    return out


# Rows per block in durations: the temporaries of one block stay in the CPU cache (2-3x faster
# than whole-array passes for large N).
_CHUNK = 2048

_F64 = NDArray[np.float64]


def _durations_chunk(p: _F64, v: _F64, a: _F64) -> _F64:
    """The computation of ``solve`` on arrays, durations only; the origin gives 0."""
    aa = a * a
    size = aa * aa * aa + v * v * np.abs(v) + p * p
    odd = None
    if not (size.min() > _SIZE_LOW and size.max() < _SIZE_HIGH):
        odd = np.flatnonzero(~((size > _SIZE_LOW) & (size < _SIZE_HIGH)))
        odd = odd[(p[odd] != 0.0) | (v[odd] != 0.0) | (a[odd] != 0.0)]
        tau = np.maximum(
            np.abs(a[odd]), np.maximum(np.sqrt(np.abs(v[odd])), np.cbrt(np.abs(p[odd])))
        )
        k = np.frexp(tau)[1]
        p = p.copy()
        v = v.copy()
        a = a.copy()
        p[odd] = np.ldexp(p[odd], -3 * k)
        v[odd] = np.ldexp(v[odd], -2 * k)
        a[odd] = np.ldexp(a[odd], -k)
        aa = a * a
        scale = np.ldexp(1.0, k)
    r = np.where(v + 0.5 * a * np.abs(a) >= 0.0, 1.0, -1.0)
    g = 0.5 * aa + r * v
    # (the same bits as solve's two branches)
    gap = aa * a * (1.0 / 6.0) - g * (a + r * np.sqrt(g)) - p
    s = np.sign(gap)
    on_surface = np.flatnonzero(s == 0.0)
    if on_surface.size:
        s[on_surface] = r[on_surface]
    total, bad = _profile_array(s * p, s * v, s * a)
    retry = np.flatnonzero(bad > VIOLATION_TOLERANCE)
    if retry.size:
        sr = -s[retry]
        other_total, other = _profile_array(sr * p[retry], sr * v[retry], sr * a[retry])
        better = other < bad[retry]
        total[retry[better]] = other_total[better]
    if odd is not None:
        total[odd] *= scale
    return total


def _profile_array(p: _F64, v: _F64, a: _F64) -> tuple[_F64, _F64]:  # noqa: PLR0915
    """``_profile`` on arrays: the duration t1 + t2 + t3 and the violation.

    Written out: the scalar kernel's steps in the same order on whole arrays, so that the two
    can be compared line by line."""
    big_f = v - 0.5 * a * a
    big_p = p + a * (a * a * (1.0 / 3.0) - v)
    f2 = big_f * big_f

    p2 = big_p * big_p
    hq = (26.0 / 27.0) * f2 * big_f + p2
    disc = hq * hq - f2 * f2 * f2 * (1.0 / 729.0)
    c = np.cbrt(hq + np.copysign(np.sqrt(disc), hq))
    c2 = f2 / (9.0 * c)
    m = c + c2 - (4.0 / 3.0) * big_f  # nan where c = 0 or disc < 0, fixed below
    small = np.flatnonzero(m < np.abs(big_f))
    if small.size:
        re = 0.5 * m[small] + 2.0 * big_f[small]
        dc = c[small] - c2[small]
        m[small] = 2.0 * p2[small] / (re * re + 0.75 * dc * dc)
    zero = np.flatnonzero(c == 0.0)
    if zero.size:
        m[zero] = -(4.0 / 3.0) * big_f[zero]
    viete = np.flatnonzero(disc < 0.0)
    if viete.size:
        fv = big_f[viete]
        cos3 = np.clip(-27.0 * hq[viete] / (fv * f2[viete]), -1.0, 1.0)
        m[viete] = -(2.0 / 3.0) * fv * (np.cos(np.arccos(cos3) * (1.0 / 3.0)) + 2.0)

    k = np.sqrt(2.0 * m)
    root_h = 8.0 * np.abs(big_p) / k
    flat = np.flatnonzero(k == 0.0)
    if flat.size:
        mf = m[flat] + 2.0 * big_f[flat]
        root_h[flat] = 4.0 * np.sqrt(mf * mf + f2[flat])
    base = -2.0 * m - 8.0 * big_f
    tk = np.where(big_p <= 0.0, k, -k)
    d = base + root_h
    sigma = 0.5 * (tk + np.sqrt(np.maximum(d, 0.0)))
    d_b = base - root_h
    near = np.flatnonzero((big_f < 0.0) & (d_b > -DISCRIMINANT_SLACK * (np.abs(base) + root_h)))
    if near.size:
        sigma_b = 0.5 * (np.sqrt(np.maximum(d_b[near], 0.0)) - tk[near])
        use_b = sigma_b > sigma[near]
        rows = near[use_b]
        sigma[rows] = sigma_b[use_b]
        d[rows] = d_b[rows]

    polish = np.flatnonzero((2.0 * sigma < k) | (8.0 * d < root_h))
    if polish.size:
        sp = sigma[polish]
        fp = big_f[polish]
        pp = big_p[polish]
        s2 = sp * sp
        gval = (s2 + 4.0 * fp) * s2 + 4.0 * pp * sp - f2[polish]
        gder = 4.0 * (sp * (s2 + 2.0 * fp) + pp)
        newton = (gder > 0.0) & (
            np.abs(gval) * (12.0 * s2 + 8.0 * fp) < NEWTON_SAFETY * gder * gder
        )
        sigma[polish] = np.where(newton, sp - gval / gder, sp)
    sigma = np.maximum(sigma, 0.0)

    rest = sigma - a
    total = sigma + rest
    t1 = np.where(sigma > 0.0, 0.5 * (sigma - big_f / sigma) - a, 0.0)
    bad = np.maximum(np.maximum(-t1, t1 - rest), 0.0) / total
    bad[rest <= 0.0] = np.inf
    return np.where(rest > 0.0, total, sigma), bad
