"""Issue 18's figures, a representative subset (the matrix is ``bench/robustness.py``): `etmav
sitl` flies the shipped docking scenario in worlds the daemon knows nothing of, sped up twice:

- a steady 4 m/s wind from the north-east: docked within 3 cm and 3 cm/s, fewer than 2
  send-on-delta events a second, the observer's estimate of the wind's force right;
- an airframe 20 % lighter with PX4's MPC_THR_HOVER left at the nominal airframe's (the case
  that once oscillated into the ground): docked within 3 cm, the thrust gain error found;
- a 12 m/s wind, beyond what a 45 deg tilt holds: the `envelope` failsafe, exit 1, before any
  excursion over 0.5 m, never near the ground.
"""

from __future__ import annotations

import collections
import math
from pathlib import Path
from typing import Any

import pytest

from tests.test_bad_network import fly

pytestmark = pytest.mark.sitl


def _wind(n: float, e: float) -> dict[str, Any]:
    return {"physics": {"wind": {"mean_ned_m_s": [n, e, 0.0]}}}


def _delta_per_s(v: dict[str, Any]) -> float:
    return collections.Counter(e["reason"] for e in v["events"])["delta"] / 12.0


def test_a_steady_wind_is_estimated_and_cancelled(tmp_path: Path) -> None:
    s = 4.0 / math.sqrt(2.0)
    code, summary = fly(tmp_path, 1, world=_wind(s, s))
    assert code == 0, summary
    assert summary["world"]["physics"]["wind"]["mean_ned_m_s"] == pytest.approx([s, s, 0.0])
    assert summary["tolerance_m"] == summary["tolerance_m_s"] == 0.03  # the verdict's figures
    for v in summary["vehicles"]:
        assert v["docked"] is True
        assert v["final_position_error_m"] < 0.03 and v["final_speed_m_s"] < 0.03, v["name"]
        assert _delta_per_s(v) < 2.0, v["name"]
        d = v["details"]["disturbance"]["d_ned_m_s2"]  # c w: 1 N/(m/s) on 1 kg
        assert d[:2] == pytest.approx([s, s], abs=0.2) and abs(d[2]) < 0.3, v["name"]
        assert v["details"]["max_divergence_m"] < 0.2


def test_a_lighter_airframe_than_the_autopilot_thinks_docks(tmp_path: Path) -> None:
    world = {"airframe": {"mass_kg": 0.8}, "params": {"MPC_THR_HOVER": 0.49}}
    code, summary = fly(tmp_path, 2, world=world)
    assert code == 0, summary
    assert summary["world"]["params"]["MPC_THR_HOVER"] == 0.49
    assert summary["world"]["airframe"]["hover_thrust_norm"] < 0.42
    for v in summary["vehicles"]:
        assert v["final_position_error_m"] < 0.03, v["name"]
        assert _delta_per_s(v) < 2.0, v["name"]
        assert v["details"]["min_height_m"] > 3.0  # nowhere near the ground
        # the rotors make 1.25 x the modelled thrust: held by the gain error and d's vertical
        # part together (they look alike in a hover)
        dist = v["details"]["disturbance"]
        assert dist["thrust_gain_error"] > 0.0 and dist["d_ned_m_s2"][2] < 0.0


def test_air_beyond_the_envelope_ends_in_a_named_failsafe_before_any_excursion(
    tmp_path: Path,
) -> None:
    code, summary = fly(tmp_path, 1, world=_wind(12.0, 0.0))
    assert code == 1 and summary["ok"] is False
    for v in summary["vehicles"]:
        assert v["docked"] is False
        kinds = [f["kind"] for f in v["failsafes"]]
        assert kinds == ["envelope"], v["failsafes"]
        assert "deg of tilt, beyond the tilt limit of 45 deg" in v["failsafes"][0]["detail"]
        assert v["details"]["max_divergence_m"] < 0.5
        low = v["details"]["min_height_m"]
        assert low is None or low > 3.0


def test_the_readme_flight_takes_off_from_the_ground_and_docks(tmp_path: Path) -> None:
    """README's example as written, on reserved ports: `etmav sim` (its vehicles on the ground,
    as a real PX4's are) and `etmav fly --config configs/docking.yaml --vehicle left`, whose
    spawn is drawn (`random`): it arms, climbs, flies to the launch's start, launches, docks
    (the take-off from the ground that tests/test_daemon_sitl.py flew on its own before)."""
    import json
    import subprocess
    import sys

    from etmav.core.ports import reserve_offset
    from tests.test_bad_network import DOCKING, REPO

    with reserve_offset(2) as ports:
        k = ports.offset
        sim = subprocess.Popen(
            [sys.executable, "-m", "etmav", "sim", "--vehicles", "2", "--speed", "2"]
            + ["--port-offset", str(k), "--no-gcs"],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            fly_cmd = [sys.executable, "-m", "etmav", "fly", "--connect"]
            fly_cmd += [f"udpin:127.0.0.1:{14540 + k}", "--config", str(DOCKING)]
            fly_cmd += ["--vehicle", "left", "--out", str(tmp_path), "--speed", "2"]
            proc = subprocess.run(
                fly_cmd, cwd=REPO, capture_output=True, text=True, timeout=120, check=False
            )
        finally:
            sim.terminate()
            sim.wait(10)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    res = json.loads((tmp_path / "left.json").read_text())
    assert res["final_position_error_m"] < 0.03 and res["failsafes"] == []
    assert set(res["max_divergence_by_leg_m"]) == {"takeoff", "launch", "scenario"}
    from tests.test_daemon_sitl import _tlog_messages  # the daemon armed it, once

    msgs = _tlog_messages(tmp_path / "left.tlog")
    arm = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 400]
    assert arm and arm[0].param1 == 1
