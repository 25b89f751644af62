"""The simulator in several processes: ``--vehicles N`` spread over worker processes (both cores
busy), and ``python -m sim`` started as a child process for tests.

A worker never outlives its parent: it asks the kernel for SIGTERM when the parent dies
(Linux's PR_SET_PDEATHSIG) and its loop checks the parent's pid twice a second, so a parent
killed with SIGKILL leaves no simulator behind. A worker that does not stop on SIGTERM within
:data:`STOP_GRACE_S` is killed.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import queue
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from typing import Any

from etmav.core.child import die_with_parent, python_module
from etmav.core.clock import MonotonicClock
from sim.config import SimConfig
from sim.server import SimServer, default_processes

__all__ = ["banner", "default_processes", "run_processes", "start_subprocess"]

STOP_GRACE_S = 5.0
WATCH_INTERVAL_S = 0.2


def banner(config: SimConfig, speed: float) -> str:
    n = config.vehicles
    head = (
        f"sim: {n} vehicle{'s' if n != 1 else ''}, speed {speed:g}x, seed {config.seed}, "
        f"physics {config.physics_hz:g} Hz"
    )
    parts = [head]
    for lc in (config.onboard, config.gcs):
        if not lc.enabled:
            continue
        if n == 1:
            parts.append(f"{lc.name} udp {config.host}:{lc.bind_port} -> {lc.send_port}")
        else:
            parts.append(
                f"{lc.name} udp {config.host}:{lc.bind_port}..{lc.bind_port + n - 1} -> "
                f"{lc.send_port}..{lc.send_port + n - 1}"
            )
    parts.append(f"system ids 1..{n}" if n > 1 else "system id 1")
    if config.signing is not None:
        files = ", ".join(config.signing.key_files)
        parts.append(f"signed (MAV_SIGN_CFG {config.signing.mode}, keys {files})")
    return "; ".join(parts)


def _worker(  # noqa: PLR0913 - a process entry point's arguments
    config: SimConfig,
    indices: list[int],
    speed: float,
    log_level: int,
    parent_pid: int,
    results: Any = None,
) -> None:
    logging.basicConfig(level=log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    die_with_parent()  # the kernel's SIGTERM when the parent dies; the loop checks too
    try:
        server = SimServer(config, vehicle_indices=indices, speed=speed, parent_pid=parent_pid)
    except OSError as exc:  # one line, as in one process (a traceback hid the port)
        print(f"sim: cannot open the simulator's links: {exc.strerror or exc}", file=sys.stderr)
        raise SystemExit(1) from None
    signal.signal(signal.SIGTERM, lambda *_: server.request_stop())
    signal.signal(signal.SIGINT, lambda *_: server.request_stop())
    try:
        stats = server.run()
    finally:
        server.close()
    if results is not None:
        results.put(stats.per_vehicle)


def run_processes(
    config: SimConfig,
    speed: float,
    processes: int,
    stop: threading.Event,
    summaries: list[dict[str, Any]] | None = None,
) -> int:
    """Run the vehicles spread over ``processes`` worker processes until ``stop`` is set.
    ``summaries``: the workers' per-vehicle summaries are added to it when they stop."""
    ctx = multiprocessing.get_context("spawn")
    chunks = [list(range(config.vehicles))[k::processes] for k in range(processes)]
    level = logging.getLogger().getEffectiveLevel()
    results = None if summaries is None else ctx.Queue()
    procs = [
        ctx.Process(
            target=_worker,
            args=(config, c, speed, level, os.getpid(), results),
            name=f"sim-worker-{k}",
        )
        for k, c in enumerate(chunks)
        if c
    ]
    for p in procs:
        p.start()
    rc = 0
    try:
        while not stop.is_set():
            if any(not p.is_alive() for p in procs):
                rc = 1 if any(p.exitcode not in (0, None) for p in procs) else 0
                break
            stop.wait(WATCH_INTERVAL_S)
    finally:
        for p in procs:
            if p.is_alive() and p.pid is not None:
                os.kill(p.pid, signal.SIGTERM)
        if results is not None and summaries is not None:
            _collect(results, procs, summaries)  # before join: a worker's queue must drain
        for p in procs:
            p.join(STOP_GRACE_S)
            if p.is_alive():
                p.kill()
                p.join(1.0)
    return rc


def _collect(results: Any, procs: list[Any], into: list[dict[str, Any]]) -> None:
    """Each worker's summaries, until all came, every worker is gone or STOP_GRACE_S passed."""
    since = MonotonicClock()
    waiting = len(procs)
    while waiting and since.wall() < STOP_GRACE_S:
        try:
            into.extend(results.get(timeout=WATCH_INTERVAL_S))
            waiting -= 1
        except queue.Empty:
            if not any(p.is_alive() for p in procs):
                return


def start_subprocess(args: Sequence[str], **popen: Any) -> subprocess.Popen[bytes]:
    """Start ``python -m sim ARGS`` with this interpreter (stop it with SIGTERM or SIGINT)."""
    return subprocess.Popen(python_module("sim", *args), **popen)
