"""Running the simulator: vehicles, their links, and the loop that keeps simulated time at ``speed``
times wall time.

One thread drives all vehicles of a process with a ``selectors`` loop over non-blocking sockets.
The loop advances each vehicle in physics steps to the next thing that must happen on vehicle time
(a stream message due, a commander tick at 100 Hz, a delayed packet), never further than ``speed``
x wall time, and sleeps in ``select`` until then. Every vehicle-side timer therefore runs on
simulated time and stamps (time_boot_ms, time_usec) come from it. If the machine cannot keep up,
the simulation runs flat out and slips (it never bursts to catch up by more than
:data:`MAX_LAG_S`).

:class:`SimServer` runs in-process: ``start()`` runs it on a thread, ``stop()`` ends it;
``run()`` on the caller's thread. Worker processes and ``python -m sim`` as a child:
:mod:`sim.processes`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import selectors
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Self

from etmav.core import clock
from sim.config import SimConfig
from sim.runtime import TransportFactory, VehicleRuntime

log = logging.getLogger("sim")

MAX_CHUNK_S = 0.02  # simulated seconds advanced between socket polls
MAX_LAG_S = 0.5  # behind by more than this (simulated s): drop the backlog instead of bursting
MAX_SLEEP_S = 0.05  # wall seconds; bounds the reaction time to stop()
PARENT_CHECK_S = 0.5  # wall seconds between checks that the parent process still lives
_RX_OK = {"rx_messages", "rx_commands", "rx_setpoints", "rx_heartbeats", "rx_ftp_requests"}
_RX_OK |= {"rx_signed", "rx_unsigned_accepted"}


def default_processes(vehicles: int) -> int:
    return max(1, min(vehicles, os.cpu_count() or 1))


@dataclass
class RunStats:
    wall_s: float = 0.0
    sim_s: float = 0.0
    slips: int = 0
    per_vehicle: list[dict[str, Any]] = field(default_factory=list)

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


class SimServer:
    """Vehicles of one process and the loop that runs them. Sockets are bound in the constructor.

    ``parent_pid``: a worker process ends its loop when that process is gone (no orphans when
    the parent was killed).
    """

    def __init__(
        self,
        config: SimConfig,
        *,
        vehicle_indices: Sequence[int] | None = None,
        speed: float | None = None,
        transport_for: TransportFactory | None = None,
        parent_pid: int | None = None,
    ) -> None:
        self.config = config
        self.speed = float(config.speed if speed is None else speed)
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, got {self.speed!r}")
        indices = list(range(config.vehicles)) if vehicle_indices is None else list(vehicle_indices)
        boot_unix = clock.wall_time()
        self.runtimes: list[VehicleRuntime] = []
        self._selector = selectors.DefaultSelector()
        try:
            for i in indices:
                rt = VehicleRuntime(config, i, boot_unix_s=boot_unix, transport_for=transport_for)
                self.runtimes.append(rt)
        except OSError:
            self.close()
            raise
        for rt in self.runtimes:
            for link in rt.links:
                if link.fileno() >= 0:
                    self._selector.register(link.fileno(), selectors.EVENT_READ, (rt, link))
        self.parent_pid = parent_pid
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = RunStats()
        self.error: BaseException | None = None

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> Self:
        """Run the loop on a daemon thread; returns at once (sockets are already bound)."""
        self._thread = threading.Thread(target=self._run_guarded, name="sim", daemon=True)
        self._thread.start()
        return self

    def _run_guarded(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # reported by stop(); a thread cannot raise to its owner
            self.error = exc
            log.exception("simulator loop died")

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self.close()
        if self.error is not None:
            raise RuntimeError("the simulator loop failed") from self.error

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop.set()

    def close(self) -> None:
        for rt in self.runtimes:
            rt.close()
        with contextlib.suppress(OSError, RuntimeError):
            self._selector.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _orphaned(self) -> bool:
        return self.parent_pid is not None and os.getppid() != self.parent_pid

    # -- the loop ------------------------------------------------------------------------------
    def run(self, duration_wall_s: float | None = None) -> RunStats:
        """Run until :meth:`request_stop` (or ``duration_wall_s`` of wall time, or the parent
        process ending)."""
        mono = clock.MonotonicClock().now  # wall seconds (speed 1)
        pacer = _Pacer(self.speed, mono)
        end = math.inf if duration_wall_s is None else pacer.wall0 + duration_wall_s
        next_parent_check = pacer.wall0
        while not self._stop.is_set():
            now_w = mono()
            if now_w >= end:
                break
            if now_w >= next_parent_check:
                next_parent_check = now_w + PARENT_CHECK_S
                if self._orphaned():
                    log.warning("sim: parent process %s is gone, stopping", self.parent_pid)
                    break
            timeout = self._advance_all(pacer, now_w)
            for key, _ in self._selector.select(timeout):
                rt, link = key.data
                # bring the vehicle to "now" first so the message is handled at the right time
                rt.advance_to(min(pacer.target(mono()), rt.time_s + MAX_CHUNK_S))
                rt.receive(link)
        return self._finish(mono() - pacer.wall0)

    def _advance_all(self, pacer: _Pacer, now_w: float) -> float:
        """Every vehicle towards the paced target; the select time-out until the next event."""
        target = pacer.target(now_w)
        behind = False
        for rt in self.runtimes:
            t = rt.time_s
            if target - t > MAX_LAG_S:
                pacer.give_up(target - t - MAX_LAG_S)
                target = t + MAX_LAG_S
                self.stats.slips += 1
            goal = min(target, t + MAX_CHUNK_S)
            rt.advance_to(goal)
            behind = behind or goal < target
        if behind:
            return 0.0
        nxt = min((rt.next_event_s() for rt in self.runtimes), default=math.inf)
        return max(0.0, min(MAX_SLEEP_S, (nxt - target) / self.speed))

    def _finish(self, wall_s: float) -> RunStats:
        rts = self.runtimes
        self.stats.wall_s = wall_s
        self.stats.sim_s = min((rt.time_s for rt in rts), default=0.0)
        self.stats.per_vehicle = [rt.summary() for rt in rts]
        for v in self.stats.per_vehicle:
            dropped = {k: n for k, n in v["counters"].items() if k not in _RX_OK}
            log.info(
                "vehicle %d: stopped at t=%.2f s in %s (%s); received %d messages, "
                "dropped or ignored %s",
                v["system_id"],
                v["time_s"],
                v["mode"],
                "armed" if v["armed"] else "disarmed",
                v["counters"].get("rx_messages", 0),
                dropped or "none",
            )
        return self.stats


class _Pacer:
    """Simulated time = ``speed`` x wall time since the start, minus what was given up."""

    def __init__(self, speed: float, mono: Callable[[], float]) -> None:
        self.speed = speed
        self.wall0 = mono()
        self.offset = 0.0  # simulated seconds given up when the machine could not keep up

    def target(self, now_w: float) -> float:
        return (now_w - self.wall0) * self.speed - self.offset

    def give_up(self, seconds: float) -> None:
        self.offset += seconds
