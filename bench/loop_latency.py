"""Telemetry-in to setpoint-out latency of the companion daemon, against the in-repo simulator,
for this tree and, in the same run, for a baseline revision of the daemon.

    python bench/loop_latency.py [--duration 20] [--rounds 3] [--baseline REV] [--json FILE]
                                 [--no-pin] [--no-rt]

Each round flies the docking scenario's first vehicle for DURATION simulated seconds twice, once
with the baseline's daemon (checked out from git into a temporary worktree; default: the last
revision before the daemon was split into parts, b31950f) and once with this tree's, always
against this tree's simulator; the order alternates between rounds, so that a busy host spoils
both alike. The figure is the daemon's own measurement: for every setpoint sent in answer to a
telemetry sample, the real time from the kernel's arrival stamp of that datagram (SO_TIMESTAMPNS
on Linux: time queued in the socket and waking the daemon counts) to the return of the setpoint's
sendto. Printed: p50, p99 and max per run, the median over the rounds of each, the ratio of
this tree's p99 to the baseline's, and, round by round, the same ratio: its median with a 95 %
bootstrap interval and a sign test, since the host's speed drifts between rounds by 10-20 %.

By default the simulator and the daemon run on separate CPUs and the daemon at SCHED_FIFO
priority 10 when the machine allows it, as a companion computer would reserve a core for its
control loop. The requirement is p99 <= 1 ms; the ratio shows whether a change made it worse.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.stats import binomtest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from etmav.core.child import exit_on_stop_signals  # noqa: E402
from etmav.core.files import write_text_atomic  # noqa: E402
from etmav.core.ports import reserve_offset  # noqa: E402
from etmav.core.scenario import load_scenario  # noqa: E402
from etmav.tools.sitl_run import sim_config  # noqa: E402

#: The last revision with the daemon in one module (before "One room per job").
BASELINE = "b31950f"


def _rt_allowed() -> bool:
    """Whether this machine lets a process take SCHED_FIFO (tried on a throw-away child)."""
    probe = subprocess.run(
        [
            sys.executable,
            "-c",
            "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))",
        ],
        check=False,
        capture_output=True,
    )
    return probe.returncode == 0


def _daemon_cmd(
    tree: Path, port: int, out: Path, args: argparse.Namespace, extra: list[str]
) -> list[str]:
    module = "etmav" if (tree / "etmav" / "__main__.py").exists() else "etmav.cli"
    cmd = [sys.executable, "-m", module, "fly", "--connect", f"udpin:127.0.0.1:{port}"]
    cmd += ["--config", str(tree / "configs" / "docking.yaml"), "--out", str(out)]
    cmd += ["--speed", str(args.speed), "--duration", str(args.duration), *extra]
    return cmd


def fly_once(tree: Path, args: argparse.Namespace, pin: bool, rt: bool) -> dict[str, Any]:
    """One flight with the daemon of ``tree``; its latency figures (ms)."""
    scenario = load_scenario(REPO / "configs" / "docking.yaml")
    one = type(scenario)(**{**scenario.__dict__, "vehicles": scenario.vehicles[:1]})
    cpus = sorted(os.sched_getaffinity(0))
    extra = (["--cpu", str(cpus[-1])] if pin else []) + (
        ["--realtime-priority", "10"] if rt else []
    )
    extra += ["--vehicle", one.vehicles[0].name, "--seed", str(one.seed)]
    env = dict(os.environ, PYTHONPATH=str(tree))
    with tempfile.TemporaryDirectory() as tmp, reserve_offset(1) as ports:
        out = Path(tmp)
        (out / "sim.yaml").write_text(
            yaml.safe_dump(sim_config(one, speed=args.speed, ideal_rates=False))
        )
        port = 14540 + ports.offset
        daemon = subprocess.Popen(_daemon_cmd(tree, port, out, args, extra), cwd=tree, env=env)
        sim_cmd = [sys.executable, "-m", "sim", "--config", str(out / "sim.yaml"), "--no-gcs"]
        sim_cmd += ["--port-offset", str(ports.offset), "--log-level", "WARNING"]
        # the daemon binds first: the simulator's first telemetry must find its socket
        _wait_bound(port)
        sim = subprocess.Popen(sim_cmd, cwd=REPO)
        if pin:
            os.sched_setaffinity(sim.pid, {cpus[0]})
        try:
            code = daemon.wait(60 + (args.duration + 10) / args.speed)
        finally:
            sim.terminate()
            sim.wait(10)
        raw = np.loadtxt(out / f"{one.vehicles[0].name}_latency.csv", skiprows=1, ndmin=1) * 1e3
    return {
        "exit_code": code,
        "samples": int(raw.size),
        "p50_ms": float(np.percentile(raw, 50)),
        "p99_ms": float(np.percentile(raw, 99)),
        "max_ms": float(raw.max()),
    }


def _wait_bound(port: int, timeout_s: float = 60.0) -> None:
    """Until something holds UDP ``port`` on 127.0.0.1 (read from /proc: no probe socket)."""
    import time  # noqa: PLC0415 - the bench's own wait

    hexport = f"{port:04X}"
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        with open("/proc/net/udp") as f:
            if any(line.split()[1].endswith(f":{hexport}") for line in f.readlines()[1:]):
                return
        time.sleep(0.02)
    raise RuntimeError(f"the daemon did not bind UDP port {port} within {timeout_s} s")


def _median_interval(ratios: list[float], resamples: int = 10000) -> tuple[float, float, float]:
    """The median of the per-round ratios and its 95 % bootstrap interval (percentile method;
    a fixed seed, so a run's figures can be printed again from its JSON)."""
    if not ratios:
        return math.nan, math.nan, math.nan
    x = np.asarray(ratios)
    rng = np.random.default_rng(0)
    medians = np.median(rng.choice(x, size=(resamples, x.size), replace=True), axis=1)
    low, high = np.percentile(medians, [2.5, 97.5])
    return float(low), float(np.median(x)), float(high)


def _baseline_tree(rev: str, where: Path) -> Path:
    tree = where / "baseline"
    subprocess.run(
        ["git", "-C", str(REPO), "worktree", "add", "--detach", str(tree), rev],
        check=True,
        capture_output=True,
    )
    return tree


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of flight")
    ap.add_argument("--speed", type=float, default=1.0, help="simulator speed factor")
    ap.add_argument("--rounds", type=int, default=3, help="baseline/current pairs")
    ap.add_argument("--baseline", default=BASELINE, help=f"git revision (default {BASELINE})")
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--no-rt", action="store_true", help="no real-time priority for the daemon")
    ap.add_argument("--no-pin", action="store_true", help="no separate CPUs for sim and daemon")
    args = ap.parse_args()
    pin = not args.no_pin and len(os.sched_getaffinity(0)) >= 2
    rt = not args.no_rt and _rt_allowed()
    runs: dict[str, list[dict[str, Any]]] = {"baseline": [], "current": []}
    with tempfile.TemporaryDirectory() as tmp:
        base = _baseline_tree(args.baseline, Path(tmp))
        try:
            for r in range(args.rounds):
                order = [("baseline", base), ("current", REPO)]
                for label, tree in order if r % 2 == 0 else order[::-1]:
                    res = fly_once(tree, args, pin, rt)
                    runs[label].append(res)
                    print(
                        f"round {r + 1} {label:8s} "
                        + "  ".join(
                            f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                            for k, v in res.items()
                        ),
                        flush=True,
                    )
        finally:
            subprocess.run(
                ["git", "-C", str(REPO), "worktree", "remove", "--force", str(base)], check=False
            )
    summary = {
        label: {k: statistics.median(x[k] for x in rs) for k in ("p50_ms", "p99_ms", "max_ms")}
        for label, rs in runs.items()
    }
    ratio = summary["current"]["p99_ms"] / summary["baseline"]["p99_ms"]
    where = ("pinned" if pin else "unpinned") + (", SCHED_FIFO" if rt else "")
    print(f"medians over {args.rounds} rounds ({where}, {args.duration:g} s each, ", end="")
    print(f"baseline {args.baseline}):")
    for label, m in summary.items():
        figures = "  ".join(f"{k[:-3]} {m[k]:.3f} ms" for k in ("p50_ms", "p99_ms", "max_ms"))
        print(f"  {label:8s} {figures}")
    print(f"  p99 current / baseline = {ratio:.2f}")
    pairs = zip(runs["baseline"], runs["current"], strict=True)
    paired = [c["p99_ms"] / b["p99_ms"] for b, c in pairs]
    shown = " ".join(f"{r:.2f}" for r in paired)
    faster = sum(r < 1.0 for r in paired)
    print(f"  per round: {shown} (current faster in {faster} of {len(paired)}: the spread")
    print("  between rounds is the host's; judge the median's distance from 1 by it)")
    low, mid, high = _median_interval(paired)
    sign_p = binomtest(faster, len(paired)).pvalue if paired else math.nan
    print(f"  median per-round ratio {mid:.2f}, 95 % bootstrap interval [{low:.2f}, {high:.2f}];")
    print(f"  sign test (no difference: faster in half the rounds) p = {sign_p:.2f}")
    ok = all(x["exit_code"] == 0 for rs in runs.values() for x in rs)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(
            args.json,
            json.dumps(
                {
                    "runs": runs,
                    "medians": summary,
                    "p99_ratio": ratio,
                    "round_ratios": paired,
                    "round_ratio_median_interval": [low, mid, high],
                    "sign_test_p": sign_p,
                },
                indent=1,
            )
            + "\n",
        )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
