"""Run the PX4-like MAVLink multirotor simulator.

Each vehicle i (system id i+1) binds UDP onboard-bind+i and sends to onboard-send+i (PX4 SITL:
14580 -> 14540), and has a ground-station link gcs-bind+i -> gcs-send+i (18570 -> 14550).
Connect MAVSDK with udpin://127.0.0.1:14540, pymavlink with udpin:127.0.0.1:14540.

Examples:
  etmav sim --config configs/sim/quad.yaml
  etmav sim --serial pty --baud 921600        # the onboard link on a new pseudo-terminal
  etmav sim --serial pty --serial-corrupt 0.01 --seed 3   # 1 % of the line's bytes corrupted
  python -m sim --vehicles 2 --speed 10 --seed 3 --port-offset 1000
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

from etmav.core.errors import ConfigError
from etmav.core.files import FileWriteError, write_text_atomic
from sim.config import (
    SimConfig,
    check_signing,
    load_config,
    parse_param_override,
    signing_from_files,
)
from sim.mav.serial_link import LineNoise
from sim.runtime import TransportFactory
from sim.serial_lines import line_report, serial_transports
from sim.server import SimServer

log = logging.getLogger("sim")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="YAML",
        help="simulator config (default: built-in PX4 SITL defaults; see configs/sim/quad.yaml)",
    )
    parser.add_argument(
        "--vehicles",
        type=int,
        metavar="N",
        help="number of vehicles (config: run.vehicles, default 1)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        metavar="F",
        help="simulated time runs F times faster than wall time (config: run.speed, default 1)",
    )
    parser.add_argument("--seed", type=int, metavar="S", help="random seed (noise, wind, faults)")
    parser.add_argument(
        "--uid",
        metavar="HEX",
        help="this run's id, up to 14 hex digits: every vehicle's AUTOPILOT_VERSION uid is it "
        "with the system id in the low byte (etmav sitl gives one, and its daemons fly only a "
        "simulator that reports it)",
    )
    _configure_links(parser)
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set a PX4 parameter at boot (repeatable), e.g. COM_DISARM_PRFLT=-1",
    )
    parser.add_argument(
        "--processes",
        type=int,
        metavar="P",
        help="worker processes for "
        "--vehicles N (default: min(N, CPUs)); 1 runs all in this process",
    )
    parser.add_argument(
        "--log-level", default="INFO", choices=["DEBUG", "INFO", "WARNING", "ERROR"]
    )
    parser.add_argument(
        "--summary",
        metavar="FILE",
        help="write the run's summary here as JSON when it stops (per vehicle: mode, armed, what "
        "every link sent and received, every frame dropped by reason)",
    )
    parser.add_argument(
        "--signing-key",
        action="append",
        metavar="FILE",
        help="MAVLink 2 signing with this key (etmav keygen, mode 0600) on every link: every frame "
        "sent is signed, unsigned, wrongly signed and replayed ones are refused and counted "
        "(config: network.signing; its mode, PX4's MAV_SIGN_CFG, is 1 unless it says otherwise); "
        "once for all vehicles, or once per vehicle in system-id order",
    )


def _configure_links(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--host", metavar="ADDR", help="address to bind and send to (default 127.0.0.1)"
    )
    parser.add_argument(
        "--port-offset",
        type=int,
        default=0,
        metavar="K",
        help="add K to all four base ports (tests: free ports)",
    )
    parser.add_argument(
        "--onboard-bind", type=int, metavar="PORT", help="onboard link bind base port (14580)"
    )
    parser.add_argument(
        "--onboard-send", type=int, metavar="PORT", help="onboard link send base port (14540)"
    )
    parser.add_argument(
        "--gcs-bind", type=int, metavar="PORT", help="ground link bind base (18570)"
    )
    parser.add_argument(
        "--gcs-send", type=int, metavar="PORT", help="ground link send base (14550)"
    )
    parser.add_argument("--no-gcs", action="store_true", help="no ground-station link")
    parser.add_argument(
        "--serial",
        metavar="PATH",
        help="serve the onboard links on serial lines instead of UDP: tty PATHs, one per vehicle "
        "and comma-separated (a port, one end of a socat pair), or 'pty' for a pseudo-terminal per "
        "vehicle that the simulator creates and prints",
    )
    parser.add_argument(
        "--serial-corrupt",
        type=float,
        default=0.0,
        metavar="P",
        help="corrupt each byte on the serial lines, both ways, with probability P in [0, 0.5] "
        "(seeded by --seed); the lines' counters are printed at the end",
    )
    parser.add_argument(
        "--baud",
        type=int,
        default=921600,
        metavar="B",
        help="the serial line's rate, enforced on the bytes sent (default 921600, 8N1)",
    )


def build_config(args: argparse.Namespace) -> SimConfig:
    """The config file with the command line's overrides applied (raises ConfigError)."""
    cfg = load_config(args.config)
    changes: dict[str, object] = {**_run_changes(args), **_link_changes(args, cfg)}
    if args.param:
        params = dict(cfg.params)
        for text in args.param:
            name, value = parse_param_override(text)
            params[name] = value
        changes["params"] = params
    if args.signing_key:
        mode = None if cfg.signing is None else cfg.signing.mode
        changes["signing"] = signing_from_files(args.signing_key, mode, "--signing-key")
    cfg = cfg.with_overrides(**changes)
    check_signing(cfg, "--signing-key")
    if args.port_offset:
        cfg = cfg.with_port_offset(args.port_offset)
    top = cfg.vehicles - 1
    for lc in (cfg.onboard, cfg.gcs):
        for port in (lc.bind_port, lc.send_port):
            if not 1 <= port <= 65535 - top:
                raise ConfigError(f"{lc.name} port", f"{port} (+{top}) is not a valid UDP port")
    return cfg


def _run_changes(args: argparse.Namespace) -> dict[str, object]:
    changes: dict[str, object] = {}
    if args.vehicles is not None:
        if not 1 <= args.vehicles <= 64:
            raise ConfigError("--vehicles", f"must be in [1, 64], got {args.vehicles}")
        changes["vehicles"] = args.vehicles
    if args.speed is not None:
        if not 0 < args.speed <= 1000:
            raise ConfigError("--speed", f"must be in (0, 1000], got {args.speed}")
        changes["speed"] = args.speed
    if args.seed is not None:
        if args.seed < 0:
            raise ConfigError("--seed", f"must be >= 0, got {args.seed}")
        changes["seed"] = args.seed
    if args.host is not None:
        changes["host"] = args.host
    if args.uid is not None:
        changes["run_uid"] = parse_run_uid(args.uid, "--uid")
    return changes


def parse_run_uid(text: str, option: str) -> int:
    """A run id: 1 to 14 hex digits, not zero."""
    try:
        value = int(text, 16)
    except ValueError:
        value = -1
    if not 0 < value < 1 << 56:
        raise ConfigError(option, f"must be 1 to 14 hex digits, not zero, got {text!r}")
    return value


def _link_changes(args: argparse.Namespace, cfg: SimConfig) -> dict[str, object]:
    onboard, gcs = cfg.onboard, cfg.gcs
    ports = (
        ("onboard", "bind_port", args.onboard_bind),
        ("onboard", "send_port", args.onboard_send),
        ("gcs", "bind_port", args.gcs_bind),
        ("gcs", "send_port", args.gcs_send),
    )
    for link, key, value in ports:
        if value is None:
            continue
        if link == "onboard":
            onboard = dataclasses.replace(onboard, **{key: value})
        else:
            gcs = dataclasses.replace(gcs, **{key: value})
    if args.no_gcs:
        gcs = dataclasses.replace(gcs, enabled=False)
    return {"onboard": onboard, "gcs": gcs}


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(
        level=getattr(logging, args.log_level, logging.INFO),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    # deferred: importing the server pulls in the physics and sockets
    from sim.processes import banner, default_processes, run_processes

    try:
        cfg = build_config(args)
    except ConfigError as exc:
        print(f"sim: config error: {exc}", file=sys.stderr)
        return 2
    processes = args.processes if args.processes is not None else default_processes(cfg.vehicles)
    if processes < 1:
        print("sim: config error: --processes must be >= 1", file=sys.stderr)
        return 2
    stop = threading.Event()
    server: SimServer | None = None

    def on_signal(signum: int, _frame: object) -> None:
        log.info("sim: %s, stopping", signal.Signals(signum).name)
        stop.set()
        if server is not None:
            server.request_stop()

    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, on_signal)
    if processes == 1 or cfg.vehicles == 1 or args.serial is not None:
        try:
            server = SimServer(cfg, transport_for=_serial_transports(args, cfg))
        except OSError as exc:
            print(f"sim: cannot open the simulator's links: {exc.strerror or exc}", file=sys.stderr)
            return 1
        log.info("%s", banner(cfg, cfg.speed))
        return _run_here(server, stop, args.summary, serial=args.serial is not None)
    log.info("%s (%d processes)", banner(cfg, cfg.speed), processes)
    summaries: list[dict[str, Any]] | None = None if args.summary is None else []
    rc = run_processes(cfg, cfg.speed, processes, stop, summaries)
    log.info("sim: stopped")
    if args.summary is not None and summaries is not None:
        write_summary(args.summary, cfg, summaries)
    return rc


def _run_here(
    server: SimServer, stop: threading.Event, summary: str | None, *, serial: bool = False
) -> int:
    if stop.is_set():
        server.close()
        return 0
    try:
        stats = server.run()
    finally:
        server.close()
    for line in line_report(stats.per_vehicle) if serial else []:
        print(line, flush=True)
    log.info(
        "sim: stopped after %.1f s simulated in %.1f s wall (%.1fx)",
        stats.sim_s,
        stats.wall_s,
        stats.realtime_factor,
    )
    if summary is not None:
        write_summary(summary, server.config, stats.per_vehicle)
    return 0


def write_summary(path: str, cfg: SimConfig, vehicles: list[dict[str, Any]]) -> None:
    """``--summary``: every vehicle's counters (a vehicle whose worker died is missing), and
    how the links were signed (never the key)."""
    text = json.dumps(
        {
            "vehicles": sorted(vehicles, key=lambda v: int(v["system_id"])),
            "signing": None if cfg.signing is None else cfg.signing.summary(),
        },
        indent=1,
    )
    try:
        write_text_atomic(path, text + "\n")  # whole or not at all: never an empty summary
    except FileWriteError as exc:
        print(f"sim: {exc}", file=sys.stderr)


def _serial_transports(args: argparse.Namespace, cfg: SimConfig) -> TransportFactory | None:
    """With ``--serial``: the onboard links on those ttys (or new ptys, whose paths are printed)."""
    if args.serial is None:
        if args.serial_corrupt:
            raise ConfigError("--serial-corrupt", "needs --serial")
        return None
    try:
        noise = LineNoise(args.serial_corrupt, cfg.seed)
    except ValueError as exc:
        raise ConfigError("--serial-corrupt", str(exc)) from None
    return serial_transports(args.serial, args.baud, cfg, noise)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m sim",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except ConfigError as exc:
        print(f"sim: config error: {exc}", file=sys.stderr)
        return 2
