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
