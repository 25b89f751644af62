"""Benchmark: ``etmav rates`` on a 200 MB tlog against pymavlink's ``mavlogdump.py`` reading it.

The tlog is made here by repeating a real one: a daemon's ``left.tlog`` from ``etmav sitl`` (flown
first, about 10 s) or ``--tlog FILE``. Its records are found by pymavlink (``mavutil``, not by the
code under test) and written again and again with their stamps shifted, each copy starting
where the previous one ended, so time grows through the file as in one long flight.

Both readers run as child processes on the same file in this run: ``etmav rates FILE --json
/dev/null --no-progress`` and ``mavlogdump.py --quiet --dialect all FILE`` (pymavlink decoding
every record, printing nothing: its cheapest full read). Printed: each one's wall time, their
ratio (goal, issue 10: ``etmav rates`` at least 10x faster) and the peak resident memory of the
``etmav rates`` process from ``os.wait4``'s rusage (goal: under 200 MB); and whether etmav's
message count equals the repetitions times pymavlink's count of the original.

    python bench/rates.py                      # fly a sitl, 200 MB
    python bench/rates.py --tlog out/sitl/left.tlog --mb 50

Exit status 1 when a goal is missed.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from etmav.core.child import exit_on_stop_signals

GOAL_RATIO = 10.0
GOAL_PEAK_MB = 200.0


def _fly(out: Path) -> Path:
    """A real daemon tlog: one ``etmav sitl`` run on its own port offset."""
    from etmav.core.ports import reserve_offset

    with reserve_offset(8) as r:
        cmd = [sys.executable, "-m", "etmav", "sitl", "--out", str(out), "--no-plots"]
        cmd += ["--speed", "4"]
        subprocess.run([*cmd, "--port-offset", str(r.offset)], check=True, capture_output=True)
    return out / "left.tlog"


def _records(path: Path) -> tuple[list[int], list[bytes]]:
    """Stamps (us) and frames of every record, as pymavlink reads them."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="all")
    stamps, frames = [], []
    while (msg := log.recv_msg()) is not None:
        if msg.get_type() != "BAD_DATA":
            stamps.append(int(round(msg._timestamp * 1e6)))
            frames.append(bytes(msg.get_msgbuf()))
    return stamps, frames


def make_big(base: Path, out: Path, megabytes: float) -> tuple[int, int]:
    """Write ``base``'s records repeated into ``out`` until it has ``megabytes`` MB; returns
    (repetitions, messages per repetition)."""
    stamps, frames = _records(base)
    first = stamps[0]
    period = stamps[-1] - first + 20_000  # the next copy starts 20 ms after the last record
    template = b"".join(struct.pack(">Q", 0) + f for f in frames)
    offsets = np.cumsum([0] + [8 + len(f) for f in frames[:-1]])
    rel = np.asarray(stamps, dtype=np.int64) - first
    reps = max(1, int(megabytes * 1e6 // len(template)))
    buf = np.frombuffer(template, dtype=np.uint8).copy()
    with open(out, "wb") as f:
        for k in range(reps):
            shifted = (rel + first + k * period).astype(">u8").view(np.uint8).reshape(-1, 8)
            for j in range(8):
                buf[offsets + j] = shifted[:, j]
            f.write(buf.tobytes())
    return reps, len(frames)


def _script(name: str) -> list[str]:
    """A console script of this environment, run by this Python."""
    here = Path(sys.executable).parent / name
    return [sys.executable, str(here if here.exists() else shutil.which(name) or name)]


def _child(cmd: list[str]) -> tuple[float, float, int, bytes]:
    """Wall time (s) and peak RSS (MB) of one child process, its exit status and stdout."""
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    assert p.stdout is not None
    out = p.stdout.read()
    _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    return time.perf_counter() - t0, usage.ru_maxrss / 1024.0, p.returncode, out


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tlog", type=Path, help="the real tlog to repeat (default: fly one)")
    parser.add_argument("--mb", type=float, default=200.0, help="size of the big tlog (MB)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="etmav-bench-rates-") as tmp:
        work = Path(tmp)
        base = args.tlog or _fly(work / "sitl")
        big = work / "big.tlog"
        reps, per_rep = make_big(base, big, args.mb)
        size_mb = big.stat().st_size / 1e6
        print(f"{big.name}: {size_mb:.1f} MB, {reps} copies of {base} ({per_rep} messages each)")
        json_out = work / "rates.json"
        rates = [sys.executable, "-m", "etmav", "rates", str(big), "--json", str(json_out)]
        ours_s, peak_mb, rc, _ = _child([*rates, "--no-progress"])
        if rc != 0:
            print(f"etmav rates failed with exit status {rc}", file=sys.stderr)
            return 1
        messages = json.loads(json_out.read_text())["files"][0]["messages"]
        os.environ["MAVLINK20"] = "1"
        dump = [*_script("mavlogdump.py"), "--quiet", "--dialect", "all", str(big)]
        theirs_s, their_peak, rc2, _ = _child(dump)
    ratio = theirs_s / ours_s
    print(f"etmav rates:   {ours_s:7.2f} s, peak RSS {peak_mb:6.1f} MB, {messages} messages")
    print(f"mavlogdump.py: {theirs_s:7.2f} s, peak RSS {their_peak:6.1f} MB (exit {rc2})")
    print(f"ratio {ratio:.1f}x (goal >= {GOAL_RATIO:g}x); peak {peak_mb:.1f} MB (goal < 200 MB)")
    print(f"counts: {messages} == {reps} x {per_rep}: {messages == reps * per_rep}")
    ok = ratio >= GOAL_RATIO and peak_mb < GOAL_PEAK_MB and messages == reps * per_rep
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
