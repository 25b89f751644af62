"""Achieved real-time factor of the simulator: 400 Hz physics, PX4's onboard (and normal) telemetry
profiles on every vehicle's two links, nobody reading (sink sockets bound so sends are real).

    python bench/sim_speed.py [--seconds 5] [--vehicles 1 4]

Each configuration runs flat out (speed 1000x requested) for ``--seconds`` of wall time and prints
simulated seconds / wall seconds of its slowest vehicle. ``--vehicles N`` uses the CLI's default
process split (min(N, CPUs) worker processes); ``1proc`` rows keep all vehicles in one process.
Goals (issue 3): 1 vehicle >= 50x, 4 vehicles >= 20x (with the default process split); the exit
status is 1 if one is missed.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import queue
import socket
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from etmav.core.child import die_with_parent, exit_on_stop_signals
from etmav.core.ports import reserve_offset
from sim.config import SimConfig
from sim.server import SimServer, default_processes

FLAT_OUT = 1000.0


def _sinks(cfg: SimConfig, indices: list[int]) -> list[socket.socket]:
    out = []
    for i in indices:
        for lc in (cfg.onboard, cfg.gcs):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((cfg.host, lc.send_port + i))
            out.append(s)
    return out


def _worker(cfg: SimConfig, indices: list[int], seconds: float, q: multiprocessing.Queue) -> None:
    die_with_parent()
    try:
        sinks = _sinks(cfg, indices)
        server = SimServer(cfg, vehicle_indices=indices, speed=FLAT_OUT)
    except OSError as exc:  # a port another process holds: one line, at once
        print(f"sim_speed: {exc.strerror or exc}", file=sys.stderr)
        raise SystemExit(1) from None
    try:
        stats = server.run(duration_wall_s=seconds)
        msgs = sum(v["links"][name]["tx_packets"] for v in stats.per_vehicle for name in v["links"])
        q.put((stats.sim_s, stats.wall_s, msgs))
    finally:
        server.close()
        for s in sinks:
            s.close()


def measure(vehicles: int, processes: int, seconds: float, port_offset: int) -> tuple[float, float]:
    cfg = SimConfig(vehicles=vehicles).with_port_offset(port_offset)
    ctx = multiprocessing.get_context("spawn")
    q: multiprocessing.Queue = ctx.Queue()
    chunks = [c for c in (list(range(vehicles))[k::processes] for k in range(processes)) if c]
    procs = [ctx.Process(target=_worker, args=(cfg, c, seconds, q)) for c in chunks]
    for p in procs:
        p.start()
    results = []
    while len(results) < len(procs):  # every worker's figures, or the first that failed
        try:
            results.append(q.get(timeout=0.2))
        except queue.Empty:
            failed = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
            if failed:
                for p in procs:
                    p.terminate()
                raise SystemExit(f"sim_speed: a worker failed (exit {failed[0]})") from None
    for p in procs:
        p.join()
    factor = min(sim / wall for sim, wall, _ in results)
    msgs_per_wall_s = sum(m / wall for _, wall, m in results)
    return factor, msgs_per_wall_s


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=5.0, help="wall seconds per configuration")
    ap.add_argument("--vehicles", type=int, nargs="+", default=[1, 4])
    ap.add_argument(
        "--port-offset", type=int, help="the ports' offset (default: one no other run holds)"
    )
    args = ap.parse_args()
    if args.port_offset is None:
        with reserve_offset(max(args.vehicles)) as ports:
            return _run(args, ports.offset)
    return _run(args, args.port_offset)


def _run(args: argparse.Namespace, port_offset: int) -> int:
    print(f"sim_speed: 400 Hz physics, onboard + normal telemetry profiles, {os.cpu_count()} CPUs")
    goals = {1: 50.0, 4: 20.0}
    missed = 0
    for n in args.vehicles:
        rows = [(default_processes(n), f"{default_processes(n)}proc")]
        if default_processes(n) != 1:
            rows.append((1, "1proc"))
        for procs, label in rows:
            factor, mps = measure(n, procs, args.seconds, port_offset)
            goal = goals.get(n)
            if goal is not None and procs == default_processes(n) and factor < goal:
                missed += 1  # the goal is for the default process split
            verdict = (
                ""
                if goal is None
                else f"  goal >= {goal:g}x: {'ok' if factor >= goal else 'MISSED'}"
            )
            print(
                f"vehicles={n} {label:>5}: real-time factor {factor:6.1f}x  "
                f"({mps:,.0f} MAVLink messages/wall s){verdict}"
            )
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
