"""The standard MAVLink telemetry log (.tlog): each packet as an 8-byte big-endian timestamp
(microseconds since the Unix epoch) followed by the raw MAVLink frame, in and out interleaved.

pymavlink (``mavutil.mavlink_connection("x.tlog")``, mavlogdump.py, MAVExplorer) and QGroundControl
read this format.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, Self

from etmav.core import clock

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only .tlog. ``wall_time`` gives seconds since the epoch (injected for tests)."""

    def __init__(
        self,
        path: str | Path,
        wall_time: Callable[[], float] = clock.wall_time,
        *,
        append: bool = False,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # closed in close()
        self._file: BinaryIO | None = open(self.path, "ab" if append else "wb")  # noqa: SIM115
        self._wall_time = wall_time
        self._last_us = 0
        self.packets = 0
        self.bytes = 0

    def write(self, frame: bytes) -> None:
        if self._file is None:
            return
        # Strictly increasing stamps keep tools that sort by time from reordering in and out.
        us = max(int(self._wall_time() * 1e6), self._last_us + 1)
        self._last_us = us
        self._file.write(_STAMP.pack(us) + bytes(frame))
        self.packets += 1
        self.bytes += len(frame)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
