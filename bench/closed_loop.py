"""Benchmark: the paper's 10 s closed loop (figure 1) per ρ, against real time.

Goal (issue 2): under 20 ms per ρ value for ρ = 0.1, i.e. at least 500x real time.
Run: python bench/closed_loop.py
"""

from __future__ import annotations

import time

from etmav.control.controller import Planner, dual_mode_triple_integrator
from etmav.core.controller_config import PaperConfig
from etmav.hybrid.closed_loop import ClosedLoop, Sinusoid


def main() -> None:
    cfg = PaperConfig()
    graph, trigger = dual_mode_triple_integrator(cfg.controller, cfg.max_jerk)
    print(f"closed loop, horizon {cfg.horizon_s:g} s, x0 = {cfg.x0}")
    for rho in cfg.rhos:
        times = []
        for _ in range(30):
            loop = ClosedLoop(Planner(graph), trigger, Sinusoid(rho, cfg.disturbance_rad_s))
            t0 = time.perf_counter()
            res = loop.run(cfg.x0, cfg.horizon_s)
            times.append(time.perf_counter() - t0)
        best, med = min(times), sorted(times)[len(times) // 2]
        print(
            f"rho = {rho:<5g} {len(res.events):3d} events  median {med * 1e3:6.2f} ms  best "
            f"{best * 1e3:6.2f} ms  = {cfg.horizon_s / med:7.0f}x real time "
            f"({'meets' if med < 0.020 else 'MISSES'} the 20 ms goal)"
        )


if __name__ == "__main__":
    main()
