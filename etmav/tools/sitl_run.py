"""One software-in-the-loop run: the simulator with the scenario's vehicles and one ``etmav fly``
per vehicle, in child processes this module owns (every one of them is stopped when the run
ends, however it ends), and the run's summary.

Order: the daemons start first and each says when its link is open (``--ready-fd``), then the
simulator, so that its first telemetry finds every socket open and read.
"""

from __future__ import annotations

import dataclasses
import json
import os
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from etmav.core import clock
from etmav.core.child import python_module
from etmav.core.config_reader import Reader, merge_mappings
from etmav.core.errors import ConfigError, ParameterError, check_number
from etmav.core.files import write_text_atomic
from etmav.core.scenario import MAX_DURATION_S, WORLD_SECTIONS, Scenario, VehicleSpec
from etmav.mav.signing import derive_key, read_key, write_key
from etmav.mav.url import parse_url
from etmav.scheduler.channel import ChannelConfig
from etmav.tools.run_children import (
    Children,
    RunInterrupted,
    check_ports_free,
    held_signals,
    last_line,
    wait_ready,
)
from etmav.tools.sitl_progress import ProgressLine
from sim.config import SimConfig, parse_config, world_record
from sim.mav.telemetry import autopilot_uid

#: PX4 SITL's onboard ports of instance 0 (instance i adds i): the simulator binds 14580 and
#: sends to 14540, where the companion listens.
ONBOARD_SEND_PORT = 14540
#: ``etmav planner``'s port (plus the run's offset): 9 mod 20, so that it meets no other run's
#: port block (PX4's bases are 0 and 10 mod 20, a block adds the vehicle index) below 9 vehicles
PLANNER_PORT = 15009
#: where the simulator binds vehicle i's onboard and ground-station links (plus K + i)
SIM_ONBOARD_BIND_PORT = 14580
SIM_GCS_BIND_PORT = 18570
#: How long a daemon may take from its start to an open link (imports, the controller).
READY_TIMEOUT_S = 60.0
#: connect + prestream + take-off and ending, in simulated seconds, on top of launch + scenario
FLIGHT_MARGIN_S = 50.0
MAX_SPEED = 50.0
MAX_PORT_OFFSET = 40000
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


@dataclass(frozen=True)
class SitlOptions:
    speed: float = 1.0
    duration_s: float = 12.0
    ideal_rates: bool = False
    port_offset: int = 0
    verbose: bool = False
    #: the planner in a process of its own (``etmav planner``), the daemons its clients
    planner_process: bool = False
    #: the shared channel every plan link crosses (in the planner's process); None: ideal
    channel: ChannelConfig | None = None
    #: a planner already running (``udpout:HOST:PORT``): the daemons its clients, none started
    external_planner: str | None = None
    #: MAVLink 2 signing everywhere: with ``signing_key`` (a key file), else a new key in OUT
    signing: bool = False
    signing_key: str | None = None
    #: the simulator's ground-station links too (``etmav sim`` without ``--no-gcs``)
    gcs_link: bool = False
    #: show every vehicle's phase and distance while it flies (etmav.tools.sitl_progress)
    progress: bool = False

    def __post_init__(self) -> None:
        check_number("speed", self.speed, gt=0, le=MAX_SPEED)
        check_number("duration_s", self.duration_s, gt=0, le=MAX_DURATION_S, unit="s")
        if not 0 <= self.port_offset <= MAX_PORT_OFFSET:
            raise ParameterError(
                "port_offset", f"must be in [0, {MAX_PORT_OFFSET}], got {self.port_offset}"
            )
        if self.channel is not None and not self.planner_process:
            raise ParameterError("channel", "needs the planner in its own process")

        if self.external_planner is not None:
            if self.planner_process:
                raise ParameterError(
                    "external_planner",
                    "a running planner excludes one started here (--planner-process, "
                    "--channel radio: the channel is the running planner's)",
                )
            if parse_url(self.external_planner, "--planner").kind != "udpout":
                raise ParameterError(
                    "external_planner", f"must be udpout:HOST:PORT, got {self.external_planner!r}"
                )

    @property
    def planner_url(self) -> str:
        return f"127.0.0.1:{PLANNER_PORT + self.port_offset}"

    @property
    def remote_planner(self) -> bool:
        return self.planner_process or self.external_planner is not None


def sim_config(scenario: Scenario, *, speed: float, ideal_rates: bool) -> dict[str, Any]:
    """The simulator's YAML for the scenario: one spawn per vehicle, the world's NED frame the
    scenario's (each vehicle's local frame in it where its ``frame`` says, else the same), and
    the scenario's world merged key by key over it."""
    spawns: list[dict[str, Any]] = []
    for v in scenario.vehicles:
        s = v.spawn
        if s.kind == "ground":
            spawn: dict[str, Any] = {"pos_ned_m": [s.position_ned_m[0], s.position_ned_m[1], 0.0]}
        else:
            spawn = {
                "pos_ned_m": list(s.position_ned_m),
                "airborne": True,
                "vel_ned_m_s": list(s.velocity_ned_m_s),
                "accel_ned_m_s2": list(s.acceleration_ned_m_s2),
            }
        if not v.frame.is_identity:  # the autopilot's local frame where the scenario says it is
            spawn["local_frame"] = v.frame.as_json()
        spawns.append(spawn)
    out: dict[str, Any] = {
        "physics": {"rate_loop_ideal": bool(ideal_rates)},
        "home": {"local_origin": "world"},
        "spawn": {"vehicles": spawns},
        "run": {"vehicles": len(spawns), "speed": float(speed), "seed": int(scenario.seed)},
    }
    out = merge_mappings(out, scenario.world or {})
    if scenario.noise is not None:
        out = merge_mappings(out, {"physics": {"noise": dict(scenario.noise)}})
    if scenario.faults is not None:
        out["network"] = {"onboard": {"faults": dict(scenario.faults)}}
    return out


def _world_paths(scenario: Scenario) -> dict[str, str]:
    """Where the scenario's world sections land in the simulator's config (inner -> outer),
    the most specific first."""
    paths = {"network.onboard.faults": "faults"}
    if scenario.noise is not None:
        paths["physics.noise"] = "noise"
    for section in WORLD_SECTIONS:
        paths[section] = f"world.{section}"
    return paths


def check_sim_config(cfg: dict[str, Any], scenario: Scenario) -> SimConfig:
    """The simulator's own reader on the run's config: a bad ``world``, ``faults`` or ``noise``
    key is a ConfigError at its path in the scenario file, before anything starts. The parsed
    config (the world flown)."""
    try:
        return parse_config(Reader(cfg, "", scenario.source))
    except ConfigError as exc:
        for inner, outer in _world_paths(scenario).items():
            if (
                exc.path == inner
                or exc.path.startswith(inner + ".")
                or exc.path.startswith(inner + "[")
            ):
                path = outer + exc.path[len(inner) :]
                raise ConfigError(path, exc.rule, source=scenario.source) from None
        raise


def _daemon_command(
    v: VehicleSpec, i: int, config: Path, out: Path, opts: SitlOptions, seed: int
) -> list[str]:
    cmd = [*python_module("etmav", "fly"), "--connect"]
    cmd += [f"udpin:127.0.0.1:{ONBOARD_SEND_PORT + opts.port_offset + i}"]
    cmd += ["--config", str(config), "--vehicle", v.name, "--out", str(out)]
    cmd += ["--speed", repr(opts.speed), "--seed", str(seed), "--system-id", str(i + 1)]
    cmd += ["--duration", repr(opts.duration_s)]
    cmd += ["--verbose"] if opts.verbose else []
    cmd += ["--no-lag-compensation"] if opts.ideal_rates else []
    if opts.external_planner is not None:
        cmd += ["--planner", opts.external_planner]
    elif opts.planner_process:
        cmd += ["--planner", f"udpout:{opts.planner_url}"]
    return cmd


def _planner_command(config: Path, out: Path, opts: SitlOptions) -> list[str]:
    cmd = python_module("etmav", "planner", "--listen", f"udpin:{opts.planner_url}")
    cmd += ["--config", str(config), "--out", str(out), "--speed", repr(opts.speed)]
    ch = opts.channel
    if ch is not None:
        cmd += ["--channel", "radio", "--capacity", repr(ch.capacity_bytes_s)]
        cmd += ["--latency", repr(ch.latency_s), "--loss", repr(ch.loss)]
        cmd += ["--policy", ch.policy, "--loss-seed", str(ch.seed)]
    return cmd


@dataclass(frozen=True)
class SigningFiles:
    """The key files of a signed run: each vehicle's own autopilot-link key (``OUT/NAME.key``,
    for its simulated autopilot and its daemon) and plan-link key (``OUT/NAME.plan.key``, for
    its daemon and the planner), both derived from the secret (``secret``, which no process of
    the run is given); no key opens another vehicle's link, nor another role's."""

    vehicles: list[str]
    plans: list[str]
    names: list[str]
    secret: str

    def planner_args(self) -> list[str]:
        """The planner's ``--plan-key NAME=FILE`` of every vehicle."""
        return _key_args([f"{n}={p}" for n, p in zip(self.names, self.plans, strict=True)],
                         "--plan-key")  # fmt: skip


def _signing_keys(scenario: Scenario, out: Path, opts: SitlOptions) -> SigningFiles | None:
    """A signed run's keys (None: unsigned): the secret is ``opts.signing_key`` or a new one in
    ``OUT/signing.key``; every vehicle's key is derived from it and its name (etmav keygen
    --from), so that companions never share a stream: with one key for all, one companion's
    genuine frames replayed into the other vehicle were accepted and locked its own out."""
    if not opts.signing:
        return None
    if opts.signing_key is not None:
        secret = read_key(opts.signing_key, "--signing-key")  # a bad key file stops the run here
        secret_path = opts.signing_key
    else:
        secret_path = str(out / "signing.key")
        secret = write_key(secret_path)
    paths = [out / f"{v.name}.key" for v in scenario.vehicles]
    plans = [out / f"{v.name}.plan.key" for v in scenario.vehicles]
    for v, path, plan in zip(scenario.vehicles, paths, plans, strict=True):
        write_key(path, derive_key(secret, v.name))
        write_key(plan, derive_key(secret, v.name, role="plan"))
    names = [v.name for v in scenario.vehicles]
    return SigningFiles([str(p) for p in paths], [str(p) for p in plans], names, secret_path)


def _key_args(keys: list[str], option: str = "--signing-key") -> list[str]:
    return [a for k in keys for a in (option, k)]


def fly_scenario(
    scenario: Scenario, out: Path, opts: SitlOptions, config_text: str
) -> dict[str, Any]:
    """Fly the scenario (``config_text`` is its YAML, handed to the daemons); the summary."""
    config = out / "scenario.yaml"  # what was flown, for the record and for the daemons
    write_text_atomic(config, config_text)
    sim_yaml = out / "sim.yaml"
    cfg = sim_config(scenario, speed=opts.speed, ideal_rates=opts.ideal_rates)
    world = world_record(check_sim_config(cfg, scenario))
    write_text_atomic(sim_yaml, yaml.safe_dump(cfg))
    signed = _signing_keys(scenario, out, opts)
    children = Children(out)
    codes: dict[str, int | None] = {}
    names = [v.name for v in scenario.vehicles]
    run_uid = secrets.randbits(56) | 1  # this run's: its daemons fly no other simulator
    check_ports_free(run_ports(opts, len(names)))
    try:
        _start_children(children, scenario, out, opts, signed, run_uid)
        budget = (FLIGHT_MARGIN_S + scenario.launch_s + opts.duration_s) / opts.speed + 30.0
        shown = ProgressLine(out, names, sys.stdout, clock.MonotonicClock().wall)
        try:
            sim_ended = children.wait_while(
                names, "sim", budget, codes, shown.tick if opts.progress else lambda: None
            )
        finally:
            shown.close()
    except RunInterrupted as exc:
        interrupted: str | None = exc.signal_name
        sim_ended = False
    else:
        interrupted = None
    finally:
        with held_signals() as held:  # a signal now: the stopping goes on, and it is told
            children.stop_all()  # the planner with the rest: it writes its accounting on SIGTERM
    with held_signals() as later:
        children.collect(codes, names)
        interrupted = interrupted or held.signal_name or later.signal_name
        summary = summarise(scenario, out, opts, codes, world, interrupted)
    summary["interrupted"] = interrupted or later.signal_name
    summary["run_uid"] = f"{run_uid:014x}"
    summary["simulator_failed"] = last_line(out / "sim.log") if sim_ended else None
    if sim_ended:
        summary["ok"] = False
        for v in summary["vehicles"]:
            v["docked"] = False
    return summary


def _start_children(
    children: Children,
    scenario: Scenario,
    out: Path,
    opts: SitlOptions,
    signed: SigningFiles | None,
    run_uid: int,
) -> None:
    """The planner (if in a process of its own), the daemons, each ready, then the simulator;
    the simulator's vehicles report ``run_uid`` and the daemons fly only those."""
    config = out / "scenario.yaml"
    keys = [] if signed is None else signed.vehicles
    plans = [] if signed is None else signed.plans
    if opts.planner_process:  # first: the daemons' first reports find it listening
        r, w = os.pipe()
        children.start(
            "planner",
            _planner_command(config, out, opts)
            + ["--ready-fd", str(w), *([] if signed is None else signed.planner_args())],
            pass_fds=(w,),
        )
        os.close(w)
        wait_ready([r], READY_TIMEOUT_S)
    ready = []
    for i, v in enumerate(scenario.vehicles):
        r, w = os.pipe()
        cmd = _daemon_command(v, i, config, out, opts, scenario.seed) + ["--ready-fd", str(w)]
        cmd += _key_args(keys[i : i + 1])
        cmd += ["--autopilot-uid", f"{autopilot_uid(run_uid, i + 1):x}"]
        if opts.planner_process:  # the plan link: its own key, not the autopilot link's
            cmd += _key_args(plans[i : i + 1], "--plan-signing-key")
        children.start(v.name, cmd, pass_fds=(w,))
        os.close(w)
        ready.append(r)
    wait_ready(ready, READY_TIMEOUT_S)
    sim_cmd = python_module("sim", "--config", str(out / "sim.yaml"))
    sim_cmd += [] if opts.gcs_link else ["--no-gcs"]
    sim_cmd += ["--log-level", "WARNING", "--port-offset", str(opts.port_offset)]
    sim_cmd += ["--uid", f"{run_uid:x}"]
    if len(scenario.vehicles) <= 2:  # a pair hovers on a fifth of a core: no worker to spawn
        sim_cmd += ["--processes", "1"]
    sim_cmd += ["--summary", str(out / "sim_summary.json"), *_key_args(keys)]
    children.start("sim", sim_cmd)


def run_ports(opts: SitlOptions, vehicles: int) -> list[int]:
    """Every UDP port the run's processes bind on 127.0.0.1."""
    k = opts.port_offset
    ports = [ONBOARD_SEND_PORT + k + i for i in range(vehicles)]
    ports += [SIM_ONBOARD_BIND_PORT + k + i for i in range(vehicles)]
    ports += [SIM_GCS_BIND_PORT + k + i for i in range(vehicles)] if opts.gcs_link else []
    ports += [PLANNER_PORT + k] if opts.planner_process else []
    return ports


def summarise(
    scenario: Scenario,
    out: Path,
    opts: SitlOptions,
    codes: dict[str, int | None],
    world: dict[str, Any] | None = None,
    interrupted: str | None = None,
) -> dict[str, Any]:
    """``world``: the simulated world flown (:func:`sim.config.world_record`); ``interrupted``:
    the stop signal that ended the run (a daemon without a result then did not die: the run
    stopped it before it flew)."""
    vehicles = [_vehicle_entry(v, out, codes.get(v.name), interrupted) for v in scenario.vehicles]
    planner = _planner_accounting(out) if opts.planner_process else None
    for e in vehicles:
        e["links"] = _vehicle_links(e, planner)
        # exit 0 is the daemon's own verdict: within both tolerances at the scenario's end
        e["docked"] = e["exit_code"] == 0 and not e["failsafes"]
    ok = all(e["docked"] for e in vehicles)
    return {
        "duration_s": opts.duration_s,
        "wall_s": None,
        "speed": opts.speed,
        "seed": scenario.seed,
        "ideal_rates": opts.ideal_rates,
        "planner": opts.external_planner or ("process" if opts.planner_process else "in_process"),
        "channel": "radio" if opts.channel is not None else "ideal",
        "channel_config": None if opts.channel is None else dataclasses.asdict(opts.channel),
        "ok": ok,
        "tolerance_m": scenario.tolerance_m,
        "tolerance_m_s": scenario.tolerance_m_s,
        "world": world,
        "links": _run_links(vehicles),
        "max_queue_delay_s": max((e["links"]["max_queue_delay_s"] for e in vehicles), default=0.0),
        "planner_rejected": None if planner is None else planner.get("rejected", {}),
        "planner_cpu_s": None if planner is None else planner.get("cpu_s"),
        "vehicles": vehicles,
    }


def _planner_accounting(out: Path) -> dict[str, Any] | None:
    path = out / "planner.json"
    return json.loads(path.read_text()) if path.exists() else None


def _vehicle_links(e: dict[str, Any], planner: dict[str, Any] | None) -> dict[str, Any]:
    """Messages and wire bytes of the vehicle's two links: the plan link as the channel carried
    it (both directions: the planner's accounting) or, in process, as the daemon counted it;
    the setpoint link as the daemon sent it."""
    d = e["details"]
    sp = d.get("setpoint_link", {"messages": e.get("setpoints_sent") or 0, "bytes": 0})
    pl = d.get("plan_link", {})
    daemon_side = {
        "reports_sent": pl.get("event_reports", {}).get("messages", 0),
        "plans_received": pl.get("plans", {}).get("messages", 0),
    }
    mine = (planner or {}).get("vehicles", {}).get(e["name"]) if planner is not None else None
    if mine is not None:
        rep, plan = mine["report"], mine["plan"]
        link = {
            "messages": rep["messages"] + plan["messages"],
            "bytes": rep["bytes"] + plan["bytes"],
        }
        planner_side = {
            "reports_received": rep["messages"],
            "plans_sent": plan["messages"],
            "lost": rep["lost"] + plan["lost"],
            "dropped": rep["dropped"] + plan["dropped"],
        }
        delay = max(rep["max_queue_delay_s"], plan["max_queue_delay_s"])
    else:
        link = {
            "messages": sum(pl.get(k, {}).get("messages", 0) for k in ("plans", "event_reports")),
            "bytes": sum(pl.get(k, {}).get("bytes", 0) for k in ("plans", "event_reports")),
        }
        planner_side, delay = None, 0.0
    return {
        "plan": link,
        "setpoint": {"messages": sp["messages"], "bytes": sp["bytes"]},
        "plan_daemon_side": daemon_side,
        "plan_planner_side": planner_side,
        "max_queue_delay_s": delay,
    }


def _run_links(vehicles: list[dict[str, Any]]) -> dict[str, dict[str, int]]:
    return {
        k: {f: sum(e["links"][k][f] for e in vehicles) for f in ("messages", "bytes")}
        for k in ("plan", "setpoint")
    }


def _vehicle_entry(
    v: VehicleSpec, out: Path, code: int | None, interrupted: str | None = None
) -> dict[str, Any]:
    path = out / f"{v.name}.json"
    if path.exists():
        res = json.loads(path.read_text())
    else:
        died = {"t": None, "kind": "daemon_died", "detail": f"{v.name}.log"}
        if interrupted is not None:  # the run stopped it before it had a flight to tell
            died = {"t": None, "kind": "not_flown", "detail": f"stopped by the run's {interrupted}"}
        elif code == 0:  # it flew and ended well, and its result is lost: not docked, not vouched
            lost = f"exit 0, but {v.name}.json was not written (a full disk? see {v.name}.log)"
            died = {"t": None, "kind": "no_result", "detail": lost}
        res = {"name": v.name, "target_ned_m": list(v.target_ned_m), "failsafes": [died]}
        res |= {"events": [], "setpoints_sent": 0}
    # the per-vehicle result names units (target_ned_m); summary.json keeps the keys
    entry = {k: res.get("target_ned_m" if k == "target_ned" else k) for k in SUMMARY_KEYS}
    entry["exit_code"] = code
    entry["details"] = {k: res[k] for k in res if k not in SUMMARY_KEYS and k != "target_ned_m"}
    entry["tlog"] = f"{v.name}.tlog"
    return entry
