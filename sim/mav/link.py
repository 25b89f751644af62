"""One MAVLink link of a simulated vehicle, like one of PX4's mavlink instances: its own sequence
numbers, stream rates and faults, over a transport (a UDP socket; in tests, memory).

Who the link answers. PX4 SITL sends to a fixed port (``-o``, 14540) until it hears from a peer;
``MavlinkReceiver`` then takes the sender of the first datagram as its partner (any datagram,
once: ``set_client_source_initialized``) and never changes it, while still handling what others
send. The simulator does the same with one difference: the partner is learned from the first
datagram that holds a *valid* frame (one that decodes, checksum and all), so garbage cannot
capture a link; after that no datagram redirects it. Frames from other senders are still handled
(as PX4 does) and counted under ``rx_other_sender``; the first datagram of each such sender is
logged. See sim/README.md.

Socket errors (ICMP port unreachable before a client listens, a full buffer) are counted, never
raised: the simulation loop must not die because nobody listens.
"""

from __future__ import annotations

import errno
import logging
import math
import random
import socket
from collections import deque
from collections.abc import Mapping
from typing import Protocol

from etmav.core.ports import bind_error
from etmav.mav.wire import Encoder
from sim.counts import Counts
from sim.faults import PERFECT, FaultChannel, FaultSpec
from sim.mav.streams import StreamTable

log = logging.getLogger("sim.link")

Address = tuple[str, int]
Datagram = tuple[bytes, Address]

MAX_DATAGRAM = 65535
MAX_DATAGRAMS_PER_POLL = 4096  # bounded: a flood must not starve the physics
_SOCKET_BUFFER_BYTES = 1 << 20


class Transport(Protocol):
    """Datagrams in and out: :class:`UdpTransport`, or :class:`MemoryTransport` in tests."""

    def sendto(self, data: bytes, addr: Address) -> None: ...

    def recv(self) -> Datagram | None: ...

    def fileno(self) -> int: ...

    def close(self) -> None: ...


class UdpTransport:
    """A bound, non-blocking UDP socket."""

    def __init__(self, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _SOCKET_BUFFER_BYTES)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, _SOCKET_BUFFER_BYTES)
        except OSError:
            pass
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise OSError(exc.errno, bind_error(host, port, exc)) from exc
        sock.setblocking(False)
        self.sock = sock

    def sendto(self, data: bytes, addr: Address) -> None:
        self.sock.sendto(data, addr)

    def recv(self) -> Datagram | None:
        """The next datagram, None when none waits (raises OSError for a socket error)."""
        try:
            data, addr = self.sock.recvfrom(MAX_DATAGRAM)
        except (BlockingIOError, InterruptedError):
            return None
        return data, (addr[0], addr[1])

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()


class MemoryTransport:
    """A transport in memory: :meth:`inject` what arrives, read :attr:`sent` for what left."""

    def __init__(self) -> None:
        self.inbox: deque[Datagram] = deque()
        self.sent: list[Datagram] = []

    def inject(self, data: bytes, addr: Address = ("127.0.0.1", 14540)) -> None:
        self.inbox.append((data, addr))

    def sendto(self, data: bytes, addr: Address) -> None:
        self.sent.append((data, addr))

    def recv(self) -> Datagram | None:
        return self.inbox.popleft() if self.inbox else None

    def fileno(self) -> int:
        return -1

    def close(self) -> None:
        self.inbox.clear()


class Link:
    """A transport, a default destination, and this link's encoder, streams, faults and peer."""

    def __init__(
        self,
        *,
        name: str,
        transport: Transport,
        default_peer: Address,
        system_id: int,
        rates_hz: Mapping[int, float],
        uplink: FaultSpec = PERFECT,
        downlink: FaultSpec = PERFECT,
        seed: int = 0,
        encoder: Encoder | None = None,
    ) -> None:
        """``encoder``: how frames are made (default: unsigned, the vehicle's ids; with signing
        on, :class:`sim.mav.link_signing.SigningEncoder`)."""
        self.name = name
        self.transport = transport
        self.system_id = system_id
        self.encoder = Encoder(system_id, 1) if encoder is None else encoder
        self.streams = StreamTable(rates_hz)
        own = getattr(transport, "counters", None)  # a serial line counts overflows and junk
        self.counters = own if isinstance(own, Counts) else Counts()
        self.peer: Address = default_peer
        self.peer_heard = False
        self._others_seen: set[Address] = set()
        rng = f"sim-{seed}-{name}"
        self._down = (
            FaultChannel(downlink, random.Random(rng + "-down")) if downlink.active else None
        )
        self._up = FaultChannel(uplink, random.Random(rng + "-up")) if uplink.active else None

    @property
    def fault_counters(self) -> dict[str, Counts]:
        out: dict[str, Counts] = {}
        if self._down is not None:
            out["downlink"] = self._down.counters
        if self._up is not None:
            out["uplink"] = self._up.counters
        return out

    def fileno(self) -> int:
        return self.transport.fileno()

    def close(self) -> None:
        self.transport.close()

    # -- the peer -------------------------------------------------------------------------------
    def heard_valid_frame(self, addr: Address) -> None:
        """A datagram from ``addr`` held a valid frame: the first one makes ``addr`` the peer."""
        if not self.peer_heard:
            self.peer = addr
            self.peer_heard = True
            log.info("%s link: partner %s:%d", self.name, addr[0], addr[1])
        elif addr != self.peer:
            self.counters.add("rx_other_sender")
            if addr not in self._others_seen and len(self._others_seen) < 64:
                self._others_seen.add(addr)
                log.warning(
                    "%s link: frames from %s:%d, not the partner %s:%d (handled, not answered)",
                    self.name,
                    addr[0],
                    addr[1],
                    self.peer[0],
                    self.peer[1],
                )

    # -- sending --------------------------------------------------------------------------------
    def send(self, frame: bytes, now_s: float) -> None:
        down = self._down
        if down is None:
            self._sendto(frame, self.peer)
        else:
            for data, addr in down.submit((frame, self.peer), now_s):
                self._sendto(data, addr)

    def _sendto(self, frame: bytes, addr: Address) -> None:
        try:
            self.transport.sendto(frame, addr)
        except OSError as exc:
            # ECONNREFUSED: an ICMP port-unreachable from an earlier datagram (no listener yet)
            self.counters.add("tx_unreachable" if exc.errno == errno.ECONNREFUSED else "tx_errors")
            return
        c = self.counters  # the hot path: two dict updates, no method calls
        c["tx_packets"] = c.get("tx_packets", 0) + 1
        c["tx_bytes"] = c.get("tx_bytes", 0) + len(frame)

    # -- receiving ------------------------------------------------------------------------------
    def receive(self, now_s: float) -> list[Datagram]:
        """Everything waiting on the transport (after uplink faults), plus delayed datagrams due."""
        out: list[Datagram] = []
        c = self.counters
        up = self._up
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                got = self.transport.recv()
            except OSError:
                c.add("rx_errors")
                continue
            if got is None:
                break
            c.add("rx_datagrams")
            c.add("rx_bytes", len(got[0]))
            if up is None:
                out.append(got)
            else:
                out.extend(up.submit(got, now_s))
        if up is not None:
            out.extend(up.due(now_s))
        return out

    def release_due(self, now_s: float) -> list[Datagram]:
        """Delayed traffic due now: downlink frames are sent, uplink ones returned for handling."""
        if self._down is not None:
            for data, addr in self._down.due(now_s):
                self._sendto(data, addr)
        return [] if self._up is None else self._up.due(now_s)

    def next_release_s(self) -> float:
        t = math.inf
        if self._down is not None:
            t = min(t, self._down.next_release_s())
        if self._up is not None:
            t = min(t, self._up.next_release_s())
        return t
