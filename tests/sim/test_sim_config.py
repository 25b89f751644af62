"""Config, CLI and in-process API of the simulator: strict YAML with the bad key's path, the command
line's exit codes and clean stop on signals, airborne spawns, faults and seeded determinism."""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest
import yaml
from conftest import REPO, MavClient, SimProcess

from etmav.core.errors import ConfigError
from sim import cli
from sim.config import SimConfig, load_config, parse_config
from sim.mav.link import MemoryTransport
from sim.runtime import VehicleRuntime
from sim.server import SimServer

pytestmark = pytest.mark.sitl  # every test here starts the simulator or binds a socket

QUAD = REPO / "configs" / "sim" / "quad.yaml"


def _cfg(tmp_path: Path, data: object) -> Path:
    p = tmp_path / "sim.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def test_quad_yaml_spells_out_the_defaults() -> None:
    cfg, default = load_config(QUAD), SimConfig()
    assert cfg.airframe == default.airframe
    assert cfg.onboard == default.onboard and cfg.gcs == default.gcs
    assert cfg.geo == default.geo and cfg.physics_hz == 400.0
    assert cfg.ports(0) == {"onboard": (14580, 14540), "gcs": (18570, 14550)}
    assert cfg.ports(3) == {"onboard": (14583, 14543), "gcs": (18573, 14553)}
    assert load_config(None) == SimConfig()


@pytest.mark.parametrize(
    "data,path",
    [
        ({"airframe": {"mas_kg": 1.0}}, "airframe.mas_kg"),
        ({"airframe": {"mass_kg": -1}}, "airframe.mass_kg"),
        ({"airframe": {"mass_kg": 3.0}}, "airframe.max_thrust_per_rotor_n"),
        ({"airframe": {"inertia_kg_m2": [1, 2]}}, "airframe.inertia_kg_m2"),
        ({"physics": {"rate_hz": "fast"}}, "physics.rate_hz"),
        ({"physics": {"noise": {"gyro": 1}}}, "physics.noise.gyro"),
        ({"estimator": {"horiz_accuracy_m": 0}}, "estimator.horiz_accuracy_m"),
        ({"estimator": {"accuracy_m": 0.1}}, "estimator.accuracy_m"),
        ({"params": {"EKF2_EV_CTRL": 16}}, "params.EKF2_EV_CTRL"),
        (
            {"network": {"onboard": {"rates_hz": {"ATTITUD": 10}}}},
            "network.onboard.rates_hz.ATTITUD",
        ),
        (
            {"network": {"onboard": {"rates_hz": {"ATTITUDE": -1}}}},
            "network.onboard.rates_hz.ATTITUDE",
        ),
        ({"network": {"gcs": {"bind_port": 70000}}}, "network.gcs.bind_port"),
        (
            {"network": {"onboard": {"faults": {"uplink": {"loss": 1.5}}}}},
            "network.onboard.faults.uplink.loss",
        ),
        ({"network": {"onboard": {"faults": {"sideways": {}}}}}, "network.onboard.faults.sideways"),
        ({"params": {"MPC_THR_HOVER": 0.95}}, "params.MPC_THR_HOVER"),
        ({"params": {"MAV_SYS_ID": 3}}, "params.MAV_SYS_ID"),
        ({"params": {"COM_OF_LOSS_T": "1s"}}, "params.COM_OF_LOSS_T"),
        ({"params": {"COM_OBL_RC_ACT": 1.5}}, "params.COM_OBL_RC_ACT"),
        ({"params": {"NOT_A_PARAM": 1}}, "params.NOT_A_PARAM"),
        ({"spawn": {"vehicles": [{}, {"pos_ned_m": [0, 1]}]}}, "spawn.vehicles[1].pos_ned_m"),
        ({"spawn": {"vehicles": [{"vel_ned_m_s": [1, 0, 0]}]}}, "spawn.vehicles[0].vel_ned_m_s"),
        (
            {"spawn": {"vehicles": [{"airborne": True, "pos_ned_m": [0, 0, 1]}]}},
            "spawn.vehicles[0].pos_ned_m",
        ),
        ({"run": {"speed": 0}}, "run.speed"),
        ({"home": {"local_origin": "moon"}}, "home.local_origin"),
        ({"extra": 1}, "extra"),
    ],
)
def test_bad_config_names_the_yaml_path(tmp_path: Path, data: object, path: str) -> None:
    with pytest.raises(ConfigError) as err:
        load_config(_cfg(tmp_path, data))
    assert err.value.path == path


def test_cli_config_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = _cfg(tmp_path, {"network": {"onboard": {"rates_hz": {"ATTITUD": 10}}}})
    assert cli.main(["--config", str(bad)]) == 2
    assert "network.onboard.rates_hz.ATTITUD" in capsys.readouterr().err
    assert cli.main(["--config", str(tmp_path / "missing.yaml")]) == 2
    assert cli.main(["--param", "COM_OF_LOSS_T=abc"]) == 2
    assert cli.main(["--param", "MPC_THR_HOVER=0.95"]) == 2
    assert cli.main(["--vehicles", "0"]) == 2
    assert cli.main(["--speed", "-1"]) == 2
    from etmav.tools.cli import main as etmav_main

    assert etmav_main(["sim", "--config", str(bad)]) == 2


def test_cli_overrides_build_the_config(tmp_path: Path) -> None:
    import argparse

    parser = argparse.ArgumentParser()
    cli.configure(parser)
    args = parser.parse_args(
        [
            "--config",
            str(QUAD),
            "--vehicles",
            "3",
            "--speed",
            "20",
            "--seed",
            "9",
            "--port-offset",
            "100",
            "--onboard-send",
            "15000",
            "--param",
            "COM_OF_LOSS_T=0.5",
            "--no-gcs",
        ]
    )
    cfg = cli.build_config(args)
    assert (cfg.vehicles, cfg.speed, cfg.seed) == (3, 20.0, 9)
    assert cfg.ports(2) == {"onboard": (14682, 15102)}
    assert cfg.params["COM_OF_LOSS_T"] == 0.5


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_stops_cleanly_on_signals(sim_process: Callable[..., SimProcess], sig: int) -> None:
    sim = sim_process(speed=1)
    c = sim.client()  # running: it sends heartbeats
    assert c.target_system == 1
    sim.proc.send_signal(sig)
    assert sim.proc.wait(10) == 0
    log = sim.log_text()
    assert "onboard udp 127.0.0.1:" in log and "stopped" in log and "Traceback" not in log


def test_multi_vehicle_process_split_stops_cleanly(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(vehicles=3, speed=5, args=["--processes", "2"])
    for i in range(3):
        assert sim.client(sim.onboard_port(i)).target_system == i + 1
    sim.proc.send_signal(signal.SIGTERM)
    assert sim.proc.wait(15) == 0


def _in_process(data: dict[str, object], offset: int) -> tuple[SimServer, SimConfig]:
    cfg = parse_config_dict(data).with_port_offset(offset)
    return SimServer(cfg).start(), cfg


def parse_config_dict(data: object) -> SimConfig:
    from etmav.core.config_reader import Reader

    return parse_config(Reader(data))


def test_airborne_spawn_is_armed_in_hold_with_consistent_state(port_offset: int) -> None:
    server, cfg = _in_process(
        {
            "spawn": {
                "vehicles": [
                    {
                        "airborne": True,
                        "pos_ned_m": [1.0, 2.0, -5.0],
                        "vel_ned_m_s": [0.5, 0.0, 0.0],
                        "accel_ned_m_s2": [0.0, 0.0, 0.0],
                    }
                ]
            },
            "run": {"speed": 2.0},
            "home": {"local_origin": "world"},
        },
        port_offset,
    )
    try:
        c = MavClient(cfg.onboard.send_port)
        hb = c.wait_heartbeat()
        assert hb.base_mode & 128 and hb.custom_mode == 50593792 and hb.system_status == 4
        c.wait(lambda m: m.get_type() == "EXTENDED_SYS_STATE" and m.landed_state == 2, 5.0)
        imu = c.wait("HIGHRES_IMU", 5.0)
        # level flight at constant velocity: the IMU feels thrust along -z, about -g
        assert imu.zacc == pytest.approx(-9.81, abs=0.8)
        lp = c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms > 3000, 10.0)
        # HOLD brakes and holds near the point where it began (the spawn point)
        assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, 2.0, -5.0), abs=0.5)
        c.close()
    finally:
        server.stop()


def test_downlink_loss_and_duplication_are_applied(port_offset: int) -> None:
    server, cfg = _in_process(
        {
            "network": {"onboard": {"faults": {"downlink": {"loss": 0.5, "duplicate": 0.2}}}},
            "run": {"speed": 5.0, "seed": 3},
        },
        port_offset,
    )
    try:
        c = MavClient(cfg.onboard.send_port)
        c.wait_heartbeat()
        stamps: list[int] = []
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            m = c.recv(0.05)
            if m is not None and m.get_type() == "ATTITUDE":
                stamps.append(m.time_boot_ms)
        span = (max(stamps) - min(stamps)) * 1e-3
        rate = len(stamps) / span
        assert 100 * 0.5 * 1.2 * 0.8 < rate < 100 * 0.5 * 1.2 * 1.2  # loss 0.5, then x1.2
        assert len(set(stamps)) < len(stamps)  # some duplicates
        lk = server.runtimes[0].links[0]
        fc = lk.fault_counters["downlink"]
        assert fc["dropped_random"] > 0 and fc["duplicated"] > 0
        c.close()
    finally:
        server.stop()


def test_uplink_delay_and_jitter_are_on_vehicle_time(port_offset: int) -> None:
    server, cfg = _in_process(
        {
            "network": {"onboard": {"faults": {"uplink": {"delay_s": 0.5, "jitter_s": 0.05}}}},
            "run": {"speed": 5.0},
        },
        port_offset,
    )
    try:
        c = MavClient(cfg.onboard.send_port)
        c.wait_heartbeat()
        delays = []
        for k in range(5):
            c.wait("ATTITUDE", 5.0)
            sent = c.last_time_boot_ms * 1e-3  # vehicle time now (within 10 ms + latency)
            c.mav.timesync_send(0, 1000 + k)
            tag = 1000 + k
            reply = c.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == tag, 5.0)  # noqa: B023
            delays.append(reply.tc1 * 1e-9 - sent)
        assert all(0.44 <= d <= 0.6 for d in delays), delays
        assert len({round(d, 3) for d in delays}) > 1  # jitter
        c.close()
    finally:
        server.stop()


def test_runs_are_deterministic_for_a_seed() -> None:
    data = {
        "physics": {
            "noise": {"accel_std_m_s2": 0.1, "gyro_std_rad_s": 0.01},
            "wind": {"gust_std_m_s": 1.0},
        },
        "spawn": {"vehicles": [{"airborne": True, "pos_ned_m": [0.0, 0.0, -10.0]}]},
        "run": {"seed": 5},
    }
    results = []
    for _ in range(2):
        cfg = parse_config_dict(data)
        rt = VehicleRuntime(cfg, 0, boot_unix_s=0.0, transport_for=lambda lc, i: MemoryTransport())
        try:
            rt.advance_to(3.0)
            results.append((rt.vehicle.state, rt.vehicle.imu_sample()))
        finally:
            rt.close()
    assert results[0] == results[1]
    assert all(math.isfinite(v) for v in results[0][0].pos_ned_m)


def test_python_m_sim_help() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "sim", "--help"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=30,
        check=False,
    )
    assert out.returncode == 0 and "--port-offset" in out.stdout and "14540" in out.stdout


def _children(pid: int) -> list[int]:
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"  # a zombie has ended; only its exit status waits to be collected


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_workers_end_when_the_parent_is_killed(sim_process: Callable[..., SimProcess]) -> None:
    """SIGKILL of the parent of a multi-process run leaves no simulator worker behind."""
    sim = sim_process(vehicles=2, speed=5, args=["--processes", "2"])
    for i in range(2):
        assert sim.client(sim.onboard_port(i)).target_system == i + 1  # both workers run
    workers = [p for p in _children(sim.proc.pid) if _alive(p)]
    assert len(workers) >= 2, workers
    sim.proc.send_signal(signal.SIGKILL)
    sim.proc.wait(5)
    end = time.monotonic() + 10.0
    while time.monotonic() < end and any(_alive(p) for p in workers):
        time.sleep(0.05)  # polling the condition (workers gone) until the deadline
    assert not [p for p in workers if _alive(p)], "orphaned simulator workers"
