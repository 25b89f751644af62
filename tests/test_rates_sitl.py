"""``etmav rates`` counts what pymavlink counts on tlogs that other programs wrote while connected
to the simulator over loopback UDP: MAVProxy's ``--logfile``, pymavlink's ``mavutil`` with a
logfile, and the daemon's (``etmav sitl``); and its losses are those of pymavlink's mavloss.py."""

from __future__ import annotations

import collections
import os
import re
import selectors
import shutil
import signal
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from etmav.tools.rates import analyse, definitions
from tests import tlog_factory as tf

pytestmark = pytest.mark.sitl

DEFS, _ = definitions("all")
GCS_SEND = 14550  # the simulator's ground-station link sends here (+ offset)


def _etmav(*args: str) -> list[str]:
    return [sys.executable, "-m", "etmav", *args]


def _script(name: str) -> list[str]:
    """A console script of this environment (pymavlink's tools, MAVProxy), run by its Python."""
    here = Path(sys.executable).parent / name
    found = here if here.exists() else shutil.which(name)
    if found is None:
        pytest.fail(f"{name} is not installed: pip install -e '.[test]'")
    return [sys.executable, str(found)]


def _mavloss(path: Path) -> dict[tuple[int, int], tuple[int, int]]:
    """pymavlink's mavloss.py table: (system, component) -> (packets, lost)."""
    out = subprocess.run(
        [*_script("mavloss.py"), "--dialect", "all", str(path)],
        capture_output=True,
        text=True,
        check=True,
        timeout=120,
        env={**os.environ, "MAVLINK20": "1"},
    ).stdout
    rows = re.findall(r"^\s+(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+[\d.]+%$", out, re.MULTILINE)
    return {(int(s), int(c)): (int(n), int(lost)) for s, c, n, lost in rows}


def _assert_like_pymavlink(path: Path) -> None:
    oracle = tf.pymavlink_reads(path, "all")
    a = analyse(path, DEFS)
    ours = collections.Counter(
        {(DEFS.name(k[0]), k[1], k[2]): s.count for k, s in a.stats.streams.items()}
    )
    assert sum(ours.values()) > 100
    assert ours == oracle.counts
    assert a.stats.bad == oracle.bad
    senders = {k: (s.count, s.lost) for k, s in a.stats.senders.items()}
    assert senders == oracle.senders == _mavloss(path)


@contextmanager
def _simulator(offset: int) -> Iterator[subprocess.Popen[bytes]]:
    sim = subprocess.Popen(
        _etmav("sim", "--vehicles", "1", "--port-offset", str(offset)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        yield sim
    finally:
        sim.terminate()
        sim.wait(timeout=20)


def _wait_for_line(proc: subprocess.Popen[bytes], pattern: str, timeout: float) -> str:
    """Read ``proc``'s stdout until a line matches (blocking on the pipe, with a deadline)."""
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    seen = []
    while (left := deadline - time.monotonic()) > 0:
        if not sel.select(left):
            break
        line = proc.stdout.readline().decode(errors="replace")
        if not line:
            break
        seen.append(line)
        if re.search(pattern, line):
            return line
    raise AssertionError(f"no line matching {pattern!r} within {timeout} s: {''.join(seen)}")


def test_mavproxy_tlog(tmp_path: Path, port_offset: int) -> None:
    log = tmp_path / "mavproxy.tlog"
    with _simulator(port_offset):
        mp = subprocess.Popen(
            [
                *_script("mavproxy.py"),
                "--master",
                f"udpin:127.0.0.1:{GCS_SEND + port_offset}",
                "--logfile",
                str(log),
                "--daemon",
                "--non-interactive",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=tmp_path,
            # line by line through the pipe: a block-buffered MAVProxy holds its last lines back
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        try:
            # MAVProxy has all the vehicle's parameters: seconds of telemetry in its log by then
            _wait_for_line(mp, r"Received \d+ parameters", timeout=60)
        finally:
            mp.send_signal(signal.SIGINT)
            try:
                mp.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                mp.kill()
                mp.communicate()
    _assert_like_pymavlink(log)


def test_pymavlink_tlogs(tmp_path: Path, port_offset: int) -> None:
    """pymavlink records the simulator's telemetry as its tools do (a ``mavlogfile`` writer, the
    stamp of each received message before its frame), and mavlogdump.py -o writes it again."""
    log = tmp_path / "pymavlink.tlog"
    with _simulator(port_offset), tf.pymavlink_dialect("all"):
        conn: Any = mavutil.mavlink_connection(f"udpin:127.0.0.1:{GCS_SEND + port_offset}")
        writer: Any = mavutil.mavlogfile(str(log), write=True)
        try:
            got = 0
            deadline = time.monotonic() + 60
            while got < 600 and time.monotonic() < deadline:
                msg = conn.recv_match(blocking=True, timeout=1.0)
                if msg is not None and msg.get_type() != "BAD_DATA":
                    writer.write(struct.pack(">Q", int(msg._timestamp * 1e6)) + msg.get_msgbuf())
                    got += 1
        finally:
            writer.close()
            conn.close()
    assert got == 600
    _assert_like_pymavlink(log)
    again = tmp_path / "mavlogdump.tlog"
    subprocess.run(
        [*_script("mavlogdump.py"), "--quiet", "--dialect", "all", "-o", str(again), str(log)],
        check=True,
        timeout=120,
        capture_output=True,
        env={**os.environ, "MAVLINK20": "1"},
    )
    _assert_like_pymavlink(again)


def test_daemon_tlogs(tmp_path: Path, port_offset: int) -> None:
    out = tmp_path / "sitl"
    # speed 2: at 4 the simulator and two daemons outrun two cores (the link's delay grew to
    # 295 ms one way on the vehicles' clocks, a latency failsafe; measured)
    cmd = _etmav("sitl", "--out", str(out), "--no-plots", "--speed", "2")
    proc = subprocess.run(
        [*cmd, "--port-offset", str(port_offset)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    tlogs = sorted(out.glob("*.tlog"))
    assert len(tlogs) == 2
    for path in tlogs:
        _assert_like_pymavlink(path)
        a = analyse(path, DEFS)
        assert (245, 191) in a.stats.senders  # the daemon's frames: the 'out' direction
