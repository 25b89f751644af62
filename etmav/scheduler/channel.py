"""The shared channel of the plan links: one radio that every vehicle's plans and event reports
cross, one message at a time, with a queue in front of it.

A message takes ``wire_bytes / capacity`` to send, then ``latency_s`` to arrive; it is lost with
probability ``loss`` (seeded). Messages wait in a queue while the channel is busy, and the
scheduler's policy orders the queue:

- ``fifo``: in the order they came;
- ``priority``: plans before reports (a plan unblocks a vehicle, a report only asks for one),
  and a message waiting for an axis is replaced by a newer one of the same kind for the same
  vehicle and axis (it would be stale on arrival; the replaced one is accounted as dropped).

The default capacity is a 57,600-baud telemetry radio's serial rate with 8N1 framing: 5,760
bytes a second (SiK radios' own framing, TDM and error correction leave less on air; the
figure is the best such a radio does). Everything here is a value and a clock passed in:
:meth:`Channel.submit` at the time a message is sent, :meth:`Channel.deliver` for what has
arrived by a time, :meth:`Channel.next_event_s` for when to look again.
"""

from __future__ import annotations

import heapq
import random
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from etmav.core.errors import check_choice, check_number

#: 57,600 baud, 10 bits a byte on the line (8N1)
RADIO_BYTES_S = 57_600 / 10
POLICIES = ("fifo", "priority")
PLAN, REPORT = "plan", "report"


@dataclass(frozen=True)
class ChannelConfig:
    capacity_bytes_s: float = RADIO_BYTES_S
    latency_s: float = 0.005
    loss: float = 0.0
    policy: str = "fifo"
    seed: int = 0

    def __post_init__(self) -> None:
        check_number("capacity_bytes_s", self.capacity_bytes_s, gt=0, unit="B/s")
        check_number("latency_s", self.latency_s, ge=0, le=10, unit="s")
        check_number("loss", self.loss, ge=0, lt=1)
        check_choice("policy", self.policy, POLICIES)


@dataclass
class Message:
    """One message on the channel and its record (times on the channel's clock)."""

    kind: str  # PLAN or REPORT
    vehicle: int
    axis: int
    wire_bytes: int
    payload: Any
    enqueued_s: float
    sent_s: float | None = None  # when its transmission began
    delivered_s: float | None = None
    fate: str = "queued"  # queued | sending | delivered | lost | dropped

    @property
    def queue_delay_s(self) -> float | None:
        return None if self.sent_s is None else self.sent_s - self.enqueued_s


@dataclass
class Channel:
    """The queue, the one message on the air, and those in flight to their receiver."""

    cfg: ChannelConfig = field(default_factory=ChannelConfig)
    records: deque[Message] = field(default_factory=deque)  # every message, for the accounting
    _queue: list[Message] = field(default_factory=list)
    _busy_until: float = 0.0
    _air: list[tuple[float, int, Message]] = field(default_factory=list)  # (arrival, n, msg)
    _n: int = 0
    _rng: random.Random = field(default_factory=random.Random)

    def __post_init__(self) -> None:
        self._rng = random.Random(f"channel-{self.cfg.seed}")

    def submit(self, msg: Message) -> None:
        """Queue a message at its ``enqueued_s``."""
        self.records.append(msg)
        if self.cfg.policy == "priority":
            for old in self._queue:
                if (old.kind, old.vehicle, old.axis) == (msg.kind, msg.vehicle, msg.axis):
                    old.fate = "dropped"  # stale before it could leave
            self._queue = [m for m in self._queue if m.fate == "queued"]
        self._queue.append(msg)
        self._pump(msg.enqueued_s)

    def _next(self) -> Message:
        if self.cfg.policy == "priority":
            plans = [m for m in self._queue if m.kind == PLAN]
            msg = plans[0] if plans else self._queue[0]
        else:
            msg = self._queue[0]
        self._queue.remove(msg)
        return msg

    def _pump(self, now: float) -> None:
        """Start what the channel can send by ``now`` (it sends one message at a time)."""
        while self._queue and self._busy_until <= now:
            msg = self._next()
            start = max(self._busy_until, msg.enqueued_s)
            msg.sent_s = start
            msg.fate = "sending"
            self._busy_until = start + msg.wire_bytes / self.cfg.capacity_bytes_s
            if self._rng.random() < self.cfg.loss:
                msg.fate = "lost"
                continue
            self._n += 1
            heapq.heappush(self._air, (self._busy_until + self.cfg.latency_s, self._n, msg))

    def deliver(self, now: float) -> list[Message]:
        """The messages that have arrived by ``now``, in arrival order."""
        self._pump(now)
        out = []
        while self._air and self._air[0][0] <= now:
            t, _, msg = heapq.heappop(self._air)
            msg.delivered_s = t
            msg.fate = "delivered"
            out.append(msg)
            self._pump(now)
        return out

    def next_event_s(self) -> float:
        """When something next starts sending or arrives (inf: nothing pending)."""
        times = [self._air[0][0]] if self._air else []
        if self._queue:
            times.append(max(self._busy_until, min(m.enqueued_s for m in self._queue)))
        return min(times) if times else float("inf")

    @property
    def queued(self) -> int:
        return len(self._queue)

    def finished(self) -> list[Message]:
        """The records whose fate is sealed (delivered, lost, dropped), taken out: the
        accounting writes them, the channel forgets them (memory stays flat)."""
        out = []
        while self.records and self.records[0].fate in ("delivered", "lost", "dropped"):
            out.append(self.records.popleft())
        return out
