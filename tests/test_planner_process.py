"""The planner in a process of its own (``etmav planner``), the daemons its clients over UDP:

- docking as in process (each vehicle within 3 cm), the message counts on both ends of the plan
  link equal, every message in the planner's files;
- the planner killed mid-flight (SIGKILL): no failsafe, no gap in the setpoint stream longer than
  two periods, each vehicle within 5 cm of its target, the outage in the daemon's result;
- the radio channel: queueing delay measured, reports and plans all accounted.
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from etmav.core.ports import reserve_offset
from etmav.core.scenario import load_scenario
from etmav.mav.signing import derive_key, read_key
from etmav.tools.sitl_run import PLANNER_PORT
from tests.conditions import wait_for

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"
SPEED = 2.0


def _etmav(*args: str) -> list[str]:
    return [sys.executable, "-m", "etmav", *args]


def _sitl(out: Path, offset: int, *extra: str, speed: float = SPEED) -> list[str]:
    cmd = _etmav("sitl", "--config", str(DOCKING), "--out", str(out), "--speed", str(speed))
    return cmd + ["--port-offset", str(offset), "--no-plots", "--seed", "2", *extra]


def _max_setpoint_gap_s(trace: Path, start: float = 0.0, end: float = np.inf) -> float:
    """The longest time between setpoints in the scenario, or in [start, end] of it (the trace
    has a row per setpoint)."""
    t = np.loadtxt(trace, delimiter=",", skiprows=1, usecols=0, ndmin=1)
    t = t[(t >= max(start, 0.0)) & (t <= end)]
    assert len(t) >= 3, (trace, start, end)
    return float(np.max(np.diff(t)))


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_planner_process_docks_and_both_ends_count_alike(tmp_path: Path) -> None:
    """Signed: each autopilot link and each plan link with its vehicle's own key, derived from
    the run's secret (which no process of the run is given); attacked meanwhile by a second
    process holding left's plan key (tests/plan_attacker.py: reports as right, for right,
    unsigned, of a stranger): none is accepted and both dock."""
    with reserve_offset(2) as ports:
        attack = [str(PLANNER_PORT + ports.offset), str(tmp_path / "left.plan.key"), "2000", "-"]
        attacker = subprocess.Popen(
            [sys.executable, str(Path(__file__).with_name("plan_attacker.py")), *attack, "60"],
            cwd=REPO,
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            proc = subprocess.run(
                _sitl(tmp_path, ports.offset, "--planner-process", "--signing"),
                check=False,
                cwd=REPO,
                capture_output=True,
                text=True,
                timeout=240,
            )
            assert attacker.wait(60) == 0
        finally:
            attacker.kill()
            attacker.wait()
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["planner"] == "process" and summary["ok"]
    refused = summary["planner_rejected"]
    assert set(refused) == {"bad_signature", "not_its_own", "unsigned", "unknown_vehicle"}, refused
    assert min(refused.values()) > 100, refused  # the attack went on while they flew
    rows = _rows(tmp_path / "messages.csv")
    for v in summary["vehicles"]:
        assert v["final_position_error_m"] < 0.03, v["name"]
        assert v["failsafes"] == []
        links = v["links"]
        daemon, planner = links["plan_daemon_side"], links["plan_planner_side"]
        assert daemon["reports_sent"] > 10
        # every report the daemon sent arrived; every plan the planner sent arrived
        assert daemon["reports_sent"] == planner["reports_received"]
        assert daemon["plans_received"] == planner["plans_sent"]
        assert planner["lost"] == planner["dropped"] == 0
        assert v["details"]["plan_link"]["rejected"] == {}
        mine = _rows(tmp_path / f"{v['name']}_messages.csv")
        assert len(mine) == links["plan"]["messages"]
        assert sum(int(r["wire_bytes"]) for r in mine) == links["plan"]["bytes"]
        # MAVLink 2 framing: 12 bytes around a payload of at least one byte
        assert min(int(r["wire_bytes"]) for r in mine) > 12
        assert links["setpoint"]["messages"] == v["setpoints_sent"]
    assert len(rows) == summary["links"]["plan"]["messages"]
    secret = read_key(tmp_path / "signing.key", "secret")
    keys = {
        v["name"]: read_key(tmp_path / f"{v['name']}.key", v["name"]) for v in summary["vehicles"]
    }
    assert keys == {name: derive_key(secret, name) for name in keys}
    plans = {name: read_key(tmp_path / f"{name}.plan.key", name) for name in keys}
    assert plans == {name: derive_key(secret, name, role="plan") for name in keys}
    assert len(set(keys.values()) | set(plans.values()) | {secret}) == 2 * len(keys) + 1
    for v in summary["vehicles"]:  # every autopilot frame verified with the vehicle's own key
        link = v["details"]["link"]
        assert link["signing"] is True and link["signed_in"] > 500, link


def test_planner_killed_mid_flight_the_vehicles_hold_with_lqr(tmp_path: Path) -> None:
    planner_out = tmp_path / "planner"
    names = [v.name for v in load_scenario(str(DOCKING)).vehicles]
    with reserve_offset(2) as ports:
        url = f"127.0.0.1:{PLANNER_PORT + ports.offset}"
        r, w = os.pipe()
        planner = subprocess.Popen(
            _etmav("planner", "--listen", f"udpin:{url}", "--config", str(DOCKING))
            + ["--out", str(planner_out), "--speed", "1.0", "--ready-fd", str(w)],
            cwd=REPO,
            pass_fds=(w,),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(w)
        try:
            assert os.read(r, 64) == b"ready\n"
            os.close(r)
            sitl = subprocess.Popen(
                _sitl(tmp_path / "out", ports.offset, "--planner", f"udpout:{url}", speed=1.0),
                cwd=REPO,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )

            def mid_flight() -> bool:  # both vehicles well into the scenario's events
                path = planner_out / "planner.json"
                if not path.exists():
                    return False
                per = json.loads(path.read_text())["vehicles"]
                return all(per.get(n, {}).get("report", {}).get("messages", 0) >= 12 for n in names)

            wait_for(mid_flight, 120, "both vehicles reporting")
            planner.send_signal(signal.SIGKILL)
            planner.wait(10)
            stdout, _ = sitl.communicate(timeout=240)
        finally:
            for p in (planner,):
                if p.poll() is None:
                    p.kill()
    assert sitl.returncode == 0, stdout
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    period_s = 1.0 / 50.0  # setpoint.rate_hz of the docking scenario
    for v in summary["vehicles"]:
        assert v["failsafes"] == [], v["name"]
        assert v["final_position_error_m"] < 0.05, v["name"]
        silent = v["details"]["planner_silent"]
        assert silent, f"{v['name']}: the outage is not in the result"
        assert {s["axis"] for s in silent} <= {"n", "e", "d"}
        trace = tmp_path / "out" / f"{v['name']}_trace.csv"
        # where the daemon took over with its own LQR hold: no setpoint missed (the trace's
        # times are the autopilot's time_boot_ms: 1 ms is their resolution)
        for hold in [h for h in silent if h["t"] is not None]:
            gap = _max_setpoint_gap_s(trace, hold["t"] - 0.1, hold["t"] + 0.1)
            assert gap <= 2 * period_s + 1e-3, f"{v['name']}: a gap of {gap:.4f} s at {hold}"
        # and over the whole flight well inside PX4's 2 Hz offboard minimum (a daemon starved
        # of the CPU by another test's flight beside it missed 5 setpoints once, 2.4 s after
        # the holds, measured: not the planner's doing)
        gap = _max_setpoint_gap_s(trace)
        assert gap <= 0.25, f"{v['name']}: a setpoint gap of {gap:.4f} s"


def test_radio_channel_queues_and_accounts_every_message(tmp_path: Path) -> None:
    with reserve_offset(2) as ports:
        proc = subprocess.run(
            _sitl(tmp_path, ports.offset, "--channel", "radio", "--policy", "priority"),
            check=False,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=240,
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary: dict[str, Any] = json.loads((tmp_path / "summary.json").read_text())
    assert summary["channel"] == "radio"
    assert summary["channel_config"]["policy"] == "priority"
    rows = _rows(tmp_path / "messages.csv")
    delays = [float(r["queue_delay_s"]) for r in rows if r["queue_delay_s"]]
    # the three axes' first reports of a vehicle leave together: one waits for the others
    assert max(delays) > 0.005
    assert summary["max_queue_delay_s"] == pytest.approx(max(delays), abs=1e-6)
    for r in rows:
        assert r["fate"] in ("delivered", "dropped", "lost")
        if r["fate"] == "delivered":
            sent, arrived = float(r["sent_s"]), float(r["delivered_s"])
            # the radio's time on air (bytes / capacity) and its latency, no sooner
            assert arrived - sent >= int(r["wire_bytes"]) / 5760.0 + 0.005 - 1e-6
    for v in summary["vehicles"]:
        assert v["final_position_error_m"] < 0.03, v["name"]
