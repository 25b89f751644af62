"""Fly a scenario in software-in-the-loop: the in-repo PX4-like simulator with the scenario's
vehicles, one companion daemon (`etmav fly`) per vehicle, then a summary and figures.

    etmav sitl                                   # configs/docking.yaml: the paper's figure 2
    etmav sitl --seed 7 --speed 2 --out out/sitl --json out/sitl/summary.json

Exit codes: those of ``etmav fly`` (the worst of the daemons': 1 a failsafe, 5 a failed
preflight, 3 outside the tolerance, 4 interrupted; 0 when every vehicle docked within the
tolerance); 1 also when a port of the run is held by another process (the line names the port
and the process: a run left over? nothing is started) or the simulator stopped before the
daemons did (its last line said why).

Every run has an id of its own (``run_uid`` in the summary): the simulator reports it in every
vehicle's AUTOPILOT_VERSION uid and each daemon's preflight refuses any other autopilot, so a
simulator left over on the same ports is never flown. While it flies, each vehicle's phase and
distance to its target are shown (redrawn once a second on a terminal, a line per change
elsewhere); at the end, the files written.

Writes into OUT: ``summary.json`` (per vehicle: final position error and speed at the end of the
scenario, max tilt, events, failsafes, setpoints sent), one ``NAME.tlog`` per vehicle (every
MAVLink packet in and out), ``NAME_events.csv``, ``NAME_trace.csv``, ``NAME.json``, the
simulator's config and log, and the figures ``trajectories_3d.png``, ``thrust.png``,
``errors.png``, and ``.etmav-run.json``, the list of the files the run wrote. OUT must be new,
empty, or hold only what an earlier run listed there: those files are removed before the flight
(an earlier run's results are never read as this run's). A folder holding anything else (a file
no run listed, or the files of a run killed before its end) is refused in one line, exit 1,
with nothing removed or overwritten. Every JSON result is written whole or not at all (a full
disk leaves the earlier file or none, and the error names the path).

The plan links: in each daemon's process by default; with ``--planner-process`` one
``etmav planner`` serves every vehicle over UDP, and with ``--channel radio`` every plan and
report also crosses one shared radio model (capacity, latency, loss, queue policy). Then OUT also
holds the planner's accounting, ``messages.csv`` and ``NAME_messages.csv`` (a row per message:
kind, direction, vehicle, axis, enqueue/send/delivery times, fate, wire bytes) and
``planner.json``, and ``summary.json`` the totals per link (``links``: plan and setpoint
messages and bytes, both ends' counts of the plan link) and the longest queueing delay.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from etmav.core import clock
from etmav.core.config_reader import merge_mappings, parse_yaml
from etmav.core.defaults import resolve
from etmav.core.errors import ConfigError, EtmavError, options
from etmav.core.exits import (
    EXIT_CODES,
    EXIT_FAILSAFE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_OUT_OF_TOLERANCE,
    EXIT_PREFLIGHT,
)
from etmav.core.files import FileWriteError, SpaceReserve, write_text_atomic
from etmav.core.scenario import Scenario, read_scenario, with_world
from etmav.tools import run_dir
from etmav.tools.planner import CHANNEL_OPTIONS, channel_config, configure_channel
from etmav.tools.run_children import RunInterrupted, held_signals, stop_signals
from etmav.tools.sitl_run import SitlOptions, fly_scenario
from etmav.tools.sitl_serial import SerialOptions, configure_serial, fly_serial, serial_options


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        default="docking",
        metavar="FILE|NAME",
        help="scenario YAML, or the name of a default config (default: docking, the paper's "
        "figure 2; see etmav config list)",
    )
    parser.add_argument("--out", default="out/sitl", metavar="DIR", help="output directory")
    parser.add_argument("--json", metavar="FILE", help="also write the summary here")
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="F",
        help="simulated time runs F times faster than wall time, F in (0, 50] (default 1)",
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
        help="shift every simulator/daemon port by K in [0, 40000] (parallel runs, tests)",
    )
    parser.add_argument(
        "--planner-process",
        action="store_true",
        help="run the planner as etmav planner, the daemons its clients over UDP (implied by "
        "--channel radio)",
    )
    parser.add_argument(
        "--planner",
        metavar="URL",
        help="fly against an etmav planner already running at udpout:HOST:PORT (its --speed "
        "must be this run's); its accounting stays in its own --out",
    )
    _configure_world(parser.add_argument_group("the simulated world (merged over the scenario's)"))
    configure_channel(parser.add_argument_group("the plan links' shared channel"))
    _configure_signing(parser.add_argument_group("MAVLink 2 signing"))
    configure_serial(parser.add_argument_group("serial lines (the companion on TELEM2)"))
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("-v", "--verbose", action="store_true", help="daemons log their phases")


def _configure_world(group: Any) -> None:
    group.add_argument(
        "--wind",
        metavar="N,E[,D]",
        help="mean wind (NED, m/s): world.physics.wind.mean_ned_m_s, e.g. 2,0 (2 m/s blowing "
        "toward north, i.e. from the south)",
    )
    group.add_argument(
        "--gusts",
        type=float,
        metavar="STD",
        help="gusts' standard deviation per axis (m/s): world.physics.wind.gust_std_m_s",
    )
    group.add_argument(
        "--world",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="any key of the world in YAML, e.g. airframe.mass_kg=1.2, "
        "params.MPC_THR_HOVER=0.49, airframe.motor_time_constant_s=0.1 (repeatable)",
    )


def world_overrides(wind: str | None, gusts: float | None, items: list[str]) -> dict[str, Any]:
    """The world sections that ``--wind``, ``--gusts`` and ``--world PATH=VALUE`` ask for."""
    out: dict[str, Any] = {}
    for item in items:
        path, sep, text = item.partition("=")
        keys = path.strip().split(".")
        if not sep or not all(keys):
            raise ConfigError(f"--world {item}", "must be PATH=VALUE, e.g. airframe.mass_kg=1.2")
        value = parse_yaml(text, f"--world {item}")
        for key in reversed(keys):
            value = {key: value}
        out = merge_mappings(out, value)
    if wind is not None:
        try:
            mean = [float(x) for x in wind.split(",")]
        except ValueError:
            mean = []
        if len(mean) not in (2, 3):
            raise ConfigError("--wind", f"must be N,E or N,E,D in m/s, got {wind!r}")
        mean += [0.0] * (3 - len(mean))
        out = merge_mappings(out, {"physics": {"wind": {"mean_ned_m_s": mean}}})
    if gusts is not None:
        out = merge_mappings(out, {"physics": {"wind": {"gust_std_m_s": gusts}}})
    return out


def _configure_signing(group: Any) -> None:
    group.add_argument(
        "--signing",
        action="store_true",
        help="fly signed (MAV_SIGN_CFG 1): a new secret in OUT/signing.key (mode 0600) and, "
        "derived from it and the vehicle's name (etmav keygen --from), each vehicle's own key in "
        "OUT/NAME.key for its autopilot and its daemon; the planner process and the plan links "
        "sign with the secret",
    )
    group.add_argument(
        "--signing-key",
        metavar="FILE",
        help="fly signed with this secret (the vehicles' keys derived from it, as --signing)",
    )
    group.add_argument(
        "--gcs-link",
        action="store_true",
        help="the simulator also serves its ground-station links (18570+K+i -> 14550+K+i)",
    )


def _read_options(
    args: argparse.Namespace, scenario: Scenario
) -> tuple[Scenario, SitlOptions, SerialOptions | None]:
    """The scenario with the command line's seed and world, the run's options and the serial
    line, each bad value named by its option."""
    names = {"seed": "--seed", "duration_s": "--duration", "speed": "--speed"}
    opts_names = {"port_offset": "--port-offset", "external_planner": "--planner"}
    opts_names |= {"serial": "--serial", "baud": "--baud", "corrupt": "--serial-corrupt"}
    with options(names | opts_names | CHANNEL_OPTIONS | {"channel": "--channel"}):
        if args.seed is not None:
            scenario = scenario.with_seed(args.seed)
        overrides = world_overrides(args.wind, args.gusts, args.world)
        if overrides:
            scenario = with_world(scenario, overrides)
        opts = SitlOptions(
            speed=args.speed,
            duration_s=scenario.duration_s if args.duration is None else args.duration,
            ideal_rates=args.ideal_rates,
            port_offset=args.port_offset,
            verbose=args.verbose,
            planner_process=args.planner_process or args.channel == "radio",
            channel=channel_config(args),
            external_planner=args.planner,
            signing=args.signing or args.signing_key is not None,
            signing_key=args.signing_key,
            gcs_link=args.gcs_link,
            progress=True,
        )
        line = serial_options(args)
    return scenario, opts, line


def run(args: argparse.Namespace) -> int:
    """The run, under SIGINT, SIGTERM and SIGHUP from its first moment to its last: every child
    stopped, exit 4, and once the run has its directory a summary.json that says where the
    signal came (:func:`_run_in`); the directory claimed and sealed whole (the signal held)."""
    out = Path(args.out)
    claimed = False
    reserve = SpaceReserve(out, "summary", SUMMARY_RESERVE_BYTES)
    started = clock.wall_time()
    with stop_signals():
        try:
            source = resolve(args.config)
            scenario, opts, line = _read_options(args, read_scenario(source.reader()))
            with held_signals() as held:
                run_dir.claim(out, "etmav sitl", started)  # an earlier run's files only, or refused
                claimed = True
                reserve.take()  # the summary's and the manifest's room, whatever fills the disk
            held.raise_if_taken()
            return _run_in(args, scenario, opts, line, source.text, out, started, reserve)
        except RunInterrupted as exc:  # before any child was started
            if not claimed:  # the config was still being read: the directory, if it may be had
                claimed = _claim_to_say(out, started)
                if not claimed:
                    print(f"interrupted by {exc.signal_name} before the run began: nothing written")
                    return EXIT_INTERRUPTED
            print(f"interrupted by {exc.signal_name} before the flight started: nothing was flown")
            summary = {"ok": False, "interrupted": exc.signal_name, "flown": False, "vehicles": []}
            write_text_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
            return EXIT_INTERRUPTED
        finally:
            reserve.release()
            if claimed:
                _seal(out, started)


def _claim_to_say(out: Path, started: float) -> bool:
    """``out`` claimed for a summary of a run stopped before it began; False where it may not
    be (another's files there, not writable): then nothing is written."""
    with held_signals():  # a second signal now changes nothing
        try:
            run_dir.claim(out, "etmav sitl", started)
        except EtmavError:
            return False
    return True


def _seal(out: Path, started: float) -> None:
    """The run's manifest, whole (the run is over: a signal now changes nothing). Written while
    an earlier error is on its way out (a full disk that lost the summary), its own failure is
    told on a line of its own, not raised: the earlier one is the one to tell (the manifest
    left says the run is unfinished, so a later run into ``out`` refuses the files rather than
    removing them)."""
    failing = sys.exc_info()[1] is not None
    with held_signals():
        try:
            run_dir.seal(out, "etmav sitl", started)
        except EtmavError as exc:
            if not failing:
                raise
            print(f"etmav sitl: also: {exc}", file=sys.stderr)


def _run_in(
    args: argparse.Namespace,
    scenario: Scenario,
    opts: SitlOptions,
    line: SerialOptions | None,
    text: str,
    out: Path,
    started: float,
    reserve: SpaceReserve,
) -> int:
    """Fly, then write the summary, the figures and the report. A stop signal during the flight
    stops it (the summary says so); one after it (the figures) ends the run there, and the
    summary, written again, says so too."""
    wall = clock.MonotonicClock()
    if line is None:
        summary = fly_scenario(scenario, out, opts, text)
    else:
        summary = fly_serial(scenario, out, opts, line, text)
    summary["wall_s"] = wall.wall()
    try:
        return _report(args, summary, out, started, opts, reserve)
    except RunInterrupted as exc:  # the first signal of the run, after the flight
        summary["interrupted"] = exc.signal_name
        summary["ok"] = False
        with held_signals():
            write_text_atomic(out / "summary.json", json.dumps(summary, indent=1) + "\n")
        print(
            f"interrupted by {exc.signal_name} after the flight: every process of the run stopped"
        )
        return EXIT_INTERRUPTED


def _report(
    args: argparse.Namespace,
    summary: dict[str, Any],
    out: Path,
    started: float,
    opts: SitlOptions,
    reserve: SpaceReserve,
) -> int:
    """The summary (into the room ``reserve`` kept for it) and ``--json`` written, the figures
    drawn, a line per vehicle; the exit code."""
    doc = json.dumps(summary, indent=1) + "\n"
    unwritten: FileWriteError | None = None  # told last: everything else is done first
    with held_signals() as held:
        reserve.release()  # its room, kept till now
        try:
            write_text_atomic(out / "summary.json", doc)
        except FileWriteError as exc:  # a full disk: the earlier file stays, or none
            unwritten = exc
    held.raise_if_taken()
    if args.json:
        try:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise EtmavError(f"cannot write --json {args.json}: {exc.strerror or exc}") from exc
        write_text_atomic(args.json, doc)
    if unwritten is not None:
        for v in summary["vehicles"]:  # what was flown, on the terminal at least
            print(_line(v, opts.duration_s))
        raise unwritten
    if summary.get("simulator_failed"):  # nothing was flown that this run can vouch for
        print(f"etmav sitl: error: the simulator stopped: {summary['simulator_failed']}")
        print(f"wrote into {out}: {', '.join(run_dir.written_since(out, started))}")
        return 1
    if not args.no_plots:
        _figures(out, summary["vehicles"])
    for v in summary["vehicles"]:
        print(_line(v, opts.duration_s))
    for text in incomplete_files(summary["vehicles"]):
        print(text)
    names = ", ".join(run_dir.written_since(out, started))
    print(f"wall {summary['wall_s']:.1f} s; wrote into {out}: {names}")
    if summary.get("interrupted"):
        print(f"interrupted by {summary['interrupted']}: every process of the run stopped")
        return EXIT_INTERRUPTED
    code = exit_code([v["exit_code"] for v in summary["vehicles"]])
    if code == EXIT_OK and not summary["ok"]:  # a result lost: nothing this run can vouch for
        return EXIT_FAILSAFE
    return code


#: The room kept for the summary and the manifest (16 kB for a pair; a fleet's grow with it).
SUMMARY_RESERVE_BYTES = 128 * 1024


def _figures(out: Path, vehicles: list[dict[str, Any]]) -> None:
    """The run's figures (none for a run stopped before any flight: nothing to draw)."""
    if not any((out / f"{v['name']}_trace.csv").exists() for v in vehicles):
        return
    from etmav.tools.sitl_plots import plot_run  # matplotlib only when figures are asked for

    try:
        plot_run(out, vehicles)
    except OSError as exc:  # a full disk: the summary is written, the figures are not
        print(f"etmav sitl: the figures were not written: {exc.strerror or exc}")


def incomplete_files(vehicles: list[dict[str, Any]]) -> list[str]:
    """A line for each daemon some of whose file writes failed (its result counts them)."""
    out = []
    for v in vehicles:
        failed = (v.get("details") or {}).get("file_write_errors")
        if failed:
            out.append(
                f"{v['name']}: {failed} file writes failed (a full disk? see {v['name']}.log): "
                "its tlog, trace or events are incomplete"
            )
    return out


def exit_code(codes: list[int | None]) -> int:
    """The run's exit code from the daemons': a failsafe (or a daemon that died) beats a miss of
    the tolerance, which beats an interruption (see etmav fly --help)."""
    for worst in (EXIT_FAILSAFE, EXIT_PREFLIGHT, EXIT_OUT_OF_TOLERANCE, EXIT_INTERRUPTED):
        if any(c == worst or (worst == EXIT_FAILSAFE and c not in EXIT_CODES) for c in codes):
            return worst
    return EXIT_OK


def _cm(x: float | None) -> float:
    return math.nan if x is None else 100.0 * float(x)


def _line(v: dict[str, Any], duration_s: float) -> str:
    tilt = math.nan if v["max_tilt_deg"] is None else v["max_tilt_deg"]
    return (
        f"{v['name']}: error {_cm(v['final_position_error_m']):.2f} cm, speed "
        f"{_cm(v['final_speed_m_s']):.2f} cm/s at t = {duration_s:g} s, max tilt {tilt:.1f} deg, "
        f"{len(v['events'])} events, failsafes {[f['kind'] for f in v['failsafes']]}"
    )
