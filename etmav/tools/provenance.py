"""Where a report comes from: the commit of the code that made it (when that code is a git
checkout) and the date, so that anyone can tell whether a kept report still describes the
code in front of them."""

from __future__ import annotations

import subprocess
import time
from pathlib import Path

from etmav.core.clock import wall_time

PACKAGE_DIR = Path(__file__).resolve().parents[1]


def commit(where: Path = PACKAGE_DIR) -> str:
    """The checkout's commit (``+dirty`` with changes not committed), or ``unknown`` when the
    code is not in a git checkout (an installed wheel) or git is missing."""
    try:
        head = _git(where, "rev-parse", "HEAD")
        dirty = _git(where, "status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if not head:
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _git(where: Path, *args: str) -> str:
    proc = subprocess.run(
        ["git", "-C", str(where), *args], capture_output=True, text=True, timeout=10, check=True
    )
    return proc.stdout.strip()


def utc_date(t: float | None = None) -> str:
    """The UTC date and time of ``t`` (default: now), ISO 8601 to the second."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(wall_time() if t is None else t))
