"""An output directory that a run owns: ``etmav sitl --out DIR`` removes nothing and overwrites
nothing that an etmav run did not write there.

A run lists what it wrote in ``DIR/.etmav-run.json`` (the manifest). The manifest is written when
the run starts, marked not complete, and again when the run ends, with every file the run wrote.
Whether DIR may be used:

- DIR is missing or empty: it is used.
- DIR holds only the files that a complete manifest lists (an earlier run's results): those
  files are removed (an earlier run's results must never be read as this run's), then DIR is
  used.
- DIR holds anything else: refused, with one line naming what is there, and nothing touched.
  "Anything else" means a file or folder that no manifest lists, or the files of a run that
  never finished (killed before its end; what it wrote is not known).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from etmav.core.errors import EtmavError
from etmav.core.files import write_text_atomic

MANIFEST = ".etmav-run.json"
#: Names shown in a refusal (the rest counted).
SHOWN = 3


class ForeignFilesError(EtmavError):
    """DIR holds files that no etmav run is known to have written."""


def claim(out: Path, tool: str, started_unix_s: float) -> None:
    """Make ``out`` this run's: see the module's rules. Raises ForeignFilesError (nothing
    touched) or EtmavError (not writable)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        entries = sorted(p.name for p in out.iterdir() if p.name != MANIFEST)
        earlier = _listed(out)
        foreign = [n for n in entries if earlier is None or n not in earlier]
        if foreign:
            raise ForeignFilesError(_refusal(out, foreign, earlier))
        for name in entries:
            (out / name).unlink()
        _write(out, tool, started_unix_s, None)
    except OSError as exc:
        raise EtmavError(f"cannot write into --out {out}: {exc.strerror or exc}") from exc


def seal(out: Path, tool: str, started_unix_s: float) -> list[str]:
    """The files of ``out`` that this run wrote, listed in the manifest as complete: the next
    run into ``out`` may remove them."""
    names = written_since(out, started_unix_s)
    _write(out, tool, started_unix_s, names)
    return names


def written_since(out: Path, started_unix_s: float) -> list[str]:
    """The files of ``out`` changed since the run started, by name (the manifest left out)."""
    names = []
    for path in sorted(out.iterdir()):
        try:
            if (
                path.name != MANIFEST
                and path.is_file()  # a folder is never listed: never removed by a later run
                # 2 s: a FAT file system's time stamps (claim left no older file to mistake)
                and path.stat().st_mtime >= started_unix_s - 2.0
            ):
                names.append(path.name)
        except OSError:
            continue
    return names


def _listed(out: Path) -> set[str] | None:
    """The files the manifest in ``out`` lists; None if there is none or its run never ended."""
    try:
        doc = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    files = doc.get("files") if isinstance(doc, dict) else None
    if not isinstance(files, list) or not doc.get("complete"):
        return None
    return {f for f in files if isinstance(f, str) and os.sep not in f and f not in ("", "..")}


def _refusal(out: Path, foreign: list[str], earlier: set[str] | None) -> str:
    shown = ", ".join(foreign[:SHOWN]) + (
        f" and {len(foreign) - SHOWN} more" if len(foreign) > SHOWN else ""
    )
    unfinished = earlier is None and (out / MANIFEST).exists()
    why = (
        "of an earlier run that never finished (what it wrote is not known)"
        if unfinished
        else "that no etmav run wrote there"
    )
    return (
        f"--out {out} holds files {why}: {shown}; nothing was removed: give an empty or new "
        "directory, or one that an earlier run wrote"
    )


def _write(out: Path, tool: str, started_unix_s: float, files: list[str] | None) -> None:
    doc = {
        "tool": tool,
        "started_unix_s": started_unix_s,
        "complete": files is not None,
        "files": files or [],
    }
    write_text_atomic(out / MANIFEST, json.dumps(doc, indent=1) + "\n")
