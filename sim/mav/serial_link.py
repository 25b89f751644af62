"""A vehicle's link on a serial line: a tty (a real port, one end of a pair) or a pseudo-terminal
the simulator creates, as PX4's TELEM2 to a companion computer.

A serial line carries a byte stream, not datagrams: incoming bytes go through
:class:`etmav.mav.wire.StreamFramer` (frames split across reads, noise between frames, a false
start resynchronised), and the frames it completes are handed on as one "datagram" from the
line's one peer, :data:`SERIAL_PEER`. Outgoing bytes leave no faster than the line carries them:
``baud / 10`` bytes a second (8N1: a start bit, 8 data bits, a stop bit), paced on the wall clock
as a UART is; a frame that would wait longer than :data:`MAX_QUEUE_S` in the send queue is
dropped and counted (``tx_overflow``), as a UART's buffer overflows. A pty has no line rate of its
own, so this is the only limit there. Like PX4 on a slow link, the vehicle slows its streams
(all but HEARTBEAT) to what the line carries (:func:`stream_rate_scale`).

A noisy line (:class:`LineNoise`): each byte on the line, both ways, is corrupted with a given
probability (XOR with a random non-zero byte, so that it changes), seeded. What leaves is counted
per frame (``tx_corrupted_frames``, ``tx_corrupted_bytes``, out of ``tx_line_frames``: the frames
put on the line), what
arrives per byte (``rx_corrupted_bytes``); the framer's rejections as ``rx_bad_frames`` (candidates
whose checksum failed) and ``rx_junk_bytes``.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import select
import termios
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

from etmav.mav.wire import StreamFramer
from sim.counts import Counts

SERIAL_PEER = ("serial", 0)
BITS_PER_BYTE = 10  # 8N1
MAX_QUEUE_S = 0.25  # wall seconds of line time the send queue may hold
FIFO_S = 0.002  # bytes are handed to the line while it has at most this much left to send
#: Streams are slowed so that they fill at most this share of the line (PX4 scales its stream
#: rates to the link's data rate likewise: Mavlink::update_rate_mult), leaving room for replies.
LINE_SHARE = 0.7
READ_CHUNK = 4096
BAUD_RATES = {
    57600: termios.B57600,
    115200: termios.B115200,
    230400: termios.B230400,
    460800: termios.B460800,
    921600: termios.B921600,
}


@dataclass(frozen=True)
class LineNoise:
    """Each byte on the line corrupted with ``probability`` (in [0, 0.5]), drawn from ``seed``."""

    probability: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.probability <= 0.5:
            raise ValueError(f"probability must be in [0, 0.5], got {self.probability!r}")


class ByteCorrupter:
    """Corrupts bytes at a rate, drawing the gap to the next corrupted byte (geometric) rather
    than one number per byte."""

    def __init__(self, probability: float, rng: random.Random) -> None:
        self._p = probability
        self._rng = rng
        self._skip = self._gap()

    def _gap(self) -> int:
        if self._p <= 0.0:
            return -1  # never
        u = 1.0 - self._rng.random()  # in (0, 1]
        return int(math.log(u) / math.log1p(-self._p))

    def apply(self, data: bytes) -> tuple[bytes, int]:
        """``data`` with its share of corrupted bytes, and how many were corrupted."""
        if self._skip < 0 or self._skip >= len(data):
            if self._skip >= 0:
                self._skip -= len(data)
            return data, 0
        out = bytearray(data)
        hits, i = 0, self._skip
        while i < len(out):
            out[i] ^= self._rng.randrange(1, 256)
            hits += 1
            i += 1 + self._gap()
        self._skip = i - len(out)
        return bytes(out), hits


def open_pty() -> tuple[int, str]:
    """A new pseudo-terminal in raw mode: (the simulator's end, the path clients open)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    os.close(slave)  # the client opens it by path; the master stays readable meanwhile
    os.set_blocking(master, False)
    return master, path


def open_tty(path: str, baud: int) -> int:
    """An existing tty (a serial port, one end of a socat pair) in raw mode at ``baud``."""
    if baud not in BAUD_RATES:
        raise ValueError(f"baud must be one of {sorted(BAUD_RATES)}, got {baud}")
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    try:
        tty.setraw(fd)
        attrs = termios.tcgetattr(fd)
        attrs[4] = attrs[5] = BAUD_RATES[baud]  # ispeed, ospeed
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    except (OSError, termios.error):
        os.close(fd)
        raise
    return fd


class SerialTransport:
    """Byte-stream transport of a :class:`~sim.mav.link.Link`: frames in, paced bytes out."""

    def __init__(
        self,
        fd: int,
        baud: int,
        clock: Callable[[], float],
        counters: Counts | None = None,
        noise: LineNoise | None = None,
    ) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be > 0, got {baud}")
        self._tx_noise = self._rx_noise = None
        if noise is not None and noise.probability > 0:
            seed = f"serial-line-{noise.seed}"
            self._tx_noise = ByteCorrupter(noise.probability, random.Random(seed + "-tx"))
            self._rx_noise = ByteCorrupter(noise.probability, random.Random(seed + "-rx"))
        self.fd = fd
        self.bytes_per_s = baud / BITS_PER_BYTE
        self.clock = clock
        self.counters = counters if counters is not None else Counts()
        self.framer = StreamFramer()
        #: frames waiting for the line, with their corrupted bytes (-1: a remainder, counted)
        self._queue: deque[tuple[bytes, int]] = deque()
        self._poll: select.poll | None = None
        if _is_pty_master(fd):  # (a real port's POLLHUP is a lost carrier: not looked at)
            self._poll = select.poll()
            self._poll.register(fd, select.POLLOUT)
        self._queued = 0
        self._line_free_at = clock()  # when the line has sent everything written so far

    # -- out -------------------------------------------------------------------------------------
    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        if (self._queued + len(data)) / self.bytes_per_s > MAX_QUEUE_S:
            self.counters.add("tx_overflow")
            return
        if not self._queue:
            self._line_free_at = max(self._line_free_at, self.clock())  # an idle line starts now
        hits = 0
        if self._tx_noise is not None:
            data, hits = self._tx_noise.apply(data)
        self._queue.append((data, hits))
        self._queued += len(data)
        self.flush()

    def flush(self) -> None:
        """Hand the line everything it would have started sending by now (plus a FIFO's worth);
        the rest waits for the next call. The line runs on while bytes wait, so a late call
        catches up with what it carried meanwhile. With nobody at the other end (no client has
        the pty open) the bytes go nowhere, as a UART's do: dropped (``tx_unheard``), not kept
        for whoever opens the line later."""
        now = self.clock()
        if self._queue and self._unheard():
            self.counters.add("tx_unheard", len(self._queue))
            self._queue.clear()
            self._queued = 0
            self._line_free_at = now
            return
        while self._queue and self._line_free_at <= now + FIFO_S:
            data, hits = self._queue[0]
            try:
                written = os.write(self.fd, data)
            except BlockingIOError:
                return
            except OSError:  # the other end went away
                self.counters.add("tx_errors")
                written = len(data)
            if hits >= 0:  # a frame's first bytes are on the line
                self._count_frame(hits)
            self._line_free_at += written / self.bytes_per_s
            self._queued -= written
            if written < len(data):
                self._queue[0] = (data[written:], -1)
                return
            self._queue.popleft()

    def _count_frame(self, hits: int) -> None:
        c = self.counters
        c.add("tx_line_frames")
        if hits:
            c.add("tx_corrupted_frames")
            c.add("tx_corrupted_bytes", hits)

    def _unheard(self) -> bool:
        """Nobody has the other end open (a pty's master polls POLLHUP then)."""
        return bool(self._poll.poll(0)[0][1] & select.POLLHUP) if self._poll is not None else False

    # -- in --------------------------------------------------------------------------------------
    def recv(self) -> tuple[bytes, tuple[str, int]] | None:
        """The frames completed by the bytes waiting, as one datagram; None when none are."""
        self.flush()
        frames: list[bytes] = []
        while True:
            try:
                chunk = os.read(self.fd, READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:  # EIO: the client side of the pty is closed
                break
            if not chunk:
                break
            if self._rx_noise is not None:
                chunk, hits = self._rx_noise.apply(chunk)
                if hits:
                    self.counters.add("rx_corrupted_bytes", hits)
            frames.extend(self.framer.feed(chunk))
        framer = self.framer
        if framer.junk_bytes:
            self.counters.add("rx_junk_bytes", framer.junk_bytes)
            framer.junk_bytes = 0
        if framer.bad_frames:
            self.counters.add("rx_bad_frames", framer.bad_frames)
            framer.bad_frames = 0
        return (b"".join(frames), SERIAL_PEER) if frames else None

    def fileno(self) -> int:
        return self.fd

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


def _is_pty_master(fd: int) -> bool:
    try:
        return os.ttyname(fd) == "/dev/ptmx"
    except OSError:
        return False


def stream_rate_scale(
    rates_hz: dict[int, float], frame_bytes: dict[int, int], line_bytes_per_s: float, speed: float
) -> float:
    """The factor (<= 1) by which every stream but HEARTBEAT slows so that the profile fits
    :data:`LINE_SHARE` of the line, at ``speed`` times real time (the line is wall-clocked)."""
    wanted = speed * sum(hz * frame_bytes[msg_id] for msg_id, hz in rates_hz.items())
    budget = LINE_SHARE * line_bytes_per_s
    return 1.0 if wanted <= budget else budget / wanted
