"""Clocks. This is the one module of etmav that reads the real time; everything else takes a
clock."""

from __future__ import annotations

import time
from typing import Protocol

from etmav.core.errors import check_number


class Clock(Protocol):
    """What the daemon's shell takes: ``now()`` the seconds its timers run on (monotonic, maybe
    sped up), ``wall()`` real seconds, for latency figures."""

    def now(self) -> float: ...

    def wall(self) -> float: ...


class MonotonicClock:
    """Real monotonic time, optionally sped up by ``speed`` (faster-than-real-time simulation)."""

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = check_number("speed", speed, gt=0)
        self._origin = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._origin) * self.speed

    def wall(self) -> float:
        """Real seconds since this clock was made (not scaled)."""
        return time.monotonic() - self._origin


class ManualClock:
    """A clock that moves only when told to: for tests."""

    def __init__(self, start: float = 0.0) -> None:
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def wall(self) -> float:
        return self._t

    def advance(self, dt: float) -> None:
        if dt < 0:
            raise ValueError(f"dt must be >= 0, got {dt!r}")
        self._t += dt

    def set(self, t: float) -> None:
        if t < self._t:
            raise ValueError(f"time cannot go backwards: {t!r} < {self._t!r}")
        self._t = float(t)


def wall_time() -> float:
    """Seconds since the epoch: for log file names, tlog timestamps and MAVLink signing
    timestamps only (never for control: that runs on the monotonic clock)."""
    return time.time()


def sleep(seconds: float) -> None:
    """Blocking sleep; the one place that sleeps on real time."""
    if seconds > 0:
        time.sleep(seconds)
