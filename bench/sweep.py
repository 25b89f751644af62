"""Benchmark: a 10,000-point sweep of the exact closed loop on 2 local worker processes.

Points: the seeded random sample of ``etmav sweep --random 10000 --sample-seed 0 --trigger
event --delta 0.01:0.05 --tau-bar 0.5:2 --rho 0 0.01 0.1 --seeds 0:100000`` (the paper's ε̄, ε
and max jerk; 10 s each; the continuous draws make every point distinct). Goal (issue 10): the
whole sweep, table written, in under 2 minutes on 2 workers (this machine has 2 cores).

Compared against, in the same run: the goal, and the sweep's serial cost, estimated from its
first 300 points run in this process (time per point × points): their ratio is the speed-up of
the workers. The load average before and after tells whether other work shared the cores.

    python bench/sweep.py                                # the goal's sweep
    python bench/sweep.py --trigger event periodic:0.1   # half of the points periodic MPC

Exit status 1 when the goal is missed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from etmav.core.child import exit_on_stop_signals
from etmav.tools.sweep import run_sweep
from etmav.tools.sweep_points import FINISHED, check_controllers
from etmav.tools.sweep_space import Axis, RunSettings, SweepSpace, parse_trigger

GOAL_S = 120.0
SERIAL_SAMPLE = 300


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--points", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--trigger", nargs="+", default=["event"])
    args = parser.parse_args()
    space = SweepSpace(
        triggers=tuple(parse_trigger(t) for t in args.trigger),
        delta=Axis("--delta", span=(0.01, 0.05)),
        tau_bar=Axis("--tau-bar", span=(0.5, 2.0)),
        eps_bar=Axis("--eps-bar", (0.1,)),
        eps_ratio=Axis("--eps-ratio", (0.5,)),
        max_jerk=Axis("--max-jerk", (1.0,)),
        rho=Axis("--rho", (0.0, 0.01, 0.1)),
        seeds=tuple(range(100_000)),
    )
    points = space.sample(args.points, 0, RunSettings(horizon_s=10.0))
    check_controllers(points)
    kinds = Counter(p.trigger for p in points)
    print(f"{len(points)} points ({dict(kinds)}), horizon 10 s, rho in {{0, 0.01, 0.1}}")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        serial = run_sweep(points[:SERIAL_SAMPLE], Path(tmp) / "serial.csv", workers=1)
        per_point = (time.perf_counter() - t0) / serial.ran
        load0 = os.getloadavg()[0]
        out = Path(tmp) / "sweep.csv"
        t0 = time.perf_counter()
        report = run_sweep(points, out, workers=args.workers)
        wall = time.perf_counter() - t0
        size = out.stat().st_size
    load1 = os.getloadavg()[0]
    unfinished = sum(r.outcome.status not in FINISHED for r in report.rows)
    serial_est = per_point * len(points)
    meets = wall < GOAL_S and report.ran == len(points) and unfinished == 0
    print(
        f"sweep on {args.workers} workers: {wall:.1f} s wall ({len(points) / wall:.0f} points/s, "
        f"{len(points) * 10.0 / wall:.0f}x real time), table {size / 1e6:.1f} MB, "
        f"{unfinished} points unfinished"
    )
    print(
        f"serial in this process: {per_point * 1e3:.2f} ms per point over the first "
        f"{SERIAL_SAMPLE} points -> {serial_est:.0f} s for all: the workers are "
        f"{serial_est / wall:.2f}x faster"
    )
    print(f"load average (1 min) {load0:.2f} before, {load1:.2f} after; {os.cpu_count()} CPUs")
    print(f"goal: under {GOAL_S:.0f} s: {'met' if meets else 'MISSED'}")
    return 0 if meets else 1


if __name__ == "__main__":
    sys.exit(main())
