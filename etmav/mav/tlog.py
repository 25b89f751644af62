"""The standard MAVLink telemetry log (.tlog): each packet as an 8-byte big-endian timestamp
(microseconds since the Unix epoch) followed by the raw MAVLink frame, in and out interleaved.

pymavlink (``mavutil.mavlink_connection("x.tlog")``, mavlogdump.py, MAVExplorer) and QGroundControl
read this format.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, Self

from etmav.core import clock, file_worker
from etmav.core.file_worker import FileWorker

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only .tlog. ``wall_time`` gives seconds since the epoch (injected for tests).

    :meth:`write` only stamps the frame and queues it (a caller on a latency-critical path pays
    a clock read and an append); the queue is packed into bytes at :meth:`drain` (a caller's
    quiet time), at :meth:`flush` and :meth:`close`, and by itself every ``QUEUE_FRAMES`` frames,
    and those go into the file on a file thread
    (:class:`~etmav.core.file_worker.FileWorker`: a disk that stalls never stalls the caller), so
    nothing is lost and the order stays the order of the calls. :meth:`wait`: until it is all in
    the file; :meth:`close` waits."""

    QUEUE_FRAMES = 256

    def __init__(
        self,
        path: str | Path,
        wall_time: Callable[[], float] = clock.wall_time,
        *,
        append: bool = False,
        files: FileWorker | None = None,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # closed in close()
        self._file: BinaryIO | None = open(self.path, "ab" if append else "wb")  # noqa: SIM115
        self._wall_time = wall_time
        self._worker = files if files is not None else file_worker.shared()
        self._last_us = 0
        self._queue: list[tuple[float, bytes]] = []
        self.packets = 0
        self.bytes = 0

    def write(self, frame: bytes) -> None:
        if self._file is None:
            return
        q = self._queue
        q.append((self._wall_time(), frame if type(frame) is bytes else bytes(frame)))
        self.packets += 1
        self.bytes += len(frame)
        if len(q) >= self.QUEUE_FRAMES:
            self.drain()

    def drain(self) -> None:
        """The queued frames into the file (its buffer)."""
        q, f = self._queue, self._file
        if not q or f is None:
            return
        last = self._last_us
        chunks = []
        for t, frame in q:
            # Strictly increasing stamps keep tools that sort by time from reordering in and out.
            last = max(int(t * 1e6), last + 1)
            chunks.append(_STAMP.pack(last))
            chunks.append(frame)
        self._last_us = last
        q.clear()
        self._worker.submit(functools.partial(f.write, b"".join(chunks)))

    def flush(self) -> None:
        """Everything queued, on its way into the file (and out of Python's buffer)."""
        if self._file is not None:
            self.drain()
            self._worker.submit(self._file.flush)

    def wait(self) -> None:
        """Until everything written so far is in the file."""
        self._worker.wait()

    def close(self) -> None:
        if self._file is not None:
            self.drain()
            self._worker.submit(self._file.close)
            self._file = None
            self._worker.wait()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
