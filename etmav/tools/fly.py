"""Fly one PX4 vehicle with the event-triggered multi-mode MPC, as its offboard companion.

    etmav fly --connect udpin:127.0.0.1:14540 --config configs/docking.yaml --vehicle left

waits for the autopilot's heartbeat, requests telemetry, streams body-rate and thrust setpoints
(SET_ATTITUDE_TARGET), arms if needed, switches to OFFBOARD, flies the vehicle to its target for
the scenario's duration and ends in HOLD (or LAND). Ctrl-C / SIGTERM stops the stream and commands
HOLD (or LAND, ``session.signal_action``). Every MAVLink packet in and out goes to
``OUT/NAME.tlog``; events, trace and a result summary to ``OUT/NAME_*.csv`` / ``OUT/NAME.json``.

This daemon targets PX4: SET_ATTITUDE_TARGET's thrust is a normalised collective thrust there
(ArduPilot reads it as a climb rate unless GUID_OPTIONS bit 3 is set).

Started again with the same --out after it died in flight, it joins the flight from the
vehicle's current state (no second take-off or launch), out of HOLD (or --take-over), never out
of PX4's own RETURN or LAND.

Before it arms the vehicle or takes it into OFFBOARD, the daemon runs the preflight checklist
(etmav.companion.preflight): the autopilot answers, the streams it needs arrive at the rates asked
(measured), MPC_THR_HOVER, COM_OF_LOSS_T and COM_OBL_RC_ACT read back, the estimate finite, the
clock offsets agree, signing as configured. ``--preflight`` runs only that and prints it, pass or
fail per line (OUT/NAME_preflight.json, OUT/NAME_preflight.tlog): nothing armed, no mode commanded.

Exit codes: 0 flown, within the scenario's tolerance at its end (--preflight: the checklist
passed); 1 a failsafe ended the flight (or the autopilot refused it, or an I/O error); 2 bad
usage or config, nothing flown; 3 flown to the end, outside the tolerance; 4 interrupted by
SIGINT/SIGTERM (the vehicle left in HOLD or LAND); 5 the preflight checklist failed (nothing
armed, no mode commanded).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import json
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Any

from etmav.companion.daemon import Daemon, ExpectedAutopilot
from etmav.companion.executor import AxisExecutor
from etmav.companion.outputs import OutputsWriter
from etmav.companion.planner import AxisPlanner
from etmav.companion.recorder import finite_json
from etmav.companion.telemetry import WANTED_IDS
from etmav.core.clock import MonotonicClock, wall_time
from etmav.core.daemon_config import DaemonConfig
from etmav.core.errors import ConfigError, EtmavError, ProtocolError, options
from etmav.core.exits import EXIT_INTERRUPTED, EXIT_OK, EXIT_PREFLIGHT
from etmav.core.files import write_text_atomic
from etmav.core.scenario import DaemonTarget, load_scenario
from etmav.mav.link import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID, Link
from etmav.mav.signing import read_key
from etmav.mav.tlog import TlogWriter
from etmav.mav.url import check_system_id, parse_url
from etmav.scheduler.messages import GainBook
from etmav.scheduler.remote_link import RemotePlanLink
from etmav.tools.logs import FORMATS, configure_logging, tell

#: The interpreter's switch interval in the daemon (s; Python's default is 5 ms). The loop sleeps
#: in its wait every iteration (at most 20 ms apart), and the file thread takes its turn then.
SWITCH_INTERVAL_S = 0.1

log = logging.getLogger("etmav.fly")


#: What a restarted daemon adds to the last signature timestamp it recorded (10 us units): the
#: frames it sent after that record (about a second of them, the record's period).
STAMP_MARGIN = 2 * 100_000


def configure(parser: argparse.ArgumentParser) -> None:
    link = parser.add_argument_group("the autopilot")
    link.add_argument(
        "--connect",
        required=True,
        metavar="URL",
        help="udpin:HOST:PORT (PX4 SITL: udpin:127.0.0.1:14540), udpout:HOST:PORT, "
        "or a serial port: /dev/ttyACM0[:BAUD], /dev/ttyUSB0,BAUD (MAVProxy), "
        "serial:///dev/ttyUSB0:BAUD (MAVSDK), COM3:BAUD; 57600 baud if none (TELEM2: 921600; "
        "pip install 'etmav[serial]'); any may end in ?sysid=N (the autopilot's system id, as "
        "--system-id)",
    )
    link.add_argument(
        "--system-id",
        type=int,
        metavar="ID",
        help="the autopilot's MAVLink system id, 1..255 (default: ?sysid=N of --connect, else the "
        "first PX4 heard); only heartbeats of its component 1 count",
    )
    link.add_argument(
        "--source-system",
        type=int,
        default=COMPANION_SYSTEM_ID,
        metavar="ID",
        help=f"this companion's own MAVLink system id, 1..255 (default {COMPANION_SYSTEM_ID}; "
        "PX4's convention for an onboard computer is the vehicle's own, MAV_SYS_ID)",
    )
    link.add_argument(
        "--source-component",
        type=int,
        default=COMPANION_COMPONENT_ID,
        metavar="ID",
        help=f"this companion's component id (default {COMPANION_COMPONENT_ID}, "
        "MAV_COMP_ID_ONBOARD_COMPUTER; 192..194 for a second to fourth onboard computer on the "
        "same vehicle); never 1, the autopilot's",
    )
    _configure_keys(link)
    link.add_argument(
        "--planner",
        metavar="URL",
        help="the planner in another process (etmav planner): udpout:HOST:PORT; the plan link "
        "is signed like the autopilot link (default: the planner runs in this process)",
    )
    link.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="F",
        help="the autopilot's clock runs F times real time (a sped-up simulator only)",
    )
    _configure_what(parser)
    _configure_process(parser)


def _autopilot_uid(text: str | None) -> int | None:
    """--autopilot-uid: 1 to 16 hex digits (AUTOPILOT_VERSION's 64-bit uid)."""
    if text is None:
        return None
    try:
        value = int(text, 16)
    except ValueError:
        value = -1
    if not 0 < value < 1 << 64:
        raise ConfigError("--autopilot-uid", f"must be 1 to 16 hex digits, not zero, got {text!r}")
    return value


def _configure_keys(link: Any) -> None:
    link.add_argument(
        "--signing-key",
        metavar="FILE",
        help="sign with this key and accept only frames signed with it (etmav keygen); "
        "overrides session.signing.key_file",
    )
    link.add_argument(
        "--autopilot-uid",
        metavar="HEX",
        help="fly only the autopilot whose AUTOPILOT_VERSION uid is this (the preflight asks for "
        "it and refuses any other: etmav sitl gives its simulator and daemons one per run, so "
        "that a simulator left over on the same ports is never flown)",
    )
    link.add_argument(
        "--plan-signing-key",
        metavar="FILE",
        help="sign the plan link (--planner) with this key instead of the autopilot link's: "
        "this vehicle's plan-link key (etmav keygen --plan), which the planner holds for it "
        "(etmav planner --plan-key NAME=FILE)",
    )


def _configure_what(parser: argparse.ArgumentParser) -> None:
    what = parser.add_argument_group("what to fly")
    what.add_argument(
        "--config",
        default="docking",
        metavar="FILE|NAME",
        help="scenario YAML, or the name of a default config (default: docking; see etmav "
        "config list)",
    )
    what.add_argument("--vehicle", metavar="NAME", help="which vehicle (default: the first)")
    what.add_argument("--duration", type=float, metavar="S", help="override scenario.duration_s")
    what.add_argument("--seed", type=int, help="override scenario.seed (random spawns)")
    what.add_argument(
        "--take-over",
        action="store_true",
        help="join a flight in progress (this daemon's own, left unfinished in --out) out of any "
        "mode but PX4's RETURN and LAND; without it only out of HOLD",
    )
    what.add_argument(
        "--fresh",
        action="store_true",
        help="ignore a flight left unfinished in --out: start the scenario from its beginning",
    )
    what.add_argument(
        "--no-lag-compensation",
        action="store_true",
        help="zero setpoint.rate_lead_s, thrust_lead_s and estimation.thrust_time_constant_s "
        "(an autopilot whose rate loop and rotors have no lag: the simulator's ideal rate loop)",
    )


def _configure_process(parser: argparse.ArgumentParser) -> None:
    proc = parser.add_argument_group("the process")
    proc.add_argument(
        "--out", default="out/fly", metavar="DIR", help="tlog, events and result (default out/fly)"
    )
    proc.add_argument(
        "--cpu",
        type=int,
        action="append",
        metavar="N",
        help="run on this CPU only (repeatable): keep the control loop off busy cores",
    )
    proc.add_argument(
        "--realtime-priority",
        type=int,
        metavar="P",
        help="SCHED_FIFO priority 1..99 for the loop (Linux; needs CAP_SYS_NICE), as PX4's own "
        "control tasks run: nothing of lower priority can delay a setpoint",
    )
    proc.add_argument(
        "--ready-fd",
        type=int,
        metavar="FD",
        help="write a line to this inherited file descriptor once the link is open (etmav sitl "
        "starts the simulator after every daemon said so)",
    )
    proc.add_argument(
        "--preflight",
        action="store_true",
        help="run the preflight checklist and exit (0 passed, 5 failed): nothing is armed, no "
        "mode commanded; the same checks run before every arming",
    )
    proc.add_argument(
        "--log-format",
        choices=FORMATS,
        default="text",
        help="stderr log lines as text or as JSON lines (journald, log collectors)",
    )
    proc.add_argument("-v", "--verbose", action="store_true", help="log every phase and command")


def run(args: argparse.Namespace) -> int:
    configure_logging(args.log_format, verbose=args.verbose)
    with options({"speed": "--speed"}):
        clock = MonotonicClock(args.speed)
    _schedule(args.cpu, args.realtime_priority)
    cfg, target = _what_to_fly(args)
    target = _resume(args, target)
    sysid = _system_id(args)
    _check_source(args.source_system, args.source_component)
    # Everything slow is built before the socket opens: from then on it is read at once (the
    # kernel would drop what waits behind a slow start).
    executor = AxisExecutor(cfg)
    planner = AxisPlanner(cfg) if args.planner is None else None
    # the newest signature timestamp this daemon's last run here sent: read before the outputs
    # are opened (a new flight's progress file replaces it)
    saved_stamp = OutputsWriter.signing_timestamp(args.out, target.name)
    outputs, tlog = _open_outputs(args, target)
    gc.collect()
    gc.freeze()  # what exists now is permanent: keep the collector's passes out of the loop
    # The loop is the thread that matters: the file thread (etmav.core.file_worker) takes the
    # interpreter when the loop sleeps, instead of making the loop hand it over mid-path.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    signing = _signing(cfg, args.signing_key)
    try:
        plan_signing = signing
        if args.plan_signing_key is not None:
            plan_signing = (read_key(args.plan_signing_key, "--plan-signing-key"), 1, wall_time())
        plan_link = _plan_link(args.planner, sysid, cfg, plan_signing)
        link = Link(
            args.connect,
            system_id=args.source_system,
            component_id=args.source_component,
            tlog=tlog,
            wanted_ids=WANTED_IDS,
            signing=signing,
        )
        if saved_stamp is not None:  # kept across restarts: never behind the last run's
            link.sign_from(saved_stamp + STAMP_MARGIN)
    except ProtocolError as exc:
        tlog.close()
        if outputs is not None:
            outputs.close()
        tell(f"etmav fly: {exc}", args.log_format)
        return 1
    daemon = Daemon(
        cfg,
        target,
        link,
        clock,
        executor=executor,
        planner=planner,
        plan_link=plan_link,
        outputs=outputs,
        autopilot=ExpectedAutopilot(sysid, _autopilot_uid(args.autopilot_uid)),
        preflight_only=args.preflight,
    )
    _notify_ready(args.ready_fd)
    if args.preflight:
        return preflight(daemon, Path(args.out) / f"{target.name}_preflight.json")
    return fly(daemon, log_format=args.log_format)


def _resume(args: argparse.Namespace, target: DaemonTarget) -> DaemonTarget:
    """A flight of this daemon's left unfinished in --out is joined (not by a preflight)."""
    left = (
        None if args.fresh or args.preflight else OutputsWriter.in_progress(args.out, target.name)
    )
    if left is not None:
        tell(
            f"etmav fly: a flight of {target.name} was left in phase {left} in {args.out}: joining "
            "it from the vehicle's current state (--fresh starts over)",
            args.log_format,
        )
    return dataclasses.replace(target, resume=left is not None, take_over=args.take_over)


def _open_outputs(
    args: argparse.Namespace, target: DaemonTarget
) -> tuple[OutputsWriter | None, TlogWriter]:
    """The flight's outputs and tlog; a preflight writes only its tlog (and its checklist), so
    that a flight left in --out stays the one to join."""
    try:
        if args.preflight:
            Path(args.out).mkdir(parents=True, exist_ok=True)
            return None, TlogWriter(Path(args.out) / f"{target.name}_preflight.tlog")
        outputs = OutputsWriter(args.out, target.name, append=target.resume)
        return outputs, TlogWriter(outputs.dir / f"{target.name}.tlog", append=target.resume)
    except OSError as exc:
        raise EtmavError(f"cannot write into --out {args.out}: {exc.strerror or exc}") from exc


def _what_to_fly(args: argparse.Namespace) -> tuple[DaemonConfig, DaemonTarget]:
    scenario = load_scenario(args.config)
    with options({"seed": "--seed", "duration_s": "--duration"}):
        if args.seed is not None:
            scenario = scenario.with_seed(args.seed)
        target = scenario.target(args.vehicle, args.duration)
    cfg = scenario.daemon
    if args.no_lag_compensation:
        cfg = dataclasses.replace(
            cfg, rate_lead_s=0.0, thrust_lead_s=0.0, thrust_time_constant_s=0.0
        )
    return cfg, target


def _plan_link(
    url: str | None, sysid: int | None, cfg: DaemonConfig, signing: tuple[bytes, int, float] | None
) -> RemotePlanLink | None:
    """The plan link to a planner elsewhere (None: in process); it keys this vehicle by the
    autopilot's system id, which must then be given."""
    if url is None:
        return None
    if sysid is None:
        raise ConfigError("--planner", "needs the autopilot's --system-id (the planner's key)")
    gains = GainBook.for_controller(cfg.controller)
    try:
        return RemotePlanLink(url, sysid, gains, signing=signing)
    except ValueError as exc:
        raise ConfigError("--planner", str(exc)) from exc


def _signing(cfg: DaemonConfig, key_file: str | None) -> tuple[bytes, int, float] | None:
    """(key, link id, now) for a signed link, from --signing-key or session.signing."""
    if key_file is not None:
        return read_key(key_file, "--signing-key"), 1, wall_time()
    if cfg.signing is None:
        return None
    key = read_key(cfg.signing.key_file, "session.signing.key_file")
    return key, cfg.signing.link_id, wall_time()


def _system_id(args: argparse.Namespace) -> int | None:
    """--system-id and ?sysid=N of --connect, which must agree."""
    sysid = None if args.system_id is None else check_system_id(args.system_id, "--system-id")
    url_sysid = parse_url(args.connect).system_id
    if url_sysid is not None and sysid is not None and sysid != url_sysid:
        raise ConfigError("--system-id", f"{sysid} contradicts ?sysid={url_sysid} of --connect")
    return sysid if sysid is not None else url_sysid


def _check_source(system_id: int, component_id: int) -> None:
    """Our own ids: a system id, and a component that is not an autopilot (PX4 takes component 1
    of its own system for itself) nor the broadcast address 0."""
    check_system_id(system_id, "--source-system")
    if not 2 <= component_id <= 255:
        raise ConfigError(
            "--source-component",
            f"must be in 2..255 (0 is the broadcast address, 1 the autopilot), got {component_id}",
        )
    if not 191 <= component_id <= 194:
        log.warning(
            "--source-component %d is not an onboard computer's id (MAV_COMP_ID_ONBOARD_COMPUTER"
            " 191..194): routers and ground stations may take this companion for something else",
            component_id,
        )


def _notify_ready(fd: int | None) -> None:
    """Tell whoever started us (``etmav sitl``) that the socket is open and being read."""
    if fd is None:
        return
    try:
        os.write(fd, b"ready\n")
        os.close(fd)
    except OSError as exc:
        raise ConfigError("--ready-fd", f"cannot write to file descriptor {fd}: {exc}") from exc


def _schedule(cpus: list[int] | None, priority: int | None) -> None:
    """Pin the process and raise it to real-time priority, as asked (errors are config errors)."""
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
        except (OSError, ValueError) as exc:
            raise ConfigError("--cpu", f"cannot run on CPUs {cpus}: {exc}") from exc
    if priority is not None:
        if not 1 <= priority <= 99:
            raise ConfigError("--realtime-priority", f"must be in 1..99, got {priority}")
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except (OSError, AttributeError) as exc:
            raise ConfigError("--realtime-priority", f"not permitted here: {exc}") from exc


def _run_daemon(daemon: Daemon) -> int:
    """Run the daemon with SIGINT, SIGTERM and SIGHUP (a terminal or an SSH session that went
    away) turned into a clean stop (``session.signal_action``); close the link at the end."""

    def on_signal(signum: int, frame: Any) -> None:
        daemon.request_stop(signal.Signals(signum).name)

    stops = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    old = {s: signal.signal(s, on_signal) for s in stops}
    try:
        return daemon.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        daemon.link.close()


def preflight(daemon: Daemon, path: Path) -> int:
    """The checklist only: printed line by line, written to ``path`` as JSON; 0 if it passed,
    5 if not (no autopilot at all included), 4 if interrupted; nothing armed."""
    t0 = daemon.clock.wall()
    code = _run_daemon(daemon)
    checklist = daemon.checklist()
    wall_s = daemon.clock.wall() - t0
    print(checklist.text())
    print(f"({wall_s:.1f} s from the link's opening)")
    data = {**checklist.as_json(), "exit_code": code, "wall_s": wall_s, "link": daemon.link.url}
    write_text_atomic(path, json.dumps(finite_json(data), indent=1) + "\n")  # FileWriteError
    if code == EXIT_INTERRUPTED:
        return code
    return EXIT_OK if code == EXIT_OK and checklist.passed else EXIT_PREFLIGHT


def fly(daemon: Daemon, *, log_format: str = "text") -> int:
    """Fly the scenario; the brief as one JSON line on stdout (why it failed, and the checklist
    when the preflight refused the flight, on stderr)."""
    code = _run_daemon(daemon)
    res = daemon.result()
    brief = {
        k: res[k]
        for k in (
            "name",
            "phase",
            "final_position_error_m",
            "final_speed_m_s",
            "max_tilt_deg",
            "setpoints_sent",
            "message",
        )
    }
    brief["events"] = len(res["events"])
    brief["failsafes"] = [f["kind"] for f in res["failsafes"]]
    brief["ignored"] = daemon.session.ignored.total  # others' traffic behind a router
    if code != 0 and daemon.flight.message:
        tell(f"etmav fly ({daemon.link.url}): {daemon.flight.message}", log_format)
    if code == EXIT_PREFLIGHT:
        tell(daemon.checklist().text(), log_format)
    try:
        print(json.dumps(finite_json(brief)), flush=True)  # NaN (no final state): null
    except OSError as exc:  # stdout on a full disk (etmav sitl's NAME.log): the verdict stands
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - not flushed again at exit (status 120)
        with contextlib.suppress(OSError):  # stderr may be on the same disk
            tell(f"etmav fly: the brief was not written: {exc.strerror or exc}", log_format)
    return code
