"""What ``etmav sitl`` shows while it flies: every vehicle's phase, its distance to the target
and its speed, read from the daemons' progress files (``NAME.progress.json``, written whole about
once a second). On a terminal one line is redrawn in place; elsewhere (a pipe, a CI log) a plain
line is printed whenever what it says changed, at most once a second."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

#: how often the line is drawn (s of the wall clock)
EVERY_S = 1.0


def describe(name: str, progress: dict[str, Any] | None) -> str:
    """One vehicle's part of the line: "left flying, 0.82 m to go at 0.31 m/s"."""
    if progress is None:
        return f"{name} starting"
    text = f"{name} {progress.get('phase', '?')}"
    dist, speed = progress.get("target_error_m"), progress.get("speed_m_s")
    if isinstance(dist, (int, float)):
        text += f", {dist:.2f} m to go"
        if isinstance(speed, (int, float)):
            text += f" at {speed:.2f} m/s"
    return text


def read_progress(path: Path) -> dict[str, Any] | None:
    """A daemon's progress file (None until it wrote one; it is replaced whole, never torn)."""
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


class ProgressLine:
    """Call :meth:`tick` often; it draws at most every ``EVERY_S`` and :meth:`close` ends the
    line (a terminal's redrawn line gets its newline)."""

    def __init__(
        self, out: Path, names: list[str], stream: IO[str], wall: Callable[[], float]
    ) -> None:
        self.out, self.names, self.stream, self.wall = out, names, stream, wall
        self.tty = stream.isatty()
        self.start = wall()
        self._next = self.start
        self._said = ""
        self._width = 0

    def tick(self) -> None:
        now = self.wall()
        if now < self._next:
            return
        self._next = now + EVERY_S
        parts = [describe(n, read_progress(self.out / f"{n}.progress.json")) for n in self.names]
        body = "; ".join(parts)
        if self.tty:
            line = f"{now - self.start:5.0f} s  {body}"
            self.stream.write("\r" + line.ljust(self._width))
            self._width = len(line)
        elif body != self._said:
            self.stream.write(f"{now - self.start:5.1f} s  {body}\n")
        self._said = body
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
