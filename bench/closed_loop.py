"""Benchmark: the paper's 10 s closed loop (figure 1), exact flows against scipy's solve_ivp.

For each ρ of figure 1, in one run:

- the exact loop (closed-form flows, event times by Brent's method): median of 30 runs. Goal
  (issue 2): under 20 ms per run, i.e. at least 500x real time.
- the same loop, H = (C, F, D, G) unchanged, with its flow integrated numerically the HyEQ way:
  ``solve_ivp`` (DOP853, rtol 1e-9, atol 1e-12) with a terminal event per jump-set function,
  direction +1 (``ClosedLoop(..., exact=False)``), at the same max_step = 0.01 s, so that both
  sample the solution on the same grid and see sign changes of g at the same resolution: median
  of 3 runs. Goal (issue 10): the exact loop at least 50x faster, with the same events (reason
  and modes) to 1e-6 s.
- for reference, solve_ivp with unrestricted steps (its default max_step; the solution is then
  sampled only at its steps): the fastest setting tried that still gives the events to 1e-6 s
  (with rtol 1e-7 or looser the events of ρ = 0.1 move by 2e-5 s and more).

Exit status 1 when a goal is missed. Run: python bench/closed_loop.py
"""

from __future__ import annotations

import statistics
import sys
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from etmav.control.controller import Event, Planner, dual_mode_triple_integrator
from etmav.core.controller_config import PaperConfig
from etmav.hybrid.closed_loop import ClosedLoop, ClosedLoopResult, Sinusoid

MAX_STEP_S = 0.01
EVENT_TOL_S = 1e-6
REALTIME_GOAL_S = 0.020
RATIO_GOAL = 50.0


def timed(run: Callable[[], ClosedLoopResult], repeats: int) -> tuple[float, ClosedLoopResult]:
    """Median wall time of ``repeats`` runs and the last result."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = run()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), res


def event_difference(a: list[Event], b: list[Event]) -> float:
    """max |t_a − t_b| over events matched in order; inf if reasons or modes differ."""
    same = len(a) == len(b) and all(
        (x.reason, x.mode_before, x.mode_after) == (y.reason, y.mode_before, y.mode_after)
        for x, y in zip(a, b, strict=True)
    )
    return max((abs(x.t - y.t) for x, y in zip(a, b, strict=True)), default=0.0) if same else np.inf


def main() -> int:
    cfg = PaperConfig()
    graph, trigger = dual_mode_triple_integrator(cfg.controller, cfg.max_jerk)
    print(f"closed loop of figure 1, horizon {cfg.horizon_s:g} s, x0 = {cfg.x0}")

    def run(rho: float, exact: bool, max_step: float) -> ClosedLoopResult:
        d = Sinusoid(rho, cfg.disturbance_rad_s)
        loop = ClosedLoop(Planner(graph), trigger, d, exact=exact)
        return loop.run(cfg.x0, cfg.horizon_s, max_step=max_step)

    ok = True
    for rho in cfg.rhos:
        t_exact, exact = timed(partial(run, rho, True, MAX_STEP_S), 30)
        t_num, num = timed(partial(run, rho, False, MAX_STEP_S), 3)
        t_free, free = timed(partial(run, rho, False, cfg.horizon_s), 3)
        d_num = event_difference(exact.events, num.events)
        d_free = event_difference(exact.events, free.events)
        ratio = t_num / t_exact
        meets = t_exact < REALTIME_GOAL_S and ratio >= RATIO_GOAL and d_num <= EVENT_TOL_S
        ok = ok and meets
        verdict = "met" if meets else "MISSED"
        print(f"rho = {rho:<5g} {len(exact.events):3d} events")
        print(
            f"  exact                       {t_exact * 1e3:7.2f} ms median "
            f"({cfg.horizon_s / t_exact:.0f}x real time)"
        )
        print(
            f"  solve_ivp, max_step {MAX_STEP_S:g} s  {t_num * 1e3:7.1f} ms median: exact "
            f"{ratio:5.1f}x faster; events differ by <= {d_num:.2g} s"
        )
        print(
            f"  solve_ivp, free steps       {t_free * 1e3:7.1f} ms median: exact "
            f"{t_free / t_exact:5.1f}x faster; events differ by <= {d_free:.2g} s"
        )
        print(
            f"  goals (< {REALTIME_GOAL_S * 1e3:g} ms; >= {RATIO_GOAL:g}x at the same "
            f"max_step, events to {EVENT_TOL_S:g} s): {verdict}"
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
