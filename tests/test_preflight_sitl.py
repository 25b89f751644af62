"""``etmav fly --preflight`` against the simulator over loopback UDP, a vehicle on the ground,
disarmed: with everything right the checklist passes in under 5 s; with one telemetry stream
silent at the simulator (``network.onboard.silent``: its SET_MESSAGE_INTERVAL is acknowledged,
nothing arrives, as PX4 does for a topic nobody publishes) it fails naming that stream; and a
flight (not only a preflight) on that vehicle is refused before arming. The autopilot's estimator
is checked too: an accuracy the tolerance cannot live with, or external vision off in EKF2 while
the scenario's position source is vision, fails the preflight naming the line. Nothing is ever
armed: the tlog holds every command sent and every heartbeat of the vehicle."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from pymavlink import mavutil

from etmav.core.ports import reserve_offset

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"
ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED


class Bench:
    """The simulator with one vehicle on the ground, and ``etmav fly`` runs against it."""

    def __init__(self, tmp: Path, silent: list[str], world: dict[str, Any] | None = None) -> None:
        self.out = tmp
        self._ports = reserve_offset(1)
        self.port = 14540 + self._ports.offset
        cfg: dict[str, Any] = {"run": {"speed": 1.0}, "spawn": {"vehicles": [{}]}}
        cfg["network"] = {"onboard": {"silent": silent}}
        cfg |= world or {}
        (tmp / "sim.yaml").write_text(yaml.safe_dump(cfg))
        self._log = open(tmp / "sim.out", "wb")  # noqa: SIM115 - closed in close()
        self.sim = subprocess.Popen(
            [sys.executable, "-m", "sim", "--config", str(tmp / "sim.yaml"), "--no-gcs"]
            + ["--port-offset", str(self._ports.offset), "--log-level", "WARNING"],
            cwd=REPO,
            stdout=self._log,
            stderr=subprocess.STDOUT,
        )

    def fly(self, *extra: str, source: str = "any") -> tuple[int, str, str, float]:
        """``etmav fly`` with ``extra`` and the docking config's ``estimation.position_source``
        set to ``source``: exit code, stdout, stderr, wall seconds."""
        config = DOCKING
        if source != "any":
            doc = yaml.safe_load(DOCKING.read_text())
            doc["estimation"]["position_source"] = source
            config = self.out / "docking.yaml"
            config.write_text(yaml.safe_dump(doc))
        t0 = time.monotonic()
        proc = subprocess.run(
            [sys.executable, "-m", "etmav", "fly", "--connect", f"udpin:127.0.0.1:{self.port}"]
            + ["--config", str(config), "--vehicle", "left", "--out", str(self.out), *extra],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=90,
        )
        return proc.returncode, proc.stdout, proc.stderr, time.monotonic() - t0

    def close(self) -> None:
        self.sim.terminate()
        try:
            self.sim.wait(10)
        except subprocess.TimeoutExpired:
            self.sim.kill()
            self.sim.wait()
        self._log.close()
        self._ports.close()


@pytest.fixture
def bench(tmp_path: Path, request: pytest.FixtureRequest) -> Iterator[Bench]:
    param = getattr(request, "param", [])
    world = param if isinstance(param, dict) else None
    b = Bench(tmp_path, [] if world is not None else list(param), world)
    try:
        yield b
    finally:
        b.close()


def _nothing_armed(tlog: Path) -> int:
    """No arming or mode command was sent and the vehicle never showed itself armed; the
    number of the vehicle's heartbeats seen."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    heartbeats = 0
    while (m := conn.recv_match()) is not None:
        if m.get_type() == "COMMAND_LONG":
            assert m.command not in (400, 176), m  # COMPONENT_ARM_DISARM, DO_SET_MODE
        if m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1):
            assert not m.base_mode & ARMED, m
            heartbeats += 1
    return heartbeats


def test_everything_right_passes_in_under_5_s(bench: Bench) -> None:
    code, out, err, wall_s = bench.fly("--preflight")
    assert code == 0, out + err
    assert out.startswith("preflight passed:\n"), out
    for item in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "EXTENDED_SYS_STATE"):
        assert f"[pass] {item}: " in out
    assert "[pass] estimator: flags 0x037f: attitude, velocity and position valid" in out
    assert "[pass] position accuracy: 0.20 cm horizontal, 0.20 cm vertical (1 sigma)" in out
    for item in ("MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "clock offsets", "signing"):
        assert f"[pass] {item}: " in out
    data = json.loads((bench.out / "left_preflight.json").read_text())
    assert data["passed"] and data["exit_code"] == 0
    assert data["wall_s"] < 5.0, data["wall_s"]  # from the link's opening to the verdict
    print(f"preflight passed: {data['wall_s']:.2f} s from the link's opening, {wall_s:.2f} s "
          "for the whole process")  # fmt: skip
    assert _nothing_armed(bench.out / "left_preflight.tlog") >= 1
    assert not (bench.out / "left.json").exists()  # a preflight leaves no flight behind


@pytest.mark.parametrize("bench", [["HIGHRES_IMU"]], indirect=True)
def test_a_silent_stream_fails_the_preflight_by_name(bench: Bench) -> None:
    code, out, err, _ = bench.fly("--preflight")
    assert code == 5, out + err
    assert out.startswith("preflight FAILED:\n"), out
    (line,) = [x for x in out.splitlines() if "HIGHRES_IMU" in x]
    assert line.strip().startswith("[FAIL] HIGHRES_IMU: 0.0 Hz measured over 4 s, 50 Hz asked")
    assert [x for x in out.splitlines() if "[FAIL]" in x] == [line]  # that stream alone
    data = json.loads((bench.out / "left_preflight.json").read_text())
    assert not data["passed"] and data["wall_s"] < 5.0
    assert _nothing_armed(bench.out / "left_preflight.tlog") >= 1


@pytest.mark.parametrize("bench", [["EXTENDED_SYS_STATE"]], indirect=True)
def test_a_flight_is_refused_before_arming_when_a_stream_is_silent(bench: Bench) -> None:
    code, out, err, _ = bench.fly("--duration", "5")
    assert code == 5, out + err
    assert "preflight: EXTENDED_SYS_STATE: 0.0 Hz measured over 4 s, 5 Hz asked" in err
    assert "[FAIL] EXTENDED_SYS_STATE" in err  # the checklist, printed for the operator
    brief = json.loads(out.strip().splitlines()[-1])
    assert brief["failsafes"] == ["preflight"]
    assert _nothing_armed(bench.out / "left.tlog") >= 1


def _failed(out: str) -> list[str]:
    return [x.strip() for x in out.splitlines() if "[FAIL]" in x]


@pytest.mark.parametrize("bench", [{"estimator": {"horiz_accuracy_m": 0.05}}], indirect=True)
def test_an_estimate_too_coarse_for_the_tolerance_fails_the_preflight(bench: Bench) -> None:
    code, out, err, _ = bench.fly("--preflight")
    assert code == 5, out + err
    assert _failed(out) == [
        "[FAIL] position accuracy: 5.00 cm horizontal, 0.20 cm vertical (1 sigma): must be at "
        "most 1.00 cm, a third of the tolerance 3 cm"
    ]
    assert _nothing_armed(bench.out / "left_preflight.tlog") >= 1


@pytest.mark.parametrize(
    "bench", [{"params": {"EKF2_EV_CTRL": 0, "EKF2_HGT_REF": 3}}], indirect=True
)
def test_external_vision_off_fails_a_vision_scenario_and_not_another(bench: Bench) -> None:
    code, out, err, _ = bench.fly("--preflight", source="vision")
    assert code == 5, out + err
    assert _failed(out) == [
        "[FAIL] position source (vision): EKF2_EV_CTRL = 0 fuses no external-vision horizontal "
        "or vertical position: set bits 0 and 1 (3, or 15 with velocity and yaw)"
    ]
    assert _nothing_armed(bench.out / "left_preflight.tlog") >= 1
    code, out, err, _ = bench.fly("--preflight")  # any source: GNSS still gives a position
    assert code == 0, out + err
    assert "position source" not in out


@pytest.mark.parametrize("bench", [{"params": {"EKF2_HGT_REF": 3}}], indirect=True)
def test_a_motion_capture_setup_passes_a_vision_scenario(bench: Bench) -> None:
    code, out, err, _ = bench.fly("--preflight", source="vision")
    assert code == 0, out + err
    assert "[pass] position source (vision): EKF2_EV_CTRL 15, EKF2_HGT_REF 3 (vision)" in out
