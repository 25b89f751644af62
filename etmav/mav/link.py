"""A MAVLink link: a transport (:mod:`etmav.mav.transport`), the wire format
(:mod:`etmav.mav.wire`) and pymavlink's codec, every frame in and out copied to a .tlog.

Receiving: :meth:`Link.recv_one` reads one datagram (or what a serial port has), cuts it into
frames (a stream goes through :class:`~etmav.mav.wire.StreamFramer`), decodes the hot samples
leanly into frozen values (:data:`~etmav.mav.wire.LEAN_IDS`, unsigned links only), messages in
``wanted_ids`` through pymavlink, and only logs the rest. Every rejected frame is counted by
reason in :attr:`Link.counters` (``wire``).

The peer: an ``udpin`` link sends nowhere until :meth:`Link.pin_peer` names the address of its
autopilot (the caller does so once, from a valid frame of the expected autopilot); from then on
datagrams from any other address are counted (``foreign_in``) and dropped, so that no other local
process can redirect the link. A ``udpout`` or serial link has its peer from the start.

Sending: :meth:`Link.send` takes a pymavlink message (commands, heartbeats);
:meth:`Link.send_values` the hot setpoint as values in wire order, through the path chosen once
when the link is built: lean (:func:`~etmav.mav.wire.encode_v2`, no message object) or, with
signing on, pymavlink's signed send.
"""

from __future__ import annotations

import select
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from etmav.core import clock
from etmav.mav import wire
from etmav.mav.counters import LinkCounters
from etmav.mav.signing import REPLAYED, Verifier, follow_clock, sign_with
from etmav.mav.tlog import TlogWriter
from etmav.mav.transport import Transport, open_transport
from etmav.mav.url import parse_url

#: MAV_COMP_ID_ONBOARD_COMPUTER: the component id MAVLink reserves for a companion computer.
COMPANION_COMPONENT_ID = 191
#: Our default system id: MAVSDK's ground-station id is 245; a companion may share the
#: vehicle's id, but a distinct one keeps the tlog readable.
COMPANION_SYSTEM_ID = 245
#: Senders whose sequence numbers are followed (a flood of forged ids must not grow memory).
MAX_SENDERS = 64


class _Sink:
    """pymavlink's 'file': what it writes goes out through the link."""

    def __init__(self, write: Callable[[bytes], None]) -> None:
        self.write = write


class Link:
    """One MAVLink connection; ``mav`` is its pymavlink codec (``link.mav.heartbeat_encode``)."""

    def __init__(
        self,
        url: str,
        *,
        system_id: int = COMPANION_SYSTEM_ID,
        component_id: int = COMPANION_COMPONENT_ID,
        tlog: TlogWriter | None = None,
        wanted_ids: frozenset[int] | None = None,
        lean: bool = True,
        signing: tuple[bytes, int, float] | None = None,
        wall_clock: Callable[[], float] = clock.wall_time,
    ) -> None:
        """``wanted_ids``: the message ids decoded by pymavlink (None: all); the others are
        logged and counted only. ``lean``: decode the hot samples with the wire module.
        ``signing``: (key, link id, Unix time now): sign everything sent, accept only frames
        signed with the key and newer than their stream (:mod:`etmav.mav.signing`), each
        frame's timestamp at least ``wall_clock()``'s (Unix seconds)."""
        self.url = url
        self._wall_clock = wall_clock
        self.endpoint = parse_url(url)
        self.tlog = tlog
        self.counters = LinkCounters()
        self.mav = mavlink.MAVLink(
            _Sink(self._write), srcSystem=system_id, srcComponent=component_id
        )
        self.mav.robust_parsing = True
        self._decoder = wire.Decoder()  # its own codec: it never checks signatures
        self._verifier: Verifier | None = None
        self._wanted = wanted_ids
        self._lean = lean
        self.transport: Transport = open_transport(self.endpoint)
        self._framer = None if self.transport.datagrams else wire.StreamFramer()
        # a socket's descriptor never changes: epoll, registered once, has the least to do on
        # a wake-up (a serial port's is reopened, so select is asked afresh each time)
        self._epoll: Any = None
        if self.transport.datagrams and hasattr(select, "epoll"):
            self._epoll = select.epoll()
            self._epoll.register(self.transport.fileno(), select.EPOLLIN)
        self._pinned = self.transport.peer is not None
        #: a signed link's peer's link id (its stream), learned with the peer: frames signed
        #: for another link of the same autopilot (its ground-station link, replayed) are refused
        self._link_id: int | None = None
        self._verified_link_id: int | None = None
        self._last_seq: dict[tuple[int, int], int] = {}
        self.send_values: Callable[[wire.MessageSpec, tuple[Any, ...]], None] = self._send_lean
        if signing is not None:  # the send path is chosen here, once
            key, link_id, now_unix_s = signing
            sign_with(self.mav, key, link_id, now_unix_s)
            self._verifier = Verifier(key, now_unix_s)
            self.send_values = self._send_signed
            self.counters.signing = True

    # -- transport ------------------------------------------------------------------------------
    def fileno(self) -> int:
        return self.transport.fileno()

    @property
    def local_port(self) -> int:
        return int(self.transport.local_port)  # type: ignore[union-attr]

    @property
    def peer(self) -> tuple[str, int] | None:
        return self.transport.peer

    @property
    def rx_stamp_s(self) -> float | None:
        """Kernel arrival time (s since the epoch) of the newest datagram, None if unknown."""
        return self.transport.rx_stamp_s

    @property
    def kernel_stamps(self) -> bool:
        return self.transport.kernel_stamps

    @property
    def last_sender(self) -> tuple[str, int] | None:
        """Where the newest datagram came from."""
        return self.transport.last_sender

    def pin_peer(self, address: tuple[str, int]) -> None:
        """Send only to ``address`` and accept datagrams only from it, from now on."""
        if not self._pinned:
            self.transport.peer = address
            self._pinned = True
            self._link_id = self._verified_link_id

    def wait(self, timeout_s: float) -> bool:
        """Block until something can be read or ``timeout_s`` passed. True if readable."""
        if self._epoll is not None:
            return bool(self._epoll.poll(max(0.0, timeout_s)))
        r, _, _ = select.select([self], [], [], max(0.0, timeout_s))
        return bool(r)

    def release(self) -> None:
        """Let go of the line now (the socket or the serial port closed: nothing more queues up
        unread in it, and the port is free for the next program); the tlog stays open for what
        is still to be written. Safe to call again."""
        if self._epoll is not None:
            self._epoll.close()
        self.transport.close()

    @property
    def signing_timestamp(self) -> int | None:
        """The newest signature timestamp sent (10 us units since 2015; None: unsigned)."""
        return int(self.mav.signing.timestamp) if self.counters.signing else None

    def sign_from(self, stamp: int) -> None:
        """Sign from ``stamp`` on at the least: the newest one an earlier run of this daemon
        sent (kept in its progress file), so that a clock set back between the runs does not
        make the autopilot take the new frames for replays. Never back."""
        if self.counters.signing:
            self.mav.signing.timestamp = max(int(self.mav.signing.timestamp), int(stamp))

    def close(self) -> None:
        self.release()
        if self.tlog is not None:
            self.tlog.close()

    # -- sending --------------------------------------------------------------------------------
    def _write(self, frame: bytes) -> None:
        if not self.transport.write(frame):
            self.counters.dropped_out += 1
            return
        c = self.counters
        c.packets_out += 1
        c.bytes_out += len(frame)
        if self.tlog is not None:
            self.tlog.write(frame)

    def send(self, msg: Any) -> None:
        """Encode and send one pymavlink message (signed when signing is set up)."""
        if self._verifier is not None:
            follow_clock(self.mav, self._wall_clock())
        self.mav.send(msg)

    def _send_lean(self, s: wire.MessageSpec, values: tuple[Any, ...]) -> None:
        mav = self.mav
        frame = wire.encode_v2(s, values, mav.seq, mav.srcSystem, mav.srcComponent)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(frame)
        self._write(frame)

    def _send_signed(self, s: wire.MessageSpec, values: tuple[Any, ...]) -> None:
        follow_clock(self.mav, self._wall_clock())
        self.mav.send(s.message_class(**s.by_name(values)))

    @property
    def signed(self) -> bool:
        return self._verifier is not None

    # -- receiving ------------------------------------------------------------------------------
    def recv_one(self) -> list[Any] | None:
        """The messages of the next datagram (non-blocking), None when nothing is waiting: lean
        sample values (:data:`wire.Sample`) and pymavlink messages, in arrival order.

        One datagram at a time, so that a caller can answer the first sample of a burst before
        the rest is even parsed.
        """
        chunk = self.transport.read()
        if chunk is None:
            return None
        c = self.counters
        c.reads_in += 1
        c.bytes_in += len(chunk)
        if self._framer is not None:
            frames = self._stream_frames(chunk)
        else:
            if self._pinned and self.transport.last_sender != self.transport.peer:
                c.foreign_in += 1
                return []
            frames, problems = wire.split_datagram(chunk)
            for p in problems:
                c.wire.count(p)
        out: list[Any] = []
        for frame in frames:
            m = self._frame(frame)
            if m is not None:
                out.append(m)
        return out

    def _stream_frames(self, chunk: bytes) -> list[bytes]:
        framer, c = self._framer, self.counters
        assert framer is not None
        frames = framer.feed(chunk)
        c.junk_bytes_in += framer.junk_bytes
        c.wire.rejections["bad_crc"] += framer.bad_frames
        framer.junk_bytes = framer.bad_frames = 0
        return frames

    def _sequence(self, frame: bytes) -> None:
        """Count the frames missing before this one in its sender's sequence."""
        v2 = frame[0] == wire.STX_V2
        sender = (frame[5], frame[6]) if v2 else (frame[3], frame[4])
        seq = frame[4] if v2 else frame[2]
        last = self._last_seq.get(sender)
        if last is not None:
            gap = (seq - last - 1) % 256
            if gap != 255:  # 255: the same number again, a duplicate
                self.counters.lost_in += gap
        if last is not None or len(self._last_seq) < MAX_SENDERS:
            self._last_seq[sender] = seq

    def _frame(self, frame: bytes) -> Any:
        c = self.counters
        if self._verifier is not None:
            rejection = self._unverified(frame, self._verifier)
            if rejection is not None:
                c.wire.count(rejection)
                if rejection == "bad_signature" and len(frame) > 6:
                    c.bad_signature_from = frame[5] if frame[0] == wire.STX_V2 else frame[3]
                return None
        try:
            m = wire.decode_lean(frame, signed=self._verifier is not None) if self._lean else None
            if m is None:
                if self._wanted is not None and wire.message_id(frame) not in self._wanted:
                    self._sequence(frame)
                    c.skipped_in += 1
                    if self.tlog is not None:
                        self.tlog.write(frame)
                    return None
                m = self._decoder.decode(frame)
            else:
                c.wire.lean += 1
        except wire.FrameError as exc:
            c.wire.count(exc.reason)
            return None
        c.frames_in += 1
        c.wire.frames += 1
        self._sequence(frame)
        if frame[2] & wire.IFLAG_SIGNED and frame[0] == wire.STX_V2:  # wire.is_signed, inline
            c.signed_in += 1
        if self.tlog is not None:
            self.tlog.write(frame)
        return m

    def _unverified(self, frame: bytes, verifier: Verifier) -> str | None:
        """Why a frame is refused on a signed link (None: it verifies): unsigned, a bad
        signature, a replay, or signed for another of the peer's links than the one its peer
        was learned on."""
        if not wire.is_signed(frame):
            return "unsigned"
        link_id = frame[-13]
        if self._link_id is not None and link_id != self._link_id:
            return "other_link"
        verdict = verifier.verdict(frame)
        if verdict is not None:
            return "replayed" if verdict == REPLAYED else "bad_signature"
        self._verified_link_id = link_id
        if self._pinned and self._link_id is None:
            self._link_id = link_id  # a peer known from the start: its first verified frame
        return None

    def recv(self) -> list[Any]:
        """Every complete message that has arrived (non-blocking)."""
        out: list[Any] = []
        while (msgs := self.recv_one()) is not None:
            out.extend(msgs)
        return out
