"""Two vehicles, each on its own local frame (origins 5 m apart, headings 0 and 90 deg, as two
PX4s whose EKF origins are where each started), from the ground, docking in the scenario's
frame: `etmav sitl` gives the simulator the frames the scenario states, the simulator reports
each vehicle in its own (checked in the tlog), and each daemon, told its vehicle's frame, docks
within 3 cm in the scenario's."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from pymavlink import mavutil

from etmav.core.frames import LocalFrame
from etmav.core.ports import reserve_offset

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
FRAMES = {
    "left": LocalFrame((-1.5, -1.0, 0.0), 0.0),
    "right": LocalFrame((1.5, 3.0, 0.0), 90.0),
}
GROUND = {"left": [1.0, -1.2], "right": [-1.0, 1.2]}


def _scenario(tmp: Path) -> Path:
    doc = yaml.safe_load((REPO / "configs" / "docking.yaml").read_text())
    for v in doc["vehicles"]:
        ne = GROUND[v["name"]]
        v["spawn"] = {"ground_ne_m": ne, "start_ned_m": [*ne, -5.0]}
        v["frame"] = FRAMES[v["name"]].as_json()
    path = tmp / "frames.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_vehicles_on_their_own_local_frames_dock_in_the_scenarios(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with reserve_offset(2) as ports:
        proc = subprocess.run(
            [sys.executable, "-m", "etmav", "sitl", "--config", str(_scenario(tmp_path))]
            + ["--out", str(out), "--speed", "2", "--no-plots", "--seed", "1"]
            + ["--port-offset", str(ports.offset)],
            capture_output=True,
            text=True,
            timeout=240,
            check=False,
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    for v in summary["vehicles"]:
        name, frame = v["name"], FRAMES[v["name"]]
        assert v["docked"] and v["final_position_error_m"] < 0.03, v
        result = json.loads((out / f"{name}.json").read_text())
        assert result["local_frame"] == frame.as_json()
        conn = mavutil.mavlink_connection(str(out / f"{name}.tlog"), dialect="common")
        last = None
        while (m := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
            last = m
        assert last is not None
        # the autopilot spoke in its own frame: its last position is the target taken into it
        assert (last.x, last.y, last.z) == pytest.approx(frame.point_in(v["target_ned"]), abs=0.03)
        if name == "right":  # 90 deg: its local north is the scenario's east
            assert abs(last.x - v["target_ned"][0]) > 1.0
