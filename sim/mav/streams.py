"""Per-link message intervals with PX4's SET_MESSAGE_INTERVAL semantics, on the vehicle's time.

Each stream has its interval (0: off) and the profile's default; due times sit in a heap, and a
stream that fell more than one interval behind is rescheduled from now instead of bursting.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass

from sim.sim_time import TIME_TOLERANCE_S


@dataclass
class _Stream:
    interval_s: float  # 0: off
    default_interval_s: float
    next_due_s: float = 0.0
    generation: int = 0


class StreamTable:
    """Per-link message intervals with PX4's SET_MESSAGE_INTERVAL semantics (on vehicle time)."""

    def __init__(self, rates_hz: Mapping[int, float]) -> None:
        self._streams: dict[int, _Stream] = {}
        self._heap: list[tuple[float, int, int]] = []
        self._silent: frozenset[int] = frozenset()
        for msg_id, hz in rates_hz.items():
            interval = 1.0 / hz if hz > 0 else 0.0
            s = _Stream(interval, interval)
            self._streams[msg_id] = s
            if interval > 0:
                heapq.heappush(self._heap, (0.0, msg_id, s.generation))

    def slow_down(self, factor: float, keep: frozenset[int]) -> None:
        """Every stream's interval (and default) divided by ``factor`` (0 < factor <= 1), those in
        ``keep`` left alone: a slow link's rate scaling, at the link's start."""
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"factor must be in (0, 1], got {factor!r}")
        for msg_id, st in self._streams.items():
            if msg_id not in keep and st.interval_s > 0:
                st.interval_s /= factor
                st.default_interval_s /= factor

    def silence(self, msg_ids: frozenset[int]) -> None:
        """These streams keep their intervals (SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL) but
        are never sent: a topic nobody publishes."""
        self._silent = frozenset(msg_ids)

    def known(self, msg_id: int) -> bool:
        return msg_id in self._streams

    def interval_s(self, msg_id: int) -> float:
        """Current interval in seconds; 0 when off."""
        return self._streams[msg_id].interval_s

    def set_interval(self, msg_id: int, interval_us: float, now_s: float) -> None:
        """``interval_us``: -1 off, 0 default, > 0 the interval (PX4's SET_MESSAGE_INTERVAL)."""
        s = self._streams[msg_id]
        if interval_us < 0:
            interval = 0.0
        elif interval_us == 0:
            interval = s.default_interval_s
        else:
            interval = interval_us * 1e-6
        s.interval_s = interval
        s.generation += 1
        if interval > 0:
            s.next_due_s = now_s
            heapq.heappush(self._heap, (now_s, msg_id, s.generation))

    def next_due_s(self) -> float:
        heap = self._heap
        while heap:
            due, msg_id, gen = heap[0]
            if self._streams[msg_id].generation == gen:
                return due
            heapq.heappop(heap)
        return math.inf

    def pop_due(self, now_s: float) -> list[int]:
        """Message ids due at ``now_s``, each rescheduled one interval after its due time."""
        out: list[int] = []
        heap = self._heap
        streams = self._streams
        while heap and heap[0][0] <= now_s + TIME_TOLERANCE_S:
            due, msg_id, gen = heapq.heappop(heap)
            s = streams[msg_id]
            if s.generation != gen or s.interval_s <= 0:
                continue
            if msg_id not in self._silent:
                out.append(msg_id)
            nxt = due + s.interval_s
            if nxt <= now_s:  # fell behind by more than one interval: do not burst
                nxt = now_s + s.interval_s
            heapq.heappush(heap, (nxt, msg_id, gen))
        return out
