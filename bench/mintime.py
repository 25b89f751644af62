"""Benchmark etmav.control.mintime against Ruckig on the same seeded random states.

    python bench/mintime.py [--states 100000] [--solve-states 20000] [--repeat 5]

Ruckig solves the same problem with velocity/acceleration limits of 1e6 (so only the jerk limit
acts). One Ruckig call = set the current state, calculate, read the duration; inputs are Python
floats for both sides. Ruckig and etmav run back to back in ``--repeat`` rounds (the machine may
be shared): times are the best round, ratios the median over rounds.
Targets from the brief: ``solve`` within 3x of Ruckig's per-call time, ``durations`` at least 5x
Ruckig's per-call throughput. Exits with status 1 if the results disagree (max relative
difference above 1e-6); speed is reported, not enforced (it depends on the machine).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import ruckig

from etmav.control.mintime import solve
from etmav.control.mintime_durations import durations

RUCKIG_LIMIT = 1e6
AGREEMENT = 1e-6
SOLVE_TARGET = 3.0  # solve may take at most this many times Ruckig's time per call
DURATIONS_TARGET = 5.0  # durations must be at least this many times faster per state
BLOCK = 2000  # states per timed block


def paired_times(
    first: Callable[[Any], object],
    second: Callable[[Any], object],
    first_blocks: list[Any],
    second_blocks: list[Any],
    repeat: int,
) -> tuple[float, float, float]:
    """Time ``first(first_blocks[b])`` and ``second(second_blocks[b])`` back to back for every
    block b, ``repeat`` times over. Returns the best total time (s) of each over all blocks and
    the median over blocks and rounds of time(second) / time(first): paired short runs keep the
    ratio honest when the machine's load drifts or spikes."""
    best_first = [float("inf")] * len(first_blocks)
    best_second = [float("inf")] * len(first_blocks)
    ratios = []
    for _ in range(repeat):
        for b, (one, two) in enumerate(zip(first_blocks, second_blocks, strict=True)):
            start = time.perf_counter()
            first(one)
            middle = time.perf_counter()
            second(two)
            end = time.perf_counter()
            best_first[b] = min(best_first[b], middle - start)
            best_second[b] = min(best_second[b], end - middle)
            ratios.append((end - middle) / (middle - start))
    return sum(best_first), sum(best_second), statistics.median(ratios)


def blocks(items: Any, size: int) -> list[Any]:
    return [items[i : i + size] for i in range(0, len(items), size)]


def ruckig_durations(states: list[list[float]], max_jerk: float) -> list[float]:
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    trajectory = ruckig.Trajectory(1)
    inp.target_position = [0.0]
    inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    inp.max_velocity = [RUCKIG_LIMIT]
    inp.max_acceleration = [RUCKIG_LIMIT]
    inp.max_jerk = [max_jerk]
    out = []
    for p, v, a in states:
        inp.current_position = [p]
        inp.current_velocity = [v]
        inp.current_acceleration = [a]
        otg.calculate(inp, trajectory)
        out.append(trajectory.duration)
    return out


def max_relative_difference(ours: np.ndarray, reference: np.ndarray) -> float:
    return float(np.max(np.abs(ours - reference) / reference))


def verdict(ok: bool) -> str:
    return "target met" if ok else "TARGET MISSED"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=100_000)
    parser.add_argument("--solve-states", type=int, default=20_000)
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--scale", type=float, default=1.0, help="states uniform in ±scale")
    parser.add_argument("--max-jerk", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=2023)
    args = parser.parse_args(argv)

    rng = np.random.default_rng(args.seed)
    states = rng.uniform(-args.scale, args.scale, size=(args.states, 3))
    as_lists = states.tolist()
    few = as_lists[: args.solve_states]
    u = args.max_jerk
    print(
        f"{args.states} states uniform in ±{args.scale:g}, max_jerk {u:g}, seed {args.seed}, "
        f"best of {args.repeat} runs; Ruckig {ruckig.__version__} with limits {RUCKIG_LIMIT:g}"
    )

    # Agreement first (also warms up both sides).
    reference = np.array(ruckig_durations(as_lists, u))
    vectorised = durations(states, u)
    per_call = np.array([solve(x, u).duration for x in few])
    diff_durations = max_relative_difference(vectorised, reference)
    diff_solve = max_relative_difference(per_call, reference[: len(few)])
    print(f"agreement: durations vs Ruckig, max relative difference {diff_durations:.2e}")
    print(f"agreement: solve     vs Ruckig, max relative difference {diff_solve:.2e}")

    n, k = len(as_lists), len(few)
    # durations: one call on all n states per round, against n Ruckig calls.
    t_ruckig_all, t_durations, ratio_durations = paired_times(
        lambda block: ruckig_durations(block, u),
        lambda block: durations(block, u),
        [as_lists],
        [states],
        args.repeat,
    )
    # solve: one call per state, in blocks of BLOCK states paired with Ruckig on the same block.
    t_ruckig, t_solve, ratio_solve = paired_times(
        lambda block: ruckig_durations(block, u),
        lambda block: [solve(x, u) for x in block],
        blocks(few, BLOCK),
        blocks(few, BLOCK),
        args.repeat,
    )
    _, t_solve_rows, ratio_rows = paired_times(
        lambda block: ruckig_durations(block, u),
        lambda block: [solve(x, u) for x in block],
        blocks(few, BLOCK),
        blocks(list(states[:k]), BLOCK),
        args.repeat,
    )

    us = 1e6
    print(f"Ruckig per call ({n} states):       {t_ruckig_all / n * us:7.3f} us")
    print(f"durations per state ({n} states):   {t_durations / n * us:7.3f} us")
    throughput = 1.0 / ratio_durations
    print(
        f"durations throughput: {throughput:.1f}x Ruckig per-call "
        f"(target >= {DURATIONS_TARGET:g}x: {verdict(throughput >= DURATIONS_TARGET)})"
    )
    print(f"Ruckig per call ({k} states):        {t_ruckig / k * us:7.3f} us")
    print(f"solve per call, list input:         {t_solve / k * us:7.3f} us")
    print(f"solve per call, ndarray row input:  {t_solve_rows / k * us:7.3f} us")
    print(
        f"solve per call: {ratio_solve:.2f}x Ruckig's time "
        f"(target <= {SOLVE_TARGET:g}x: {verdict(ratio_solve <= SOLVE_TARGET)}); "
        f"ndarray rows: {ratio_rows:.2f}x"
    )
    print("(times: best of the paired rounds; ratios: median over the rounds)")
    agree = max(diff_durations, diff_solve) <= AGREEMENT
    print(f"agreement within {AGREEMENT:g}: {'yes' if agree else 'NO'}")
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
