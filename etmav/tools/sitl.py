"""Fly a scenario in software-in-the-loop: the in-repo PX4-like simulator with the scenario's
vehicles, one companion daemon (`etmav fly`) per vehicle, then a summary and figures.

    etmav sitl                                   # configs/docking.yaml: the paper's figure 2
    etmav sitl --seed 7 --speed 2 --out out/sitl --json out/sitl/summary.json

Writes into OUT: ``summary.json`` (per vehicle: final position error and speed at the end of the
scenario, max tilt, events, failsafes, setpoints sent), one ``NAME.tlog`` per vehicle (every
MAVLink packet in and out), ``NAME_events.csv``, ``NAME_trace.csv``, ``NAME.json``, the
simulator's config and log, and the figures ``trajectories_3d.png``, ``thrust.png``,
``errors.png``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import yaml

from etmav.core import clock
from etmav.core.defaults import resolve
from etmav.core.errors import ConfigError
from etmav.core.scenario import Scenario, read_scenario

#: PX4 SITL's onboard ports of instance 0 (instance i adds i): the simulator binds 14580 and
#: sends to 14540, where the companion listens.
ONBOARD_SEND_PORT = 14540
SUMMARY_KEYS = (
    "name",
    "target_ned",
    "final_position_error_m",
    "final_speed_m_s",
    "max_tilt_deg",
    "max_tilt_flying_deg",
    "events",
    "failsafes",
    "setpoints_sent",
)


def _num(x: float | None) -> float:
    return math.nan if x is None else float(x)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        default="docking",
        metavar="FILE|NAME",
        help="scenario YAML, or the name of a default config (default: docking, the paper's "
        "figure 2; see etmav config list)",
    )
    parser.add_argument(
        "--out", default="out/sitl", metavar="DIR", help="output directory (out/sitl)"
    )
    parser.add_argument("--json", metavar="FILE", help="also write the summary here")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="F",
        help="simulated time runs F times faster than wall time (default 1)",
    )
    parser.add_argument(
        "--seed", type=int, help="override scenario.seed (the random initial states)"
    )
    parser.add_argument("--duration", type=float, metavar="S", help="override scenario.duration_s")
    parser.add_argument(
        "--ideal-rates",
        action="store_true",
        help="the simulator's rate loop is ideal (zero lag): checks the transformation",
    )
    parser.add_argument(
        "--port-offset",
        type=int,
        default=0,
        metavar="K",
        help="shift every simulator/daemon port by K (parallel runs, tests)",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("-v", "--verbose", action="store_true", help="daemons log their phases")


def sim_config(scenario: Scenario, *, speed: float, ideal_rates: bool) -> dict[str, Any]:
    """The simulator's YAML for the scenario: one spawn per vehicle, one world-fixed NED frame."""
    spawns: list[dict[str, Any]] = []
    for v in scenario.vehicles:
        s = v.spawn
        if s.kind == "ground":
            spawns.append({"pos_ned_m": [s.position_ned_m[0], s.position_ned_m[1], 0.0]})
        else:
            spawns.append(
                {
                    "pos_ned_m": list(s.position_ned_m),
                    "airborne": True,
                    "vel_ned_m_s": list(s.velocity_ned_m_s),
                    "accel_ned_m_s2": list(s.acceleration_ned_m_s2),
                }
            )
    return {
        "physics": {"rate_loop_ideal": bool(ideal_rates)},
        "home": {"local_origin": "world"},
        "spawn": {"vehicles": spawns},
        "run": {"vehicles": len(spawns), "speed": float(speed), "seed": int(scenario.seed)},
    }


def run(args: argparse.Namespace) -> int:
    if not 0 < args.speed <= 50:
        raise ConfigError("--speed", f"must be in (0, 50], got {args.speed}")
    if not 0 <= args.port_offset <= 40000:
        raise ConfigError("--port-offset", f"must be in [0, 40000], got {args.port_offset}")
    source = resolve(args.config)
    scenario = read_scenario(source.reader())
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("--seed", f"must be >= 0, got {args.seed}")
        scenario = scenario.with_seed(args.seed)
    duration = scenario.duration_s if args.duration is None else float(args.duration)
    if not duration > 0:
        raise ConfigError("--duration", f"must be > 0, got {duration}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.json"):
        old.unlink()
    wall = clock.MonotonicClock()
    summary = fly_scenario(
        scenario,
        out,
        speed=args.speed,
        duration_s=duration,
        ideal_rates=args.ideal_rates,
        port_offset=args.port_offset,
        config_text=source.text,
        verbose=args.verbose,
    )
    summary["wall_s"] = wall.wall()
    text = json.dumps(summary, indent=1) + "\n"
    (out / "summary.json").write_text(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text)
    if not args.no_plots:
        from etmav.tools.sitl_plots import plot_run

        plot_run(out, summary["vehicles"])
    for v in summary["vehicles"]:
        print(
            f"{v['name']}: error {v['final_position_error_m'] * 100 if v['final_position_error_m'] is not None else math.nan:.2f} cm, "
            f"speed {v['final_speed_m_s'] * 100 if v['final_speed_m_s'] is not None else math.nan:.2f} cm/s "
            f"at t = {duration:g} s, max tilt {_num(v['max_tilt_deg']):.1f} deg, "
            f"{len(v['events'])} events, failsafes {[f['kind'] for f in v['failsafes']]}"
        )
    print(f"wall {summary['wall_s']:.1f} s; wrote {out / 'summary.json'}")
    return 0 if summary["ok"] else 1


#: How long a daemon may take from its start to an open link (imports, the controller).
READY_TIMEOUT_S = 60.0


def _wait_ready(fds: list[int], timeout_s: float) -> None:
    """Wait until every daemon wrote its ready line (or died: EOF), so that the simulator's first
    telemetry finds every socket open and read; close the pipes."""
    pending = list(fds)
    deadline = clock.MonotonicClock()
    try:
        while pending and deadline.wall() < timeout_s:
            readable, _, _ = select.select(pending, [], [], max(0.0, timeout_s - deadline.wall()))
            for fd in readable:
                os.read(fd, 64)  # the ready line, or b"" when the daemon exited first
                pending.remove(fd)
    finally:
        for fd in fds:
            os.close(fd)


def fly_scenario(
    scenario: Scenario,
    out: Path,
    *,
    speed: float,
    duration_s: float,
    ideal_rates: bool,
    port_offset: int,
    config_text: str,
    verbose: bool = False,
) -> dict[str, Any]:
    """Start the simulator and the daemons, wait for the daemons, stop the simulator; the
    summary (without wall time)."""
    sim_yaml = out / "sim.yaml"
    config_path = out / "scenario.yaml"  # what was flown, for the record and for the daemons
    config_path.write_text(config_text)
    sim_yaml.write_text(yaml.safe_dump(sim_config(scenario, speed=speed, ideal_rates=ideal_rates)))
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    daemons: list[tuple[str, subprocess.Popen[bytes], Any]] = []
    ready: list[int] = []
    sim_log = open(out / "sim.log", "wb")  # noqa: SIM115 - closed below
    sim: subprocess.Popen[bytes] | None = None
    try:
        for i, v in enumerate(scenario.vehicles):
            port = ONBOARD_SEND_PORT + port_offset + i
            cmd = [
                sys.executable,
                "-m",
                "etmav",
                "fly",
                "--connect",
                f"udpin:127.0.0.1:{port}",
                "--config",
                str(config_path),
                "--vehicle",
                v.name,
                "--out",
                str(out),
                "--speed",
                repr(speed),
                "--seed",
                str(scenario.seed),
                "--system-id",
                str(i + 1),
                "--duration",
                repr(duration_s),
            ]
            if verbose:
                cmd.append("--verbose")
            if ideal_rates:
                cmd.append("--no-lag-compensation")
            log = open(out / f"{v.name}.log", "wb")  # noqa: SIM115 - closed below
            ready_r, ready_w = os.pipe()
            cmd += ["--ready-fd", str(ready_w)]
            proc = subprocess.Popen(
                cmd, stdout=log, stderr=subprocess.STDOUT, env=env, pass_fds=(ready_w,)
            )
            os.close(ready_w)
            daemons.append((v.name, proc, log))
            ready.append(ready_r)
        _wait_ready(ready, READY_TIMEOUT_S)
        sim_cmd = [
            sys.executable,
            "-m",
            "sim",
            "--config",
            str(sim_yaml),
            "--no-gcs",
            "--log-level",
            "WARNING",
        ]
        if port_offset:
            sim_cmd += ["--port-offset", str(port_offset)]
        sim = subprocess.Popen(sim_cmd, stdout=sim_log, stderr=subprocess.STDOUT, env=env)
        # connect + prestream + launch + scenario + ending, in simulated seconds, then margin
        budget_s = (10.0 + scenario.launch_s + duration_s + 40.0) / speed + 30.0
        deadline = clock.MonotonicClock()
        codes: dict[str, int | None] = {}
        for name, proc, _ in daemons:
            left = max(1.0, budget_s - deadline.wall())
            try:
                codes[name] = proc.wait(left)
            except subprocess.TimeoutExpired:
                proc.send_signal(signal.SIGTERM)
                try:
                    codes[name] = proc.wait(10)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    codes[name] = proc.wait()
    finally:
        for _, proc, log in daemons:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            log.close()
        if sim is not None and sim.poll() is None:
            sim.send_signal(signal.SIGTERM)
            try:
                sim.wait(10)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
        sim_log.close()
    vehicles = []
    ok = True
    for i, v in enumerate(scenario.vehicles):
        path = out / f"{v.name}.json"
        if path.exists():
            res = json.loads(path.read_text())
        else:
            res = {
                "name": v.name,
                "target_ned_m": list(v.target_ned_m),
                "final_position_error_m": None,
                "final_speed_m_s": None,
                "max_tilt_deg": None,
                "max_tilt_flying_deg": None,
                "events": [],
                "failsafes": [
                    {"t": None, "kind": "daemon_died", "detail": (out / f"{v.name}.log").name}
                ],
                "setpoints_sent": 0,
            }
        # the per-vehicle result names units (target_ned_m); summary.json keeps the keys
        entry = {k: res.get("target_ned_m" if k == "target_ned" else k) for k in SUMMARY_KEYS}
        entry["exit_code"] = codes.get(v.name)
        entry["details"] = {k: res[k] for k in res if k not in SUMMARY_KEYS and k != "target_ned_m"}
        entry["tlog"] = f"{v.name}.tlog"
        ok = ok and codes.get(v.name) == 0 and not entry["failsafes"]
        vehicles.append(entry)
    return {
        "duration_s": duration_s,
        "wall_s": None,
        "speed": speed,
        "seed": scenario.seed,
        "ideal_rates": ideal_rates,
        "ok": ok,
        "vehicles": vehicles,
    }
