"""A signed flight whose autopilot restarts after 70 s: the restarted autopilot takes the daemon's
signed frames again, and the daemon names the restart and holds.

MAVLink 2 signing refuses a frame whose timestamp is more than a minute behind the receiver's
clock once its stream is new (an autopilot that restarted has no memory of the stream): a daemon
whose signature timestamps did not follow the wall clock (pymavlink adds one a frame) was taken
for a replayer after a minute of flight. The signing window is a wall-clock minute, so the
flight is flown at the wall clock's pace and the simulator killed (SIGKILL) after 70 s of it.
README's single-vehicle flight: ``etmav sim`` with its vehicle on the ground, ``etmav fly
--vehicle left``, both with one new key. ``python -m pytest -s tests/test_restart_signed.py``
prints how soon the daemon heard the restarted autopilot, from when it holds its port again
(starting its Python process takes a loaded machine a second or more: not the daemon's time).
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from datetime import datetime
from pathlib import Path

import pytest

from etmav.core.child import python_module
from etmav.core.ports import reserve_offset, udp_port_holder
from etmav.mav.signing import write_key
from tests.conditions import wait_for

pytestmark = [pytest.mark.sitl, pytest.mark.long]

REPO = Path(__file__).resolve().parents[1]
RESTART_AFTER_S = 70.0
#: how soon after its restart the daemon must hear the autopilot again (issue's figure)
HEARD_WITHIN_S = 1.0


def _progress_phase(path: Path) -> str | None:
    try:
        return str(json.loads(path.read_text()).get("phase"))
    except (OSError, ValueError):
        return None


def _log_time(line: str) -> float:
    """The local wall time (s since the epoch) of a log line ``YYYY-mm-dd HH:MM:SS,mmm ...``."""
    stamp = datetime.strptime(line[:23], "%Y-%m-%d %H:%M:%S,%f")
    return stamp.timestamp()


def test_an_autopilot_restarted_after_70_s_takes_the_signed_daemon_again(tmp_path: Path) -> None:
    key = tmp_path / "k.key"
    write_key(key)
    with reserve_offset(1) as ports:
        k = ports.offset
        sim = ["sim", "--vehicles", "1", "--port-offset", str(k), "--no-gcs"]
        sim += ["--signing-key", str(key), "--log-level", "WARNING"]
        fly = python_module("etmav", "fly", "--connect", f"udpin:127.0.0.1:{14540 + k}")
        fly += ["--config", "docking", "--vehicle", "left", "--signing-key", str(key)]
        fly += ["--duration", str(RESTART_AFTER_S + 30.0), "--out", str(tmp_path / "out"), "-v"]
        first = subprocess.Popen(python_module("etmav", *sim), stdout=subprocess.DEVNULL)
        log = (tmp_path / "fly.log").open("w")
        daemon = subprocess.Popen(fly, stdout=log, stderr=subprocess.STDOUT, text=True)
        second = None
        try:
            progress = tmp_path / "out" / "left.progress.json"
            wait_for(lambda: _progress_phase(progress) == "flying", 60.0, "the flight started")
            started = time.monotonic()
            with pytest.raises(subprocess.TimeoutExpired):  # the experiment: 70 s of flight
                daemon.wait(max(0.0, RESTART_AFTER_S - (time.monotonic() - started)))
            first.kill()
            first.wait()
            second = subprocess.Popen(
                python_module("etmav", *sim, "--summary", str(tmp_path / "sim2.json")),
                stdout=subprocess.DEVNULL,
            )
            # the autopilot began once it holds its port (a loaded machine takes a second or
            # more to start a Python process: not the daemon's time to hear it)
            wait_for(lambda: udp_port_holder(14580 + k) is not None, 30.0, "the new autopilot up")
            restarted = time.time()
            code = daemon.wait(120)
            second.terminate()  # writes its summary on the way out
            second.wait(30)
        finally:
            log.close()
            for p in (first, daemon, second):
                if p is not None and p.poll() is None:
                    p.kill()
                    p.wait()
    text = (tmp_path / "fly.log").read_text()
    back = [ln for ln in text.splitlines() if re.search(r"phase waiting -> configure", ln)]
    assert back, text[-3000:]
    heard_after_s = _log_time(back[-1]) - restarted
    print(f"\nthe daemon heard the restarted autopilot {heard_after_s:.2f} s after it began")
    assert heard_after_s < HEARD_WITHIN_S, text[-3000:]
    counters = json.loads((tmp_path / "sim2.json").read_text())["vehicles"][0]["counters"]
    refused = {k: v for k, v in counters.items() if "replay" in k or "bad_sig" in k}
    refused |= {k: v for k, v in counters.items() if k == "rx_unsigned"}
    assert counters.get("rx_signed", 0) > 0 and not any(refused.values()), counters
    told = re.findall(r"failsafe (\w+): ", text)
    assert told and told[0] == "autopilot_restarted", told  # named, and the vehicle held
    assert code == 1, text[-3000:]
