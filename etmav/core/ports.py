"""Blocks of loopback UDP ports for runs side by side (parallel tests, several ``etmav sitl``).

PX4 SITL puts vehicle i's ports at fixed bases plus i (14540, 14580, 14550, 18570); a run of N
vehicles shifted by an offset K uses base + K .. base + K + N - 1. :func:`reserve_offset` hands
out such a K: an exclusive ``flock`` on a file named after it in a shared directory, held until
the :class:`PortReservation` is closed or the process ends. No socket is bound to probe, so
there is no probe-then-release race between etmav's own processes; a port held by a program
outside etmav still shows as a bind error when the run starts.
"""

from __future__ import annotations

import errno
import fcntl
import os
import random
import tempfile
from pathlib import Path
from types import TracebackType
from typing import IO

#: Offsets handed out: multiples of OFFSET_STEP in [OFFSET_MIN, OFFSET_MAX), so that the
#: shifted ports stay clear of the unshifted ones and below Linux's ephemeral range (32768 and
#: up: a port the kernel hands any socket bound to port 0, or sending unbound; with offsets up
#: to 40000 a run's port was once such a socket's in a test process, and the run refused it).
#: The highest base, 18570, plus 14000 and a fleet stays below 32768.
OFFSET_MIN = 1000
OFFSET_MAX = 14000
OFFSET_STEP = 20


class PortReservation:
    """An offset K held for this process; :meth:`close` gives it back."""

    def __init__(self, offset: int, handle: IO[bytes]) -> None:
        self.offset = offset
        self._handle: IO[bytes] | None = handle

    def close(self) -> None:
        if self._handle is not None:
            fcntl.flock(self._handle, fcntl.LOCK_UN)
            self._handle.close()
            self._handle = None

    def __enter__(self) -> PortReservation:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def _directory() -> Path:
    d = Path(os.environ.get("ETMAV_PORT_LOCKS", Path(tempfile.gettempdir()) / "etmav-ports"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def reserve_offset(width: int = 1, below: int = OFFSET_MAX) -> PortReservation:
    """An offset K (< ``below``) whose ``width`` consecutive ports above every base no other
    etmav process holds. ``width`` (the vehicles of the run) must fit in one step of
    OFFSET_STEP."""
    if not 1 <= width <= OFFSET_STEP:
        raise ValueError(f"width must be in 1..{OFFSET_STEP}, got {width}")
    candidates = list(range(OFFSET_MIN, min(below, OFFSET_MAX), OFFSET_STEP))
    random.Random(os.getpid()).shuffle(candidates)
    directory = _directory()
    for k in candidates:
        handle = open(directory / f"{k}.lock", "ab")  # noqa: SIM115 - held by the reservation
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        return PortReservation(k, handle)
    raise RuntimeError(f"every port offset in {directory} is held by another etmav process")


def udp_port_holder(port: int, proc: Path = Path("/proc")) -> str | None:
    """Who holds UDP ``port`` on this machine, for an error message: "pid 1234: python -m sim
    ..." (None when nobody holds it, or the table cannot be read: not on Linux). Read
    from the kernel's socket table (``/proc/net/udp``, ``udp6``) and the processes' descriptors;
    nothing is bound or sent."""
    inodes = set()
    for table in ("udp", "udp6"):
        try:
            lines = (proc / "net" / table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            cols = line.split()
            if len(cols) > 9 and int(cols[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{cols[9]}]")
    if not inodes:
        return None
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fds = list((entry / "fd").iterdir())
            if any(os.readlink(fd) in inodes for fd in fds):
                return _describe(proc, entry.name)
        except OSError:
            continue
    return "a process this user cannot see"


def _describe(proc: Path, pid: str) -> str:
    """ "pid N: its command line"; a multiprocessing worker is told with its parent's (its own
    says only that it was spawned)."""
    command = _command_line(proc, pid)
    if "multiprocessing" in command:
        stat = (proc / pid / "stat").read_text()
        parent = stat[stat.rindex(")") + 2 :].split()[1]
        return f"pid {pid}, a worker of pid {parent}: {_command_line(proc, parent)}"
    return f"pid {pid}: {command}"


def _command_line(proc: Path, pid: str) -> str:
    argv = (proc / pid / "cmdline").read_bytes().split(b"\0")
    return " ".join(b" ".join(argv).decode(errors="replace").split())[:160]


def bind_error(host: str, port: int, exc: OSError) -> str:
    """The one line a failed bind is told in: the address, the reason, and who holds it."""
    text = f"cannot bind {host}:{port}: {exc.strerror or exc}"
    if exc.errno == errno.EADDRINUSE:
        holder = udp_port_holder(port)
        text += f" (held by {holder})" if holder else ""
    return text
