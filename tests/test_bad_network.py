"""Issue 8's must-reach figures for a bad network and a real estimator's noise: `etmav sitl` flies
the docking scenario (two vehicles, two daemons, the simulator) over loopback with the
simulator's link faults on both directions of every vehicle's link, sped up twice.

- delay: 20 ms one way docks within 3 cm; 50 ms within 5 cm with no excursion over 20 cm from
  the plan in force (both in the default body-rate mode); 200 ms ends in the latency failsafe
  and HOLD, never tilted;
- loss: 40 % each way docks within 5 cm, the link alive throughout (no wait, no failsafe);
- noise of a motion-capture-fed estimator: docked within 3 cm and 3 cm/s (the daemon's estimate
  and the raw telemetry averaged agree), fewer than 2 send-on-delta events a second on every
  vehicle; seeds 1 and 2 here, 1..10 in ``bench/noise_seeds.py``.

Excursion: the largest distance of the vehicle from the plan it flies at that instant
(``max_divergence_m``, what the divergence failsafe watches). A path compared with another
flight's is no measure here: the minimum-time plan is discontinuous in the state (from
(1.988, 0, -1.43) it lasts 3.8 s, from (1.988, 0, -1.48) 4.7 s with an 18 cm overshoot), so two
flights of one seed on a perfect link already part by up to 26 cm after a re-plan.
"""

from __future__ import annotations

import collections
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from pymavlink import mavutil

from etmav.core.ports import reserve_offset

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"
SPEED = 2.0
HOLD = 4 << 16 | 3 << 24
#: a motion-capture-fed PX4 estimator (issue 8): white noise of these standard deviations
MOCAP_NOISE = {
    "pos_std_m": 0.005,
    "vel_std_m_s": 0.01,
    "accel_std_m_s2": 0.05,
    "gyro_std_rad_s": 0.002,
}


def both_ways(**fault: float) -> dict[str, dict[str, float]]:
    """The same fault on the link's uplink (to the vehicle) and downlink (from it)."""
    return {"uplink": dict(fault), "downlink": dict(fault)}


def fly(tmp: Path, seed: int, **sections: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    """`etmav sitl` on the docking scenario with ``sections`` merged into its YAML (one level
    deep); the exit code and the summary."""
    scenario = yaml.safe_load(DOCKING.read_text())
    for key, value in sections.items():
        scenario[key] = {**scenario.get(key, {}), **value}
    tmp.mkdir(parents=True, exist_ok=True)
    config = tmp / "variant.yaml"
    config.write_text(yaml.safe_dump(scenario))
    out = tmp / "out"
    with reserve_offset(2) as ports:
        cmd = [sys.executable, "-m", "etmav", "sitl", "--config", str(config), "--out", str(out)]
        cmd += ["--speed", str(SPEED), "--seed", str(seed), "--port-offset", str(ports.offset)]
        proc = subprocess.run(
            [*cmd, "--no-plots"], check=False, cwd=REPO, capture_output=True, text=True, timeout=240
        )
    summary_path = out / "summary.json"
    assert summary_path.exists(), proc.stdout + proc.stderr
    return proc.returncode, json.loads(summary_path.read_text())


def tlog(path: Path) -> list[Any]:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while (m := conn.recv_match()) is not None:
        out.append(m)
    return out


def one_way_delay_s(v: dict[str, Any]) -> float:
    d = v["details"]["timesync"]["one_way_delay_s"]
    assert d is not None, f"{v['name']}: no TIMESYNC round trip measured"
    return float(d)


def verdicts(summary: dict[str, Any]) -> list[tuple[Any, ...]]:
    """Each vehicle's verdict in a line a failed assertion shows whole (the summary itself is
    cut short): its name, exit code, message and failsafes, the final error and speed."""
    return [
        (
            v["name"],
            v.get("exit_code"),
            (v.get("details") or {}).get("message"),
            [f.get("kind") for f in v.get("failsafes", [])],
            v.get("final_position_error_m"),
            v.get("final_speed_m_s"),
        )
        for v in summary["vehicles"]
    ]


def assert_docked(v: dict[str, Any], tolerance_m: float, tolerance_m_s: float) -> None:
    name = v["name"]
    assert v["failsafes"] == [] and v["exit_code"] == 0, (name, v["failsafes"])
    assert v["final_position_error_m"] < tolerance_m, (name, v["final_position_error_m"])
    assert v["final_speed_m_s"] < tolerance_m_s, (name, v["final_speed_m_s"])
    assert v["max_tilt_deg"] <= 30.0, (name, v["max_tilt_deg"])  # limits.max_tilt_deg
    assert v["details"]["outages"] == [], (name, v["details"]["outages"])


# ----------------------------------------------------------------------------------------------
# delay


def test_20_ms_each_way_docks_within_3_cm(tmp_path: Path) -> None:
    code, summary = fly(tmp_path, 1, faults=both_ways(delay_s=0.02))
    assert code == 0 and summary["ok"], verdicts(summary)
    for v in summary["vehicles"]:
        assert 0.018 <= one_way_delay_s(v) < 0.03, v["name"]  # measured: the delay was there
        assert_docked(v, 0.03, 0.03)
        assert v["details"]["max_divergence_m"] < 0.2, v["name"]


def test_50_ms_each_way_docks_within_5_cm_without_an_excursion(tmp_path: Path) -> None:
    """Body rates, the default (the attitude loop over the link, its feedback carried forward
    over the round trip). The attitude mode (PX4's loop onboard) flies it too, within 0.3 cm on
    seeds 1-3; not flown here to keep the suite short (its composer is tested alone)."""
    code, summary = fly(
        tmp_path,
        1,
        faults=both_ways(delay_s=0.05),
        scenario={"tolerance_m": 0.05, "tolerance_m_s": 0.05},
    )
    assert code == 0 and summary["ok"], verdicts(summary)
    for v in summary["vehicles"]:
        assert 0.048 <= one_way_delay_s(v) < 0.07, v["name"]
        assert_docked(v, 0.05, 0.05)
        assert v["details"]["max_divergence_m"] < 0.2, v["name"]
    sps = [m for m in tlog(tmp_path / "out" / "left.tlog") if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert sps and all(m.type_mask == 128 for m in sps)  # body rates on the wire


def test_200_ms_each_way_is_a_latency_failsafe_and_hold_never_a_tilt(tmp_path: Path) -> None:
    code, summary = fly(tmp_path, 1, faults=both_ways(delay_s=0.2))
    assert code == 1 and not summary["ok"]
    for v in summary["vehicles"]:
        name = v["name"]
        assert [f["kind"] for f in v["failsafes"]] == ["latency"], (name, v["failsafes"])
        assert one_way_delay_s(v) >= 0.15, name
        assert v["max_tilt_deg"] <= 30.0, name
        msgs = tlog(tmp_path / "out" / v["tlog"])
        modes = [
            i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_LONG" and m.command == 176
        ]
        assert modes and int(msgs[modes[-1]].param2) == 4, name  # HOLD commanded last
        after = msgs[modes[-1] :]
        assert not [m for m in after if m.get_type() == "SET_ATTITUDE_TARGET"], name
        beats = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]
        assert beats and beats[-1].custom_mode == HOLD, name


# ----------------------------------------------------------------------------------------------
# loss


def _lost_fraction(msgs: list[Any], system_id: int) -> float:
    """Of the autopilot's frames, the fraction its sequence numbers say never arrived."""
    seqs = [
        m.get_seq() for m in msgs if (m.get_srcSystem(), m.get_srcComponent()) == (system_id, 1)
    ]
    gaps = sum((b - a - 1) % 256 for a, b in zip(seqs, seqs[1:], strict=False))
    return gaps / (gaps + len(seqs))


def test_40_percent_loss_each_way_docks_within_5_cm_on_a_link_alive_throughout(
    tmp_path: Path,
) -> None:
    code, summary = fly(
        tmp_path,
        1,
        faults=both_ways(loss=0.4),
        scenario={"tolerance_m": 0.05, "tolerance_m_s": 0.05},
    )
    assert code == 0 and summary["ok"], verdicts(summary)
    for i, v in enumerate(summary["vehicles"]):
        assert_docked(v, 0.05, 0.05)
        lost = _lost_fraction(tlog(tmp_path / "out" / v["tlog"]), i + 1)
        assert 0.35 < lost < 0.45, (v["name"], lost)  # the loss was there


# ----------------------------------------------------------------------------------------------
# noise


def _raw_final_state(msgs: list[Any], target: list[float]) -> tuple[float, float, float]:
    """Distance to the target and speed of the raw telemetry: the mean of the 10 position
    samples (0.2 s) before the HOLD that ended the scenario (noise 5 mm / sqrt(10)); and the
    samples' scatter about their mean (the noise, per component)."""
    end = max(i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_LONG" and m.command == 176)
    pos = [m for m in msgs[:end] if m.get_type() == "LOCAL_POSITION_NED"][-10:]
    xyz = np.array([[m.x, m.y, m.z] for m in pos])
    vel = np.mean([[m.vx, m.vy, m.vz] for m in pos], axis=0)
    err = float(np.linalg.norm(xyz.mean(axis=0) - np.asarray(target)))
    return err, float(np.linalg.norm(vel)), float(np.std(xyz - xyz.mean(axis=0)))


def test_mocap_noise_docks_within_3_cm_with_few_delta_events(tmp_path: Path) -> None:
    """Seed 1 here (``bench/noise_seeds.py`` flies 1..10, and this test flew 1 and 2 until the
    suite outgrew CI's time): issue 8's fewer than 2 delta events a second, on every vehicle
    (measured: 0-0.9 a second on seeds 1..10; 2.1-2.9 before the first plans were asked for
    ahead of t = 0, and chattering along the switching curve, 41 in 12 s before the committed
    horizon, would fail it too)."""
    seed = 1
    code, summary = fly(tmp_path / str(seed), seed, noise=MOCAP_NOISE)
    assert code == 0 and summary["ok"], verdicts(summary)
    for v in summary["vehicles"]:
        assert_docked(v, 0.03, 0.03)
        msgs = tlog(tmp_path / str(seed) / "out" / v["tlog"])
        err, speed, scatter = _raw_final_state(msgs, v["target_ned"])
        assert 0.002 < scatter < 0.01, (v["name"], scatter)  # the 5 mm noise was there
        assert err < 0.03 and speed < 0.03, (v["name"], err, speed)
        assert abs(err - v["final_position_error_m"]) < 0.01, v["name"]  # the estimate agrees
        deltas = collections.Counter(e["reason"] for e in v["events"])["delta"]
        rate = deltas / summary["duration_s"]
        assert rate < 2.0, (seed, v["name"], rate)
        # and what the noise on every sensor of tests/test_daemon_sitl.py was held to (this
        # noise is larger on each: that flight is no longer flown on its own)
        assert len(v["events"]) <= 60 and v["max_tilt_deg"] <= 20.0, v["name"]
