"""The companion daemon against the in-repo simulator over real loopback sockets, sped up.

- the docking scenario flown by `etmav sitl` (two vehicles, two daemons): the must-reach numbers,
  the tlogs readable by pymavlink and holding every setpoint sent;
- the ideal rate loop: the flown position follows the triple integrator's plan within 1 cm;
- failsafes: telemetry loss (the simulator frozen), a pilot's mode change, SIGINT.
"""

from __future__ import annotations

import itertools
import json
import signal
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
from etmav.core.scenario import load_scenario
from etmav.tools.sitl_run import sim_config
from tests.conditions import wait_for

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"
SPEED = 2.0
OFFBOARD = 6 << 16
HOLD = 4 << 16 | 3 << 24
POSCTL = 3 << 16
LAND = 4 << 16 | 6 << 24


def _etmav(*args: str) -> list[str]:
    return [sys.executable, "-m", "etmav", *args]


def _fly_one(cfg: Path, out: Path, *extra: str) -> dict[str, Any]:
    """`etmav sitl` on a one-vehicle scenario at the test speed; its summary entry."""
    with reserve_offset(1) as ports:
        cmd = _etmav("sitl", "--config", str(cfg), "--out", str(out), "--speed", str(SPEED))
        cmd += ["--port-offset", str(ports.offset), "--no-plots", *extra]
        proc = subprocess.run(
            cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=120
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (v,) = json.loads((out / "summary.json").read_text())["vehicles"]
    return v


def _tlog_messages(path: Path) -> list[Any]:
    conn = mavutil.mavlink_connection(str(path), dialect="common")
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            break
        out.append(m)
    return out


# ----------------------------------------------------------------------------------------------
# the docking scenario


@pytest.fixture(scope="module")
def docking_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("sitl")
    with reserve_offset(2) as ports:
        # at the vehicles' own pace: the setpoint rate is measured in every second of this
        # flight, and at twice the pace a daemon that loses the CPU for 80 ms on a loaded 2-core
        # machine (another test's flight beside it) misses 8 setpoints of a second, measured
        cmd = _etmav("sitl", "--config", str(DOCKING), "--out", str(out), "--speed", "1")
        cmd += ["--port-offset", str(ports.offset), "--seed", "3"]
        proc = subprocess.run(
            cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=180
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, json.loads((out / "summary.json").read_text())


def _flown(v: dict[str, Any]) -> str:
    """How a vehicle's flight went, for a failed assertion: a daemon starved of the CPU (a
    telemetry-to-setpoint latency of tens of ms where 1 ms is normal) tells from a controller
    that got worse."""
    d = v["details"]
    lat, delay = d["latency"], d["timesync"]["one_way_delay_s"]
    return (
        f"{v['name']}: {v['final_position_error_m'] * 100:.2f} cm, "
        f"{v['final_speed_m_s'] * 100:.2f} cm/s off at the end, {len(v['events'])} events; "
        f"latency p50 {lat['p50_ms']:.2f} ms, p99 {lat['p99_ms']:.1f} ms, "
        f"max {lat['max_ms']:.0f} ms; one-way delay {delay}"
    )


def test_docking_reaches_targets(docking_run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = docking_run
    assert summary["duration_s"] == 12.0 and summary["ok"]
    assert isinstance(summary["wall_s"], float) and summary["wall_s"] > 0
    assert len(summary["vehicles"]) == 2
    issue_keys = {
        "name",
        "target_ned",
        "final_position_error_m",
        "final_speed_m_s",
        "max_tilt_deg",
        "events",
        "failsafes",
        "setpoints_sent",
    }
    for v in summary["vehicles"]:
        assert issue_keys <= set(v), issue_keys - set(v)
        assert len(v["target_ned"]) == 3
        assert all(set(e) >= {"t", "axis", "reason", "mode"} for e in v["events"])
        assert v["final_position_error_m"] < 0.03, _flown(v)
        assert v["final_speed_m_s"] < 0.03, _flown(v)
        assert v["max_tilt_deg"] <= 20.0
        assert v["failsafes"] == []
        assert v["events"] and {e["reason"] for e in v["events"]} <= {"timer", "delta"}
        assert {e["axis"] for e in v["events"]} == {"n", "e", "d"}
        assert all(e["mode"] in (1, 2) for e in v["events"])
        # every setpoint is a proof of life at >= 2 Hz: about the configured 50 Hz
        assert v["setpoints_sent"] > 40 * 12
    for name in ("trajectories_3d.png", "thrust.png", "errors.png"):
        assert (out / name).stat().st_size > 10_000


def test_tlog_holds_every_setpoint(docking_run: tuple[Path, dict[str, Any]]) -> None:
    out, summary = docking_run
    for v in summary["vehicles"]:
        msgs = _tlog_messages(out / v["tlog"])
        types = {m.get_type() for m in msgs}
        assert {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "COMMAND_ACK"} <= types
        sps = [m for m in msgs if m.get_type() == "SET_ATTITUDE_TARGET"]
        assert len(sps) == v["setpoints_sent"]
        assert all(m.type_mask == 128 and 0 < m.thrust < 1 for m in sps)
        modes = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 176]
        assert [int(m.param2) for m in modes][:1] == [6]  # OFFBOARD first ...
        assert int(modes[-1].param2) == 4  # ... HOLD at the end
        stamps = [m._timestamp for m in msgs]
        assert stamps == sorted(stamps)


def test_setpoint_rate_is_the_configured_rate(docking_run: tuple[Path, dict[str, Any]]) -> None:
    """Within 10 % of setpoint.rate_hz, overall and in every second (the vehicle's clock)."""
    out, summary = docking_run
    rate = load_scenario(DOCKING).daemon.setpoint_rate_hz
    for v in summary["vehicles"]:
        t = [
            m.time_boot_ms * 1e-3
            for m in _tlog_messages(out / v["tlog"])
            if m.get_type() == "SET_ATTITUDE_TARGET"
        ]
        assert abs((len(t) - 1) / (t[-1] - t[0]) - rate) <= 0.1 * rate, v["name"]
        start = t[0]
        while start + 1.0 <= t[-1]:
            n = sum(1 for x in t if start <= x < start + 1.0)
            assert abs(n - rate) <= 0.1 * rate, (v["name"], start - t[0], n)
            start += 1.0


# ----------------------------------------------------------------------------------------------
# one vehicle, one daemon, a ground-station client watching (and meddling)


class Flight:
    def __init__(
        self,
        tmp: Path,
        *,
        ideal: bool = False,
        duration: float = 12.0,
        seed: int = 5,
        config: Path = DOCKING,
        params: dict[str, float] | None = None,
        speed: float = SPEED,
    ) -> None:
        self.out = tmp
        self._logs: list[Any] = []
        self._ports = reserve_offset(1)
        self.offset = self._ports.offset
        scenario = load_scenario(config).with_seed(seed)
        scenario = type(scenario)(**{**scenario.__dict__, "vehicles": scenario.vehicles[:1]})
        cfg = sim_config(scenario, speed=speed, ideal_rates=ideal)
        if params is not None:
            cfg.setdefault("params", {}).update(params)
        (tmp / "sim.yaml").write_text(yaml.safe_dump(cfg))
        port = 14540 + self.offset
        self._fly_cmd = _etmav(
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--config",
            str(config),
            "--vehicle",
            scenario.vehicles[0].name,
            "--out",
            str(tmp),
            "--speed",
            str(speed),
            "--seed",
            str(seed),
            "--duration",
            str(duration),
            "--verbose",
            *(["--no-lag-compensation"] if ideal else []),
        )
        self.daemon = self.start_daemon("daemon.out")
        self.sim = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "sim",
                "--config",
                str(tmp / "sim.yaml"),
                "--port-offset",
                str(self.offset),
                "--log-level",
                "WARNING",
            ],
            cwd=REPO,
            stdout=self._log("sim.out"),
            stderr=subprocess.STDOUT,
        )
        self.gcs = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{14550 + self.offset}",
            source_system=245,
            source_component=190,
            dialect="common",
        )
        self.name = scenario.vehicles[0].name

    def start_daemon(self, log: str, *extra: str) -> subprocess.Popen[bytes]:
        return subprocess.Popen(
            [*self._fly_cmd, *extra], cwd=REPO, stdout=self._log(log), stderr=subprocess.STDOUT
        )

    def _log(self, name: str) -> Any:
        f = open(self.out / name, "wb")  # noqa: SIM115 - closed in close()
        self._logs.append(f)
        return f

    def heartbeat(self, timeout: float = 5.0) -> Any:
        m = self.gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=timeout)
        assert m is not None, "no heartbeat from the simulator"
        return m

    def wait_mode(self, custom_mode: int, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.heartbeat()
            if m.custom_mode == custom_mode:
                return
        raise AssumptionError(f"mode {custom_mode} not seen in {timeout} s")

    def fly_for(self, heartbeats: int) -> None:
        """Let it fly in OFFBOARD for this many of the vehicle's 1 Hz heartbeats."""
        for _ in range(heartbeats):
            assert self.heartbeat().custom_mode == OFFBOARD

    def log_says(self, text: str) -> bool:
        return text in (self.out / "daemon.out").read_text(errors="replace")

    def result(self, timeout: float = 60.0) -> tuple[int, dict[str, Any]]:
        code = self.daemon.wait(timeout)
        return code, json.loads((self.out / f"{self.name}.json").read_text())

    def close(self) -> None:
        for p in (self.daemon, self.sim):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
        self.gcs.close()
        for f in self._logs:
            f.close()
        self._ports.close()


class AssumptionError(AssertionError):
    pass


@pytest.fixture
def flight(tmp_path: Path) -> Iterator[Any]:
    made: list[Flight] = []

    def make(**kw: Any) -> Flight:
        f = Flight(tmp_path, **kw)
        made.append(f)
        return f

    yield make
    for f in made:
        f.close()


def test_ideal_rate_loop_follows_the_triple_integrator(flight: Any) -> None:
    # the vehicles' own pace: the open-loop arc is as exact as its setpoints are on time (at
    # twice the pace, with another flight beside it on 2 cores: 1.4 and 2.2 cm measured)
    f = flight(ideal=True, duration=8.0, seed=5, speed=1.0)
    code, res = f.result()
    assert code == 0, (f.out / "daemon.out").read_text()
    first = res["first_plan"]
    full = 0
    for axis, info in first.items():
        evs = [e for e in res["events"] if e["axis"] == axis]
        if info["mode"] == 1 and evs and evs[0]["reason"] == "timer":
            full += 1  # the whole minimum-time arc was flown open loop
            assert info["max_position_deviation_m"] < 0.01, (axis, info)
    assert full >= 2, first


def test_an_autopilot_that_freezes_and_comes_back_is_joined_again(flight: Any) -> None:
    """The simulator stops dead (SIGSTOP): the daemon stops streaming and waits; when the
    autopilot is back it configures it again and joins the flight from where the vehicle is."""
    f = flight(duration=12.0)
    f.wait_mode(OFFBOARD, 30)
    f.fly_for(2)
    f.sim.send_signal(signal.SIGSTOP)  # the autopilot goes silent
    wait_for(lambda: f.log_says("waiting for it"), 10.0, "the daemon noticing the silence")
    f.sim.send_signal(signal.SIGCONT)
    code, res = f.result(timeout=90)
    assert code == 0, (f.out / "daemon.out").read_text()[-3000:]
    assert res["failsafes"] == [] and len(res["outages"]) == 1
    assert res["final_position_error_m"] < 0.03 and res["final_speed_m_s"] < 0.03


def test_a_silent_autopilot_beyond_the_window_is_held(flight: Any, tmp_path: Path) -> None:
    data = yaml.safe_load(DOCKING.read_text())
    data.setdefault("session", {})["reconnect_window_s"] = 1.0
    cfg = tmp_path / "short.yaml"
    cfg.write_text(yaml.safe_dump(data))
    f = flight(duration=30.0, config=cfg)
    f.wait_mode(OFFBOARD, 30)
    f.fly_for(2)
    f.sim.send_signal(signal.SIGSTOP)
    wait_for(lambda: f.log_says("failsafe autopilot_lost"), 15.0, "the autopilot-lost failsafe")
    f.sim.send_signal(signal.SIGCONT)
    code, res = f.result()
    assert code == 1
    assert [x["kind"] for x in res["failsafes"]] == ["autopilot_lost"]
    f.wait_mode(HOLD, 10)
    msgs = _tlog_messages(f.out / f"{f.name}.tlog")
    i_hold = max(
        i
        for i, m in enumerate(msgs)
        if m.get_type() == "COMMAND_LONG" and m.command == 176 and int(m.param2) == 4
    )
    assert not [m for m in msgs[i_hold:] if m.get_type() == "SET_ATTITUDE_TARGET"]


def test_a_killed_daemon_started_again_joins_the_flight_from_hold(flight: Any) -> None:
    """kill -9 mid-flight: PX4 falls back to HOLD; the daemon started again finds its flight
    unfinished in --out and joins it from where the vehicle is (no second launch). PX4 holds
    COM_FAIL_ACT_T before its offboard-loss action (RETURN, which the daemon never takes a
    vehicle out of): 25 s (its maximum) rather than 5, so that a slow restart on a loaded
    machine (2.5 s of wall time at speed 2) still finds the vehicle in HOLD."""
    f = flight(duration=10.0, params={"COM_FAIL_ACT_T": 25.0})
    f.wait_mode(OFFBOARD, 30)
    f.fly_for(2)
    f.daemon.kill()
    f.daemon.wait()
    f.wait_mode(HOLD, 15)  # the offboard-loss failsafe
    f.daemon = f.start_daemon("daemon2.out")
    code, res = f.result(timeout=90)
    log = (f.out / "daemon2.out").read_text()
    assert code == 0, log[-3000:]
    assert "joining it from the vehicle's current state" in log
    assert "-> flying (t = 0)" in log and "-> launch" not in log  # joined: no second launch
    assert res["failsafes"] == []
    assert res["final_position_error_m"] < 0.03 and res["final_speed_m_s"] < 0.03


def test_pilot_mode_change_is_not_fought(flight: Any) -> None:
    f = flight(duration=30.0)
    f.wait_mode(OFFBOARD, 30)
    f.fly_for(2)
    f.gcs.mav.command_long_send(1, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0)  # the pilot: POSCTL
    code, res = f.result()
    assert code == 1
    assert [x["kind"] for x in res["failsafes"]] == ["mode_changed"]
    f.wait_mode(POSCTL, 10)
    for _ in range(3):  # the daemon let go: the vehicle stays where the pilot put it
        assert f.heartbeat().custom_mode == POSCTL
    msgs = _tlog_messages(f.out / f"{f.name}.tlog")
    cmds = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 176]
    assert [int(m.param2) for m in cmds] == [6]  # only its own OFFBOARD request, never a fight


@pytest.mark.parametrize("action", ["hold", "land"])
def test_sigint_commands_the_signal_action_and_stops_the_stream(
    flight: Any, tmp_path: Path, action: str
) -> None:
    """The daemon itself ends the flight (the simulator would fall back to HOLD on its own once
    setpoints stop, so the tlog is the witness): a DO_SET_MODE HOLD (or LAND, with
    ``session.signal_action: land``) after the signal (SIGINT; SIGHUP for LAND), and no setpoint
    after it."""
    config = DOCKING
    if action == "land":
        data = yaml.safe_load(DOCKING.read_text())
        data.setdefault("session", {})["signal_action"] = "land"
        config = tmp_path / "land.yaml"
        config.write_text(yaml.safe_dump(data))
    f = flight(duration=30.0, config=config)
    f.wait_mode(OFFBOARD, 30)
    f.fly_for(2)
    t_signal = time.time()
    sig = signal.SIGINT if action == "hold" else signal.SIGHUP  # a terminal gone: the same stop
    f.daemon.send_signal(sig)
    code, res = f.result(timeout=20)
    assert code == 4  # interrupted: not a success
    assert res["failsafes"] == [] and res["stop_reason"] == sig.name
    f.wait_mode(HOLD if action == "hold" else LAND, 10)
    msgs = _tlog_messages(f.out / f"{f.name}.tlog")
    sub = 3 if action == "hold" else 6
    ends = [
        i
        for i, m in enumerate(msgs)
        if m.get_type() == "COMMAND_LONG"
        and m.command == 176
        and (int(m.param2), int(m.param3)) == (4, sub)
    ]
    assert ends, f"no DO_SET_MODE {action.upper()} in the tlog"
    assert msgs[ends[0]]._timestamp >= t_signal  # sent in answer to the signal
    sps = [i for i, m in enumerate(msgs) if m.get_type() == "SET_ATTITUDE_TARGET"]
    assert sps and sps[-1] < ends[0], "a setpoint followed the mode command"
    assert msgs[sps[-1]]._timestamp >= t_signal - 0.2  # the stream ran up to the signal


def test_full_vehicle_model_flies(tmp_path: Path) -> None:
    """vehicle.model: full: one trigger on the 9-state error; every event re-plans all axes."""
    data = yaml.safe_load(DOCKING.read_text())
    data["vehicle"]["model"] = "full"
    data["vehicles"] = data["vehicles"][:1]
    cfg = tmp_path / "full.yaml"
    cfg.write_text(yaml.safe_dump(data))
    v = _fly_one(cfg, tmp_path / "out", "--seed", "4")
    assert v["final_position_error_m"] < 0.03 and v["final_speed_m_s"] < 0.03
    by_time: dict[float, set[str]] = {}
    for e in v["events"]:
        by_time.setdefault(e["t"], set()).add(e["axis"])
    assert by_time and all(axes == {"n", "e", "d"} for axes in by_time.values())


def test_the_tlog_holds_every_frame_of_the_autopilot_from_its_first(
    docking_run: tuple[Path, dict[str, Any]],
) -> None:
    """The daemons listen before the simulator starts and read from the moment they open
    their socket: the autopilot's sequence numbers start at 0 and have no gap."""
    out, summary = docking_run
    for i, v in enumerate(summary["vehicles"]):
        seqs = [
            m.get_seq()
            for m in _tlog_messages(out / v["tlog"])
            if (m.get_srcSystem(), m.get_srcComponent()) == (i + 1, 1)
        ]
        assert seqs[0] == 0, v["name"]
        gaps = [k for k, (a, b) in enumerate(itertools.pairwise(seqs)) if b != (a + 1) % 256]
        assert not gaps, (v["name"], gaps[:5])


def test_an_explicit_airborne_spawn_starts_where_it_says(tmp_path: Path) -> None:
    data = yaml.safe_load(DOCKING.read_text())
    spawn = {
        "position_ned_m": [0.5, -0.4, -4.5],
        "velocity_ned_m_s": [0.6, 0.3, -0.2],
        "acceleration_ned_m_s2": [-0.3, 0.4, 0.1],
    }
    data["vehicles"] = [{"name": "solo", "spawn": spawn, "target_ned_m": [0.0, 0.0, -5.0]}]
    cfg = tmp_path / "spawn.yaml"
    cfg.write_text(yaml.safe_dump(data))
    v = _fly_one(cfg, tmp_path / "out", "--duration", "8")
    measured = v["details"]["initial_state_measured"]
    for row, tol in zip(
        ("position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2"),
        (0.03, 0.03, 0.1),
        strict=True,
    ):
        k = ("position_ned_m", "velocity_ned_m_s", "acceleration_ned_m_s2").index(row)
        err = max(abs(a - b) for a, b in zip(measured[k], spawn[row], strict=True))
        assert err < tol, (row, measured[k], spawn[row])
    assert v["final_position_error_m"] < 0.03 and v["final_speed_m_s"] < 0.03
