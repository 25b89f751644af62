"""MAVProxy (PyPI ``mavproxy``), a client no one here wrote, driven through its command line: it
connects to the ground-station link, reads every parameter (first asking for
``@PARAM/param.pck`` over MAVLink FTP, which the simulator NAKs as PX4 does for a file it does not
have, so MAVProxy falls back to the parameter protocol at once instead of after an FTP
time-out), arms, takes off, changes modes by DO_SET_MODE (``long DO_SET_MODE``: MAVProxy's own
``mode`` command fails for PX4 modes in 1.8.x) and returns.
"""

from __future__ import annotations

import queue
import shutil
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from conftest import SimProcess

from sim.px4_params import PX4_PARAMS

pytestmark = [
    pytest.mark.sitl,
    pytest.mark.skipif(shutil.which("mavproxy.py") is None, reason="MAVProxy is not installed"),
]

#: MAVProxy's FTP client gives up on an unanswered request only after about ten retries; the
#: whole parameter download without it takes well under this.
FETCH_LIMIT_S = 3.0


class MavProxy:
    """``mavproxy.py`` with its stdin as our keyboard and its stdout read line by line."""

    def __init__(self, port: int, workdir: Path) -> None:
        self.proc = subprocess.Popen(
            [
                "mavproxy.py",
                f"--master=udpin:127.0.0.1:{port}",
                f"--state-basedir={workdir}",
                f"--logfile={workdir / 'mav.tlog'}",
            ],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            cwd=workdir,
            text=True,
            bufsize=1,
        )
        self.lines: queue.Queue[tuple[float, str]] = queue.Queue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put((time.monotonic(), line.rstrip()))

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(
        self, pred: Callable[[str], bool] | str, timeout_s: float = 10.0
    ) -> tuple[float, str]:
        """The first line (from now) that contains ``pred`` or satisfies it, and when it came."""
        test = (lambda s: pred in s) if isinstance(pred, str) else pred
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                t, line = self.lines.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                break
            self.seen.append(line)
            if test(line):
                return t, line
        tail = "\n".join(self.seen[-30:])
        raise AssertionError(f"MAVProxy never said {pred!r}; its last lines:\n{tail}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.send("exit")
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)


@pytest.fixture
def mavproxy(
    sim_process: Callable[..., SimProcess], tmp_path: Path
) -> Iterator[tuple[SimProcess, MavProxy]]:
    sim = sim_process(vehicles=1, speed=5.0)
    mp = MavProxy(sim.gcs_port(), tmp_path)
    try:
        yield sim, mp
    finally:
        mp.close()


def test_mavproxy_fetches_params_without_ftp_timeout_arms_takes_off_and_returns(
    mavproxy: tuple[SimProcess, MavProxy],
) -> None:
    sim, mp = mavproxy
    n = len(PX4_PARAMS)
    detected, _ = mp.expect("Detected vehicle 1:1", 20.0)
    got, line = mp.expect("parameters", 10.0)  # MAVProxy fetches on connect
    assert f"Received {n} parameters" in line
    assert got - detected < FETCH_LIMIT_S, f"parameters took {got - detected:.1f} s"
    mp.send("param fetch")
    asked, _ = mp.expect("Requested parameter list", 5.0)
    got, line = mp.expect("parameters", 10.0)
    assert f"Received {n} parameters" in line and got - asked < FETCH_LIMIT_S
    mp.send("param show MIS_TAKEOFF_ALT")
    mp.expect(lambda s: "MIS_TAKEOFF_ALT" in s and s.split()[-1] == "2.5", 5.0)

    mp.send("arm throttle")
    mp.expect("COMPONENT_ARM_DISARM: ACCEPTED", 5.0)
    mp.expect("ARMED", 5.0)
    watch = sim.client()  # the modes, read from the heartbeat on the onboard link

    def in_mode(main: int, sub: int) -> Callable[[Any], bool]:
        custom = (main << 16) | (sub << 24)
        return lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == custom

    mp.send("long DO_SET_MODE 1 4 2")  # PX4 AUTO.TAKEOFF
    mp.expect("DO_SET_MODE: ACCEPTED", 5.0)
    mp.expect("Using default takeoff altitude: 2.50 m", 5.0)
    mp.expect("Takeoff detected", 5.0)
    watch.wait(in_mode(4, 3), 20.0, what="Hold after the take-off")
    mp.send("long DO_SET_MODE 1 4 5")  # AUTO.RTL
    mp.expect("DO_SET_MODE: ACCEPTED", 5.0)
    mp.expect("RTL: start return at", 5.0)
    mp.expect("DISARMED", 40.0)  # landed at home, auto-disarmed
    # PX4: back to the last mode chosen that allows arming (Hold)
    watch.wait(in_mode(4, 3), 5.0, what="Hold after disarming")
    assert sim.proc.poll() is None
