"""Result files, written whole or not at all: a temporary file beside the target, flushed to the
disk (fsync), then renamed over it, so a reader, a crash or a full disk leaves the previous file
or none, never half of one and never an empty one. A failure names the path and removes the
temporary file."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from etmav.core.errors import EtmavError


class FileWriteError(EtmavError, OSError):
    """A result file could not be written; ``path`` says which."""

    def __init__(self, path: Path, exc: OSError) -> None:
        self.path = path
        super().__init__(exc.errno, f"cannot write {path}: {exc.strerror or exc}")

    def __str__(self) -> str:
        return str(self.args[1])


def write_text_atomic(path: str | Path, text: str) -> None:
    """Replace ``path`` by ``text`` (UTF-8) atomically; FileWriteError if it cannot be."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:  # a full disk, or a signal's exception mid-write: no leftover
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(exc, OSError):
            raise FileWriteError(path, exc) from exc
        raise


#: A reserve's file name in its directory: ``.NAME.reserve`` (a run's own, whatever it left).
RESERVE_SUFFIX = ".reserve"


class SpaceReserve:
    """Space kept free on a disk for the files a run writes last (its summary, a flight's
    result): a file of ``nbytes`` allocated at the start (``.NAME.reserve`` in ``directory``)
    and removed just before they are written, so that a disk the run's logs and traces filled
    still takes them. Best effort: a disk too full for the reserve at the start goes without
    (:meth:`take` says False)."""

    def __init__(self, directory: str | Path, name: str, nbytes: int) -> None:
        self.path = Path(directory) / f".{name}{RESERVE_SUFFIX}"
        self.nbytes = int(nbytes)
        self.held = False

    def take(self) -> bool:
        """Allocate the reserve (its blocks, not a sparse file); False if the disk had no room."""
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.posix_fallocate(fd, 0, self.nbytes)
            finally:
                os.close(fd)
        except OSError:
            self.release()
            return False
        self.held = True
        return True

    def release(self) -> None:
        """Give the space back (nothing if it was never taken)."""
        with contextlib.suppress(OSError):
            self.path.unlink()
        self.held = False
