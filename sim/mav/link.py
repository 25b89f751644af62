"""One MAVLink link of a simulated vehicle: a non-blocking UDP socket, its own sequence numbers,
stream rates and faults, like one of PX4's mavlink instances.

PX4 SITL sends to a fixed port until it hears from a peer, then answers the address the peer last
sent from. Socket errors (ICMP port unreachable before a client listens, a full buffer) are counted,
never raised: the simulation loop must not die because nobody listens.
"""

from __future__ import annotations

import errno
import heapq
import math
import random
import socket
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from sim.faults import PERFECT, FaultChannel, FaultSpec
from etmav.mav.wire import Encoder

MAX_DATAGRAM = 65535
_SOCKET_BUFFER_BYTES = 1 << 20


@dataclass
class LinkCounters:
    tx_packets: int = 0
    tx_bytes: int = 0
    tx_errors: int = 0
    tx_unreachable: int = 0
    rx_datagrams: int = 0
    rx_bytes: int = 0
    rx_errors: int = 0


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
        for msg_id, hz in rates_hz.items():
            interval = 1.0 / hz if hz > 0 else 0.0
            s = _Stream(interval, interval)
            self._streams[msg_id] = s
            if interval > 0:
                heapq.heappush(self._heap, (0.0, msg_id, s.generation))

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
        while heap and heap[0][0] <= now_s + 1e-9:
            due, msg_id, gen = heapq.heappop(heap)
            s = streams[msg_id]
            if s.generation != gen or s.interval_s <= 0:
                continue
            out.append(msg_id)
            nxt = due + s.interval_s
            if nxt <= now_s:  # fell behind by more than one interval: do not burst
                nxt = now_s + s.interval_s
            heapq.heappush(heap, (nxt, msg_id, gen))
        return out


@dataclass
class UdpLink:
    """A bound UDP socket, a default destination, and this link's encoder, streams and faults."""

    name: str
    host: str
    bind_port: int
    send_port: int
    system_id: int
    rates_hz: Mapping[int, float]
    uplink: FaultSpec = PERFECT
    downlink: FaultSpec = PERFECT
    seed: int = 0
    counters: LinkCounters = field(default_factory=LinkCounters)

    def __post_init__(self) -> None:
        self.encoder = Encoder(self.system_id, 1)
        self.streams = StreamTable(self.rates_hz)
        self.peer: tuple[str, int] = (self.host, self.send_port)
        self.peer_heard = False
        self._down = (
            FaultChannel(self.downlink, random.Random(f"sim-{self.seed}-{self.name}-down"))
            if self.downlink.active
            else None
        )
        self._up = (
            FaultChannel(self.uplink, random.Random(f"sim-{self.seed}-{self.name}-up"))
            if self.uplink.active
            else None
        )
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _SOCKET_BUFFER_BYTES)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SOCKET_BUFFER_BYTES)
        except OSError:
            pass
        try:
            sock.bind((self.host, self.bind_port))
        except OSError:
            sock.close()
            raise
        sock.setblocking(False)
        self.sock = sock

    @property
    def fault_counters(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        if self._down is not None:
            out["downlink"] = self._down.counters
        if self._up is not None:
            out["uplink"] = self._up.counters
        return out

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    # -- sending --------------------------------------------------------------------------------
    def send(self, frame: bytes, now_s: float) -> None:
        down = self._down
        if down is None:
            self._sendto(frame, self.peer)
        else:
            for p in down.submit((frame, self.peer), now_s):
                self._sendto(*p)

    def _sendto(self, frame: bytes, addr: tuple[str, int]) -> None:
        try:
            self.sock.sendto(frame, addr)
        except OSError as exc:
            # ECONNREFUSED: an ICMP port-unreachable from an earlier datagram (no listener yet)
            if exc.errno == errno.ECONNREFUSED:
                self.counters.tx_unreachable += 1
            else:
                self.counters.tx_errors += 1
            return
        c = self.counters
        c.tx_packets += 1
        c.tx_bytes += len(frame)

    # -- receiving ------------------------------------------------------------------------------
    def receive(self, now_s: float) -> list[tuple[bytes, tuple[str, int]]]:
        """Everything waiting on the socket (after uplink faults), plus delayed packets now due."""
        out: list[tuple[bytes, tuple[str, int]]] = []
        sock = self.sock
        c = self.counters
        up = self._up
        for _ in range(4096):  # bounded: a flood must not starve the physics
            try:
                data, addr = sock.recvfrom(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                c.rx_errors += 1
                continue
            c.rx_datagrams += 1
            c.rx_bytes += len(data)
            if up is None:
                out.append((data, addr))
            else:
                out.extend(up.submit((data, addr), now_s))
        if up is not None:
            out.extend(up.due(now_s))
        for _data, addr in out:
            self.peer = (addr[0], addr[1])
            self.peer_heard = True
        return out

    def release_due(self, now_s: float) -> list[tuple[bytes, tuple[str, int]]]:
        """Delayed traffic due now: downlink frames are sent, uplink ones returned for handling."""
        if self._down is not None:
            for p in self._down.due(now_s):
                self._sendto(*p)
        if self._up is None:
            return []
        out = self._up.due(now_s)
        for _data, addr in out:
            self.peer = (addr[0], addr[1])
            self.peer_heard = True
        return out

    def next_release_s(self) -> float:
        t = math.inf
        if self._down is not None:
            t = min(t, self._down.next_release_s())
        if self._up is not None:
            t = min(t, self._up.next_release_s())
        return t
