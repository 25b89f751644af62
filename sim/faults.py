"""Network faults for one link direction: random and burst loss, delay, jitter, duplication.

A :class:`FaultChannel` sits between a sender and the socket (downlink: vehicle -> client) or
between the socket and the receiver (uplink). Times are the vehicle's simulated seconds, so a sped-
up run sees the same delays relative to its own timers (COM_OF_LOSS_T...). Burst loss is the
Gilbert-Elliott model: a packet moves the channel good -> bad with ``burst_enter`` and bad -> good
with ``burst_exit``; in the bad state every packet is lost. Random numbers come from one seeded
``random.Random`` per channel, so a run is reproducible apart from network timing."""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field
from typing import Any

from sim.counts import Counts
from sim.sim_time import is_due


@dataclass(frozen=True)
class FaultSpec:
    """Fault parameters of one direction of one link (all zero: a perfect link)."""

    loss: float = 0.0  # independent drop probability per packet
    burst_enter: float = 0.0  # Gilbert-Elliott P(good -> bad) per packet
    burst_exit: float = 1.0  # P(bad -> good) per packet
    delay_s: float = 0.0  # fixed one-way delay
    jitter_s: float = 0.0  # extra delay, uniform in [-jitter, +jitter] (never below zero)
    duplicate: float = 0.0  # probability that a packet is delivered twice

    def __post_init__(self) -> None:
        for name in ("loss", "burst_enter", "burst_exit", "duplicate"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ValueError(f"FaultSpec.{name} must be a probability in [0, 1], got {v!r}")
        for name in ("delay_s", "jitter_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"FaultSpec.{name} must be finite and >= 0, got {v!r}")
        if self.burst_enter > 0.0 and self.burst_exit <= 0.0:
            raise ValueError(
                "FaultSpec.burst_exit must be > 0 when burst_enter > 0 (else the "
                "link dies for good)"
            )

    @property
    def active(self) -> bool:
        return bool(
            self.loss or self.burst_enter or self.delay_s or self.jitter_s or self.duplicate
        )


PERFECT = FaultSpec()


@dataclass
class FaultChannel:
    """Applies a :class:`FaultSpec` to packets; delayed ones wait in a heap until released."""

    spec: FaultSpec
    rng: random.Random
    counters: Counts = field(default_factory=Counts)
    _bad: bool = False
    _heap: list[tuple[float, int, Any]] = field(default_factory=list)
    _seq: int = 0

    def submit(self, packet: Any, now_s: float) -> list[Any]:
        """Offer a packet at ``now_s``; the copies to deliver now (delayed ones are kept)."""
        spec = self.spec
        c = self.counters
        c.add("submitted")
        rnd = self.rng.random
        if spec.burst_enter:
            if self._bad:
                if rnd() < spec.burst_exit:
                    self._bad = False
            elif rnd() < spec.burst_enter:
                self._bad = True
            if self._bad:
                c.add("dropped_burst")
                return []
        if spec.loss and rnd() < spec.loss:
            c.add("dropped_random")
            return []
        copies = 2 if (spec.duplicate and rnd() < spec.duplicate) else 1
        if copies == 2:
            c.add("duplicated")
        out: list[Any] = []
        for _ in range(copies):
            delay = spec.delay_s
            if spec.jitter_s:
                delay = max(0.0, delay + (2.0 * rnd() - 1.0) * spec.jitter_s)
            if delay <= 0.0:
                out.append(packet)
            else:
                self._seq += 1
                heapq.heappush(self._heap, (now_s + delay, self._seq, packet))
        c.add("delivered", len(out))
        return out

    def next_release_s(self) -> float:
        return self._heap[0][0] if self._heap else math.inf

    def due(self, now_s: float) -> list[Any]:
        """Delayed packets whose time has come, in release order."""
        out: list[Any] = []
        heap = self._heap
        while heap and is_due(heap[0][0], now_s):
            out.append(heapq.heappop(heap)[2])
        if out:
            self.counters.add("delivered", len(out))
        return out
