"""Simulation of hybrid systems H = (C, F, D, G) in the semantics of HyEQ (Goebel, Sanfelice, Teel).

One signature convention, used everywhere:

- ``jump_functions(ts, xis) -> (N, m)``: the jump-set functions g_i at N points (ts (N,), xis
  (N, n)). D = {ξ : max_i g_i(ξ) >= 0} and C = {ξ : max_i g_i(ξ) <= 0} (the closure of the
  complement of D), which is the shape of every event-triggered loop: each g_i is one trigger.
- ``jump_map(t, xi) -> xi_plus`` (n,): G, single-valued (a set-valued G picks inside, e.g. with
  a seeded generator).
- flows, one of:
  ``exact_flow(t0, xi0, ts) -> (N, n)``: the closed-form solution of ξ̇ = F(ξ) from (t0, ξ0) at
  the times ts >= t0, used wherever an exact expression exists; or
  ``flow_map(t, xi) -> (n,)``: F, integrated numerically by scipy's ``solve_ivp``.
- optionally, with an exact flow: ``exact_jump_functions(t0, xi0, ts) -> (N, m)``, the g_i along
  the exact flow, equal to ``jump_functions(ts, exact_flow(t0, xi0, ts))``; given where g has a
  closed form along the flow that is cheaper than the flow itself (the event search evaluates g
  far more often than it keeps samples).

Events are located as roots of the jump-set functions, not at step granularity: the flow is
sampled every ``max_step`` seconds, and the first sample where some g_i became positive brackets
a root that Brent's method pins down to ``event_xtol`` (exact flows) or that ``solve_ivp``'s
event location finds (numerical flows). With exact flows, a g_i that rises above zero and falls
back between two samples is found too where its sampled local maximum comes near 0 (a bounded
search for the maximum, then the root before it); the numerical path sees only sign changes at
the integrator's steps, so choose ``max_step`` below the fastest excursion there.

Hybrid time: every sample carries (t, j). Priority: ``jump`` (default; HyEQ rule 1) jumps as soon
as ξ ∈ D; ``flow`` (rule 2) flows while it can and jumps only where the flow would leave C.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, minimize_scalar

JumpFunctions = Callable[[np.ndarray, np.ndarray], np.ndarray]
JumpMap = Callable[[float, np.ndarray], np.ndarray]
ExactFlow = Callable[[float, np.ndarray, np.ndarray], np.ndarray]
ExactJumpFunctions = Callable[[float, np.ndarray, np.ndarray], np.ndarray]
FlowMap = Callable[[float, np.ndarray], np.ndarray]

# Samples per vectorised evaluation of an exact flow.
_CHUNK = 128
# Relative tolerance of Brent's method on event times.
_RTOL = 4 * np.finfo(float).eps

STATUS_HORIZON = "horizon"
STATUS_MAX_JUMPS = "max_jumps"
STATUS_STUCK = "stuck"
STATUS_FAILED = "failed"


@dataclass(frozen=True)
class HybridSystem:
    jump_functions: JumpFunctions
    jump_map: JumpMap
    exact_flow: ExactFlow | None = None
    flow_map: FlowMap | None = None
    exact_jump_functions: ExactJumpFunctions | None = None

    def __post_init__(self) -> None:
        if (self.exact_flow is None) == (self.flow_map is None):
            raise ValueError("give exactly one of exact_flow and flow_map")
        if self.exact_jump_functions is not None and self.exact_flow is None:
            raise ValueError("exact_jump_functions needs an exact_flow")

    def g_along(
        self, t0: float, xi0: np.ndarray, ts: np.ndarray, xis: np.ndarray | None
    ) -> np.ndarray:
        """g at the times ts of the exact flow from (t0, ξ0); ``xis`` = exact_flow(t0, xi0, ts),
        needed only without ``exact_jump_functions``."""
        if self.exact_jump_functions is not None:
            return np.asarray(self.exact_jump_functions(t0, xi0, ts))
        if xis is None:
            raise ValueError("g along the flow needs the flow's samples xis")
        return np.asarray(self.jump_functions(ts, xis))

    def g(self, t: float, xi: np.ndarray) -> np.ndarray:
        return np.asarray(np.asarray(self.jump_functions(np.array([t]), xi[None, :]))[0])


@dataclass(frozen=True)
class Jump:
    """One jump: at hybrid time (t, j) -> (t, j + 1); ``active`` lists the g_i >= 0 (or located)."""

    t: float
    j: int
    active: tuple[int, ...]
    xi_before: np.ndarray = field(repr=False)
    xi_after: np.ndarray = field(repr=False)


@dataclass(frozen=True)
class HybridSolution:
    t: np.ndarray
    j: np.ndarray
    xi: np.ndarray
    jumps: tuple[Jump, ...]
    status: str
    message: str

    @property
    def final(self) -> np.ndarray:
        return np.asarray(self.xi[-1])


def simulate(
    system: HybridSystem,
    xi0: object,
    t_span: tuple[float, float],
    *,
    max_jumps: int = 10_000,
    priority: str = "jump",
    max_step: float = 0.01,
    event_xtol: float = 1e-12,
    rtol: float = 1e-9,
    atol: float = 1e-12,
) -> HybridSolution:
    """Simulate H from ξ0 over t_span = (t0, tf), at most ``max_jumps`` jumps."""
    opts = _Options(max_jumps, priority, max_step, event_xtol, rtol, atol)
    t0, tf = (float(v) for v in t_span)
    if not (np.isfinite(t0) and np.isfinite(tf) and tf >= t0):
        raise ValueError(f"t_span must be finite with tf >= t0, got {t_span!r}")
    xi = np.array(xi0, dtype=float)
    if xi.ndim != 1 or not np.all(np.isfinite(xi)):
        raise ValueError(f"xi0 must be a finite 1-D state, got {np.asarray(xi0).tolist()}")
    rec = _Record(t0, xi)
    t, j = t0, 0
    located: tuple[int, ...] = ()  # jump-set functions whose root the flow just stopped at
    while True:
        g = system.g(t, xi)
        in_c = bool(np.all(g <= 0))
        if (bool(np.any(g >= 0)) or bool(located)) and (
            opts.priority == "jump" or not in_c or bool(located)
        ):
            if j >= opts.max_jumps:
                return rec.finish(STATUS_MAX_JUMPS, f"stopped after {j} jumps at t = {t:.6g}")
            active = located or tuple(int(i) for i in np.flatnonzero(g >= 0))
            xi_plus = np.array(system.jump_map(t, xi), dtype=float)
            if xi_plus.shape != xi.shape or not np.all(np.isfinite(xi_plus)):
                return rec.finish(
                    STATUS_FAILED, f"jump map returned {xi_plus.tolist()} at t = {t:.6g}"
                )
            rec.jumps.append(Jump(t, j, active, xi.copy(), xi_plus.copy()))
            j, xi, located = j + 1, xi_plus, ()
            rec.add(np.array([t]), j, xi[None, :])
            continue
        if t >= tf:
            return rec.finish(STATUS_HORIZON, f"reached t = {tf:.6g} after {j} jumps")
        if not in_c:
            return rec.finish(STATUS_STUCK, f"ξ is in neither C nor D at t = {t:.6g}")
        seg = _flow(system, t, xi, g, tf, opts)
        if seg is None:
            return rec.finish(STATUS_FAILED, f"the flow failed at t = {t:.6g}")
        seg_t, seg_x, located = seg
        if seg_t.size == 0:
            # the flow cannot leave (t, ξ) without leaving C: a root at the start of the interval
            located = located or tuple(int(i) for i in np.flatnonzero(g >= 0))
            located = located or (int(np.argmax(g)),)
            continue
        rec.add(seg_t, j, seg_x)
        t, xi = float(seg_t[-1]), seg_x[-1].copy()


@dataclass(frozen=True)
class _Options:
    max_jumps: int
    priority: str
    max_step: float
    event_xtol: float
    rtol: float
    atol: float

    def __post_init__(self) -> None:
        if self.priority not in ("jump", "flow"):
            raise ValueError(f"priority must be 'jump' or 'flow', got {self.priority!r}")
        if not (self.max_step > 0):
            raise ValueError(f"max_step must be > 0, got {self.max_step!r}")
        if self.max_jumps < 0:
            raise ValueError(f"max_jumps must be >= 0, got {self.max_jumps!r}")


class _Record:
    """The hybrid arc as it is built: pieces of (t, j, ξ) and the jumps."""

    def __init__(self, t0: float, xi0: np.ndarray) -> None:
        self.ts: list[np.ndarray] = [np.array([t0])]
        self.js: list[np.ndarray] = [np.array([0])]
        self.xs: list[np.ndarray] = [xi0[None, :]]
        self.jumps: list[Jump] = []

    def add(self, ts: np.ndarray, j: int, xs: np.ndarray) -> None:
        self.ts.append(ts)
        self.js.append(np.full(ts.size, j))
        self.xs.append(xs)

    def finish(self, status: str, message: str) -> HybridSolution:
        return HybridSolution(
            np.concatenate(self.ts),
            np.concatenate(self.js),
            np.concatenate(self.xs),
            tuple(self.jumps),
            status,
            message,
        )


def _flow(
    system: HybridSystem, t: float, xi: np.ndarray, g: np.ndarray, tf: float, opts: _Options
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]] | None:
    if system.exact_flow is not None:
        return _flow_exact(system, t, xi, g, tf, opts.max_step, opts.event_xtol)
    return _flow_numeric(system, t, xi, tf, opts.max_step, opts.rtol, opts.atol)


def _flow_exact(
    system: HybridSystem,
    t0: float,
    xi0: np.ndarray,
    g0: np.ndarray,
    tf: float,
    max_step: float,
    xtol: float,
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]] | None:
    """Flow from (t0, ξ0), where g = g0, until the first root of a jump-set function or tf."""
    assert system.exact_flow is not None
    flow = system.exact_flow
    g_flow = system.exact_jump_functions

    def g_at(s: float, i: int) -> float:
        ts = np.array([s])
        if g_flow is not None:
            return float(g_flow(t0, xi0, ts)[0, i])
        return float(system.jump_functions(ts, np.asarray(flow(t0, xi0, ts)))[0, i])

    k0 = 0
    out_t: list[np.ndarray] = []
    out_x: list[np.ndarray] = []
    # the last samples before this chunk (at most two), to see local maxima across chunk borders
    back_t: list[float] = [t0]
    back_g: list[np.ndarray] = [g0]
    while True:
        grid = t0 + max_step * np.arange(k0 + 1, k0 + _CHUNK + 1)
        grid = grid[grid < tf]
        grid = np.append(grid, tf) if grid.size < _CHUNK else grid
        # with g along the flow in closed form, the states wait until the event is known
        xis = None if g_flow is not None else np.asarray(flow(t0, xi0, grid))
        gs = system.g_along(t0, xi0, grid, xis)
        all_t = np.concatenate([back_t, grid])
        all_g = np.vstack([np.asarray(back_g), gs])
        nb = len(back_t)
        hit = _first_event(all_t, all_g, nb, g_at, xtol)
        if hit is not None:
            t_event, active = hit
            if t_event <= t0:
                return (np.empty(0), np.empty((0, xi0.size)), active)
            last = np.append(grid[grid < t_event], t_event)
            out_t.append(last)
            out_x.append(np.asarray(flow(t0, xi0, last)))
            return np.concatenate(out_t), np.concatenate(out_x), active
        out_t.append(grid)
        out_x.append(np.asarray(flow(t0, xi0, grid)) if xis is None else xis)
        if grid[-1] >= tf:
            return np.concatenate(out_t), np.concatenate(out_x), ()
        back_t = [float(v) for v in all_t[-2:]]
        back_g = [all_g[-2], all_g[-1]]
        k0 += _CHUNK


def _first_event(
    ts: np.ndarray,
    gs: np.ndarray,
    first_new: int,
    g_at: Callable[[float, int], float],
    xtol: float,
) -> tuple[float, tuple[int, ...]] | None:
    """The earliest root of any g_i in the sampled interval, and which functions have it there.

    Two ways a g_i enters D between samples: a sample where it is positive after one where it is
    not (a bracket for Brent's method), or a sampled local maximum whose parabola through the three
    samples comes within its own curvature of 0: there the maximum is found by a bounded scalar
    search and, if it reaches 0, the root lies before it. ``first_new`` is the index of the first
    sample not examined by a previous call.
    """
    candidates: list[tuple[float, int]] = []
    pos = np.flatnonzero(np.any(gs[first_new:] > 0, axis=1))
    limit = first_new + int(pos[0]) if pos.size else gs.shape[0] - 1
    if pos.size:
        k = limit
        for i in np.flatnonzero(gs[k] > 0):
            lo, hi = float(ts[k - 1]), float(ts[k])
            if gs[k - 1, i] > 0:
                candidates.append((lo, int(i)))  # positive already at the start: jump now
            else:
                root = brentq(lambda s, i=i: g_at(s, i), lo, hi, xtol=xtol, rtol=_RTOL)
                candidates.append((float(root), int(i)))
    # sampled local maxima strictly before the first positive sample
    k_lo = max(1, first_new - 1)
    k_hi = min(limit, gs.shape[0] - 1)
    if k_hi > k_lo:
        a, b, c = gs[k_lo - 1 : k_hi - 1], gs[k_lo:k_hi], gs[k_lo + 1 : k_hi + 1]
        curv = a - 2 * b + c
        with np.errstate(divide="ignore", invalid="ignore"):
            vertex = b - (c - a) ** 2 / (8 * curv)
        # a parabola that stays more than its own curvature below 0 has no excursion into D
        near = (b > a) & (b >= c) & (b <= 0) & (curv < 0) & (vertex >= curv)
        for kk, i in zip(*np.nonzero(near), strict=True):
            k = k_lo + int(kk)
            lo, hi = float(ts[k - 1]), float(ts[k + 1])
            best = minimize_scalar(
                lambda s, i=i: -g_at(s, i),
                bounds=(lo, hi),
                method="bounded",
                options={"xatol": xtol},
            )
            if -best.fun >= 0:
                if g_at(lo, i) >= 0:
                    candidates.append((lo, int(i)))
                else:
                    root = brentq(
                        lambda s, i=i: g_at(s, i), lo, float(best.x), xtol=xtol, rtol=_RTOL
                    )
                    candidates.append((float(root), int(i)))
                break
    if not candidates:
        return None
    t_first = min(t for t, _ in candidates)
    active = tuple(sorted({i for t, i in candidates if t - t_first <= xtol}))
    return t_first, active


def _flow_numeric(
    system: HybridSystem,
    t0: float,
    xi0: np.ndarray,
    tf: float,
    max_step: float,
    rtol: float,
    atol: float,
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]] | None:
    assert system.flow_map is not None
    m = system.g(t0, xi0).size
    events = []
    for i in range(m):

        def ev(t: float, y: np.ndarray, i: int = i) -> float:
            return float(system.jump_functions(np.array([t]), y[None, :])[0, i])

        ev.terminal = True  # type: ignore[attr-defined]
        ev.direction = 1.0  # type: ignore[attr-defined]
        events.append(ev)
    sol = solve_ivp(
        system.flow_map,
        (t0, tf),
        xi0,
        method="DOP853",
        events=events,
        max_step=max_step,
        rtol=rtol,
        atol=atol,
        dense_output=True,
    )
    if sol.status < 0:
        return None
    t_end = float(sol.t[-1])
    grid = t0 + max_step * np.arange(1, int(np.floor((t_end - t0) / max_step)) + 1)
    grid = grid[grid < t_end]
    samples = np.concatenate([grid, [t_end]])
    xis = sol.sol(samples).T
    xis[-1] = sol.y[:, -1]
    located: tuple[int, ...] = ()
    if sol.status == 1:
        located = tuple(i for i, te in enumerate(sol.t_events) if te.size)
        if t_end <= t0:
            return (np.empty(0), np.empty((0, xi0.size)), located)
    return samples, xis, located
