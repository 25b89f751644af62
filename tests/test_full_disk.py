"""A disk that fills up, for real: a small tmpfs mounted in a user and mount namespace of this
test's own (``unshare --user --map-root-user --mount``; no privilege needed where the kernel
allows unprivileged user namespaces; where it does not, these tests say so and the injected
ENOSPC of tests/test_files.py stands in).

- a result file written over a full disk: the earlier file whole, no temporary left, the error
  naming the path;
- ``etmav sitl`` into a disk its tlogs and traces fill: every result file (NAME.json,
  summary.json) whole, from the room kept for them; the flight's verdict; a line per daemon
  whose writes failed;
- a disk too small even for that room: no result file empty, the lost results told
  (``no_result``), exit 1."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from etmav.core.ports import reserve_offset

pytestmark = pytest.mark.sitl

UNSHARE = shutil.which("unshare")


def _namespaces_allowed() -> bool:
    if UNSHARE is None:
        return False
    probe = subprocess.run(
        [UNSHARE, "--user", "--map-root-user", "--mount", "sh", "-c",
         "mount -t tmpfs -o size=16k tmpfs /mnt"],
        capture_output=True,
        check=False,
        timeout=30,
    )  # fmt: skip
    return probe.returncode == 0


ALLOWED = _namespaces_allowed()
needs_tmpfs = pytest.mark.skipif(
    not ALLOWED,
    reason="no unprivileged user namespaces here: the injected full disk (tests/test_files.py) "
    "stands in",
)


def _on_tmpfs(size: str, mount: Path, command: str, keep: Path) -> subprocess.CompletedProcess[str]:
    """``command`` (a shell line) with a tmpfs of ``size`` at ``mount``, whose contents are
    copied to ``keep`` afterwards (the mount ends with the namespace)."""
    mount.mkdir(parents=True, exist_ok=True)
    keep.mkdir(parents=True, exist_ok=True)
    script = (
        f"mount -t tmpfs -o size={size} tmpfs {mount} || exit 99; "
        f"{command}; code=$?; cp -a {mount}/. {keep}/; exit $code"
    )
    assert UNSHARE is not None
    return subprocess.run(
        [UNSHARE, "--user", "--map-root-user", "--mount", "sh", "-c", script],
        capture_output=True,
        text=True,
        check=False,
        timeout=240,
    )


WRITE_OVER_FULL = r"""
import json, os, sys
from pathlib import Path
from etmav.core.files import FileWriteError, write_text_atomic
d = Path(sys.argv[1])
write_text_atomic(d / "summary.json", '{"old": 1}\n')
fd = os.open(d / "filler", os.O_WRONLY | os.O_CREAT)  # the disk filled by something else
try:
    while True:
        os.write(fd, b"x" * 512)
except OSError:
    pass
os.close(fd)
try:
    write_text_atomic(d / "summary.json", json.dumps({"new": "y" * 20000}))
    error = None
except FileWriteError as exc:
    error = str(exc)
print(json.dumps({"error": error, "names": sorted(os.listdir(d))}))
"""


@needs_tmpfs
def test_a_result_written_over_a_full_disk_leaves_the_earlier_file_whole(tmp_path: Path) -> None:
    mount, keep = tmp_path / "mnt", tmp_path / "kept"
    script = tmp_path / "write.py"
    script.write_text(WRITE_OVER_FULL)
    done = _on_tmpfs("64k", mount, f"{sys.executable} {script} {mount}", keep)
    assert done.returncode == 0, done.stderr
    seen = json.loads(done.stdout)
    assert seen["error"] == f"cannot write {mount}/summary.json: No space left on device"
    assert seen["names"] == ["filler", "summary.json"]  # no temporary left behind
    assert (keep / "summary.json").read_text() == '{"old": 1}\n'


def _sitl(out: Path, offset: int) -> str:
    cmd = [sys.executable, "-m", "etmav", "sitl", "--out", str(out), "--speed", "2"]
    return " ".join([*cmd, "--port-offset", str(offset)])


@needs_tmpfs
def test_a_run_whose_disk_fills_up_keeps_every_result_whole_and_says_what_is_lost(
    tmp_path: Path,
) -> None:
    mount, keep = tmp_path / "mnt", tmp_path / "kept"
    with reserve_offset(2) as ports:
        done = _on_tmpfs("600k", mount, _sitl(mount / "out", ports.offset), keep)
    said = done.stdout + done.stderr
    assert done.returncode == 0, said  # both docked: the verdict is the flights'
    out = keep / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and [v["docked"] for v in summary["vehicles"]] == [True, True]
    for v in summary["vehicles"]:
        result = json.loads((out / f"{v['name']}.json").read_text())  # whole: it parses
        assert result["file_write_errors"] > 0  # the tlog and trace hit the full disk
        assert f"{v['name']}: {result['file_write_errors']} file writes failed" in said
    assert not list(out.glob(".*reserve")) and not list(out.glob("*.tmp"))  # room given back
    for p in out.glob("*.json"):
        assert p.stat().st_size > 0, p


@needs_tmpfs
def test_a_disk_too_small_for_the_results_tells_them_lost_and_fails(tmp_path: Path) -> None:
    mount, keep = tmp_path / "mnt", tmp_path / "kept"
    with reserve_offset(2) as ports:
        done = _on_tmpfs("200k", mount, _sitl(mount / "out", ports.offset), keep)
    said = done.stdout + done.stderr
    assert done.returncode == 1, said  # nothing this run can vouch for
    assert "Traceback" not in said
    out = keep / "out"
    for p in out.glob("*.json"):
        assert p.stat().st_size > 0, p  # a result is whole or absent, never empty
    summary = json.loads((out / "summary.json").read_text())  # its own room: written whole
    assert not summary["ok"]
    for v in summary["vehicles"]:
        kinds = [f["kind"] for f in v["failsafes"]]
        assert kinds == ["no_result"] or (out / f"{v['name']}.json").exists(), v
