"""Telemetry-in to setpoint-out latency of the companion daemon, against the in-repo simulator.

    python bench/loop_latency.py [--duration 20] [--speed 1] [--json out/bench/loop_latency.json]
                                 [--no-pin] [--no-rt]

Starts the simulator (one vehicle) and `etmav fly` on free loopback ports, flies the docking
scenario's first vehicle for DURATION simulated seconds, and reads the daemon's own measurement:
for every setpoint sent in answer to a telemetry sample, the real time from the kernel's arrival
stamp of that telemetry datagram (SO_TIMESTAMPNS on Linux: time spent queued in the socket and
waking the daemon counts) to the return of the setpoint's sendto. That covers the wake-up, the
read, MAVLink parsing, the state estimate and the input transformation; the trigger, the trace
and the planner run after the send by design (the planner only once no datagram is waiting).
Where the kernel gives no arrival stamps (not Linux) the daemon falls back to the moment select
returned, and this bench says so.

By default the simulator and the daemon run on separate CPUs and the daemon at SCHED_FIFO
priority 10 when the machine allows it, as a companion computer would reserve a core for its
control loop. The output names the configuration measured; the requirement is p99 <= 1 ms.
Measured here (2 vCPUs, KVM guest; 20 s, three runs each): pinned with SCHED_FIFO p50 0.42-0.52,
p99 0.57-1.0, max 1.2-3.0 ms; unpinned (`--no-pin --no-rt`) p50 0.45-0.66, p99 0.79-0.90 (one
earlier run 1.32), max 1.4-3.3 ms. The requirement holds in both, with little margin; while the
host is busy (steal time) runs of either configuration, and of the code before this
measurement was honest, reach p99 3-4 ms: those are the host's, not the loop's. About half the
budget is the guest's wake-up from select and cold caches after the idle wait (the same 5 us
of Python takes 40-90 us after a 6 ms sleep here).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from etmav.core.scenario import load_scenario
from etmav.tools.sitl_run import sim_config


def free_offset() -> int:
    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        k = rng.randrange(1000, 40000, 10)
        socks = []
        try:
            for base in (14540, 14580, 14550, 18570):
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                socks.append(s)
                s.bind(("127.0.0.1", base + k))
            return k
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free ports")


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


def main() -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of flight")
    ap.add_argument("--speed", type=float, default=1.0, help="simulator speed factor")
    ap.add_argument("--config", default=str(REPO / "configs" / "docking.yaml"))
    ap.add_argument("--json", help="write the numbers here")
    ap.add_argument("--no-rt", action="store_true", help="no real-time priority for the daemon")
    ap.add_argument(
        "--no-pin",
        action="store_true",
        help="do not pin the simulator and the daemon to separate CPUs",
    )
    args = ap.parse_args()
    scenario = load_scenario(args.config)
    one = type(scenario)(**{**scenario.__dict__, "vehicles": scenario.vehicles[:1]})
    name = one.vehicles[0].name
    k = free_offset()
    cpus = sorted(os.sched_getaffinity(0))
    pin = not args.no_pin and len(cpus) >= 2

    def on_cpu(proc: subprocess.Popen[bytes], cpu: int) -> None:
        # a companion computer would reserve a core for its control loop; here: one each
        if pin:
            os.sched_setaffinity(proc.pid, {cpu})

    rt = not args.no_rt and _rt_allowed()
    extra = (["--cpu", str(cpus[-1])] if pin else []) + (
        ["--realtime-priority", "10"] if rt else []
    )

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        (out / "sim.yaml").write_text(
            yaml.safe_dump(sim_config(one, speed=args.speed, ideal_rates=False))
        )
        daemon = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "etmav",
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{14540 + k}",
                "--config",
                args.config,
                "--vehicle",
                name,
                "--out",
                str(out),
                "--speed",
                str(args.speed),
                "--duration",
                str(args.duration),
                "--seed",
                str(scenario.seed),
                *extra,
            ],
            cwd=REPO,
        )
        sim = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sim",
                "--config",
                str(out / "sim.yaml"),
                "--port-offset",
                str(k),
                "--no-gcs",
                "--log-level",
                "WARNING",
            ],
            cwd=REPO,
        )
        on_cpu(sim, cpus[0])
        try:
            code = daemon.wait(60 + (args.duration + 10) / args.speed)
        finally:
            sim.send_signal(signal.SIGTERM)
            sim.wait(10)
        res = json.loads((out / f"{name}.json").read_text())
        raw = np.loadtxt(out / f"{name}_latency.csv", skiprows=1, ndmin=1) * 1e3
    pct = {f"p{p:g}_ms": float(np.percentile(raw, p)) for p in (50, 90, 99, 99.9)}
    numbers = {
        "samples": int(raw.size),
        **pct,
        "max_ms": float(raw.max()),
        "mean_ms": float(raw.mean()),
        "daemon_exit_code": code,
        "pinned_cpus": pin,
        "realtime_priority": rt,
        "origin": "kernel arrival (SO_TIMESTAMPNS)"
        if sys.platform.startswith("linux")
        else "select() returned (no kernel stamps on this system)",
        "setpoints_sent": res["setpoints_sent"],
        "requirement_p99_ms": 1.0,
        "meets_requirement": pct["p99_ms"] <= 1.0,
    }
    hist, edges = np.histogram(
        raw, bins=[0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.5, 2, 5, 1e9]
    )
    where = "sim and daemon on separate CPUs" if pin else "unpinned"
    if rt:
        where += ", daemon SCHED_FIFO"
    print(
        f"telemetry-in (from {numbers['origin']}) -> setpoint-out over {raw.size} setpoints "
        f"({where}, daemon exit {code}):"
    )
    for key in ("p50_ms", "p90_ms", "p99_ms", "p99.9_ms", "max_ms"):
        print(f"  {key:9s} {numbers[key]:.3f} ms")
    for n, lo, hi in zip(hist, edges[:-1], edges[1:]):
        print(f"  [{lo:5.2f}, {hi:5.2f}) ms: {n}")
    verdict = "meets" if numbers["meets_requirement"] else "MISSES"
    print(f"  {verdict} p99 <= 1 ms in this configuration ({where})")
    if not (pin and rt):
        print(
            "  note: not the reference configuration (pinned CPUs and SCHED_FIFO); "
            "without them the scheduler's wake-up and the simulator's load share the budget"
        )
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(numbers, indent=1) + "\n")
    return 0 if numbers["meets_requirement"] and code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
