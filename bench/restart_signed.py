"""A signed flight whose autopilot restarts after more than a minute: is the daemon's signing
accepted again, and is the restart told for what it is?

    python bench/restart_signed.py [--restart-after 75]

Flies README's single-vehicle flight (`etmav sim` with its vehicle on the ground, `etmav fly
--vehicle left`), both signed with one new key, at the wall clock's pace (the signing window is a
wall-clock minute). After ``--restart-after`` seconds the simulator is killed (SIGKILL) and
started again: a new boot, its clock from 0, its signing streams new. Prints how long after the
restart the daemon heard it, how the flight ended, and how many of the daemon's signed frames
the restarted autopilot took and refused. Before the daemon's signature timestamps followed the
wall clock (1 a frame, 15 ms over a 24 s flight), the restarted autopilot refused every one as a
replay. Nothing is asserted: the figures are printed, and the exit status is 0 only when the
restarted autopilot refused none and the daemon named the restart.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from etmav.core.child import exit_on_stop_signals, python_module
from etmav.core.ports import reserve_offset
from etmav.mav.signing import write_key


def main() -> int:
    exit_on_stop_signals()  # SIGTERM, SIGHUP: every process it started stopped, exit 4
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--restart-after", type=float, default=75.0, help="wall seconds (default 75)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp, reserve_offset(1) as ports:
        work = Path(tmp)
        key = work / "k.key"
        write_key(key)
        k = ports.offset
        sim = ["sim", "--vehicles", "1", "--port-offset", str(k), "--no-gcs"]
        sim += ["--signing-key", str(key), "--log-level", "WARNING"]
        fly = python_module("etmav", "fly", "--connect", f"udpin:127.0.0.1:{14540 + k}")
        fly += ["--config", "docking", "--vehicle", "left", "--signing-key", str(key)]
        fly += ["--duration", str(args.restart_after + 30.0), "--out", str(work / "out"), "-v"]
        first = subprocess.Popen(python_module("etmav", *sim), stdout=subprocess.DEVNULL)
        daemon = subprocess.Popen(fly, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        second = None
        try:
            start = time.monotonic()
            while time.monotonic() - start < args.restart_after and daemon.poll() is None:
                time.sleep(0.1)  # the experiment's own pace: a restart after so long
            first.kill()
            first.wait()
            restarted = time.time()
            second = subprocess.Popen(
                python_module("etmav", *sim, "--summary", str(work / "sim2.json")),
                stdout=subprocess.DEVNULL,
            )
            out, _ = daemon.communicate(timeout=120)
        finally:
            for p in (first, daemon, second):
                if p is not None and p.poll() is None:
                    p.terminate()
                    p.wait(15)
        summary = json.loads((work / "sim2.json").read_text())
    return _report(out, restarted, daemon.returncode, summary)


def _report(log: str, restarted: float, code: int, summary: dict[str, object]) -> int:
    back = re.search(r"^(\S+ \S+) .*phase waiting -> configure", log, re.MULTILINE)
    told = re.search(r"failsafe (\w+): (.*)$", log, re.MULTILINE)
    if back is not None:
        heard = time.mktime(time.strptime(back.group(1).split(",")[0], "%Y-%m-%d %H:%M:%S"))
        heard += int(back.group(1).split(",")[1]) / 1000.0
        print(f"the daemon heard the restarted autopilot {heard - restarted:.2f} s after it began")
    vehicle = summary["vehicles"][0]  # type: ignore[index]
    counters = vehicle["counters"]
    took = counters.get("rx_signed", 0)
    refused = {
        k: v for k, v in counters.items() if "replay" in k or "bad_sig" in k or "unsigned" in k
    }
    print(f"the restarted autopilot took {took} signed frames; refused: {refused or 'none'}")
    print(f"the flight ended: {told.group(1) + ': ' + told.group(2) if told else 'no failsafe'}")
    print(f"etmav fly exit {code}")
    ok = took > 0 and not refused and told is not None
    return 0 if ok and told.group(1) == "autopilot_restarted" else 1


if __name__ == "__main__":
    raise SystemExit(main())
