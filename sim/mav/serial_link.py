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
"""

from __future__ import annotations

import contextlib
import os
import termios
import tty
from collections import deque
from collections.abc import Callable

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
        self, fd: int, baud: int, clock: Callable[[], float], counters: Counts | None = None
    ) -> None:
        if baud <= 0:
            raise ValueError(f"baud must be > 0, got {baud}")
        self.fd = fd
        self.bytes_per_s = baud / BITS_PER_BYTE
        self.clock = clock
        self.counters = counters if counters is not None else Counts()
        self.framer = StreamFramer()
        self._queue: deque[bytes] = deque()
        self._queued = 0
        self._line_free_at = clock()  # when the line has sent everything written so far

    # -- out -------------------------------------------------------------------------------------
    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        if (self._queued + len(data)) / self.bytes_per_s > MAX_QUEUE_S:
            self.counters.add("tx_overflow")
            return
        if not self._queue:
            self._line_free_at = max(self._line_free_at, self.clock())  # an idle line starts now
        self._queue.append(data)
        self._queued += len(data)
        self.flush()

    def flush(self) -> None:
        """Hand the line everything it would have started sending by now (plus a FIFO's worth);
        the rest waits for the next call. The line runs on while bytes wait, so a late call
        catches up with what it carried meanwhile."""
        now = self.clock()
        while self._queue and self._line_free_at <= now + FIFO_S:
            data = self._queue[0]
            try:
                written = os.write(self.fd, data)
            except BlockingIOError:
                return
            except OSError:  # nobody on the other end of the pty yet, or it went away
                self.counters.add("tx_errors")
                written = len(data)
            self._line_free_at += written / self.bytes_per_s
            self._queued -= written
            if written < len(data):
                self._queue[0] = data[written:]
                return
            self._queue.popleft()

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
            frames.extend(self.framer.feed(chunk))
        junk = self.framer.junk_bytes
        if junk:
            self.counters.add("rx_junk_bytes", junk)
            self.framer.junk_bytes = 0
        return (b"".join(frames), SERIAL_PEER) if frames else None

    def fileno(self) -> int:
        return self.fd

    def close(self) -> None:
        with contextlib.suppress(OSError):
            os.close(self.fd)


def stream_rate_scale(
    rates_hz: dict[int, float], frame_bytes: dict[int, int], line_bytes_per_s: float, speed: float
) -> float:
    """The factor (<= 1) by which every stream but HEARTBEAT slows so that the profile fits
    :data:`LINE_SHARE` of the line, at ``speed`` times real time (the line is wall-clocked)."""
    wanted = speed * sum(hz * frame_bytes[msg_id] for msg_id, hz in rates_hz.items())
    budget = LINE_SHARE * line_bytes_per_s
    return 1.0 if wanted <= budget else budget / wanted
