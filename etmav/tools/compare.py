"""Fly the event-triggered controller and periodic MPC on the same scenario, seeds, simulator and
channel, and report what each costs on the network and what it achieves.

    etmav compare --out out/compare                          # the defaults below, ~10 minutes
    etmav compare --seeds 1..2 --vehicles 1..3 --out out/quick

Two studies, each run an ``etmav sitl`` with the planner in its own process (``etmav planner``),
so that every plan-link message is counted on the wire:

- the scenario's vehicles (the docking: one pair), every ``--controllers`` on every ``--seeds``,
  on ``--channel`` (default ``ideal``: no capacity limit, the traffic itself is the figure);
- fleets of N = ``--vehicles`` modules docking side by side in a row, on one radio (``--capacity``
  etc.), every ``--fleet-controllers``, the first seed. A controller's fleets stop at the first
  N it does not dock (larger fleets only load the radio more). With more than two vehicles
  the simulated clock runs at ``--speed`` x 2/N, so that N daemons share two cores as two do.

Writes into OUT: ``report.md``, ``report.json`` (``runs``: one record per run; ``aggregate``:
per controller over the seeds, ``largest_fleet``), the figures ``pairs_links.png``,
``pairs_errors.png``, ``fleet.png``, and ``runs/NAME/``: each run's ``etmav sitl`` output. The
report is rewritten after every run (an interrupted comparison keeps what it flew);
``--resume`` skips the runs already in OUT with the same scenario.

SIGINT, SIGTERM or SIGHUP stops the run flying (every process of it: its simulator, planner and
daemons), flies no other, keeps the report of the runs flown before it (the stopped run's own
summary in ``runs/NAME/interrupted.json``, never in the report) and exits 4.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path
from typing import Any

from etmav.core import clock
from etmav.core.config_reader import Reader, parse_yaml
from etmav.core.defaults import resolve
from etmav.core.errors import EtmavError, ParameterError, options
from etmav.core.exits import EXIT_INTERRUPTED
from etmav.core.files import write_text_atomic
from etmav.core.ports import reserve_offset
from etmav.core.scenario import Scenario, read_scenario
from etmav.scheduler.channel import ChannelConfig
from etmav.tools.compare_markdown import markdown
from etmav.tools.compare_plan import (
    PAIRS,
    RunSpec,
    parse_controllers,
    parse_ints,
    run_specs,
    scenario_text,
)
from etmav.tools.compare_report import aggregate, run_record, write_json
from etmav.tools.planner import CHANNEL_OPTIONS, configure_channel
from etmav.tools.provenance import commit, utc_date
from etmav.tools.run_children import RunInterrupted, stop_signals
from etmav.tools.sitl_run import SitlOptions, fly_scenario

DEFAULT_CONTROLLERS = "event,periodic:0.1,periodic:0.05,periodic:0.02"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config", default="docking", metavar="FILE|NAME", help="scenario (default docking)"
    )
    parser.add_argument("--out", default="out/compare", metavar="DIR", help="report directory")
    parser.add_argument(
        "--seeds",
        default="1..5",
        metavar="LIST",
        help="seeds of the pair study: 1..5 or 1,4 (default 1..5)",
    )
    parser.add_argument(
        "--controllers",
        default=DEFAULT_CONTROLLERS,
        metavar="LIST",
        help="the pair study's: event and periodic:PERIOD_S items "
        f"(default {DEFAULT_CONTROLLERS}; none: skip)",
    )
    parser.add_argument(
        "--vehicles",
        default="1..8",
        metavar="LIST",
        help="fleet sizes on the radio (default 1..8; none: skip)",
    )
    parser.add_argument(
        "--fleet-controllers",
        default="event,periodic:0.1",
        metavar="LIST",
        help="the fleet study's controllers (default event,periodic:0.1)",
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=2.0,
        metavar="F",
        help="simulated time F times wall time (default 2)",
    )
    parser.add_argument("--duration", type=float, metavar="S", help="override scenario.duration_s")
    parser.add_argument("--resume", action="store_true", help="keep the runs already in OUT")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    configure_channel(
        parser.add_argument_group(
            "the channel (--channel: the pair study's; the fleets' is the radio)"
        )
    )


def run(args: argparse.Namespace) -> int:
    source = resolve(args.config)
    doc = parse_yaml(source.text, source.name)
    scenario = read_scenario(source.reader())
    with options({"seeds": "--seeds", "vehicles": "--vehicles"} | CHANNEL_OPTIONS):
        seeds = parse_ints(args.seeds, "--seeds", 0, 2**31 - 1)
        sizes = parse_ints(args.vehicles, "--vehicles", 1, 16)
        pair_ctl = (
            ()
            if args.controllers == "none"
            else parse_controllers(args.controllers, "--controllers")
        )
        fleet_ctl = (
            parse_controllers(args.fleet_controllers, "--fleet-controllers") if sizes else ()
        )
        radio = ChannelConfig(args.capacity, args.latency, args.loss, args.policy, args.loss_seed)
        if not seeds and pair_ctl:
            raise ParameterError("seeds", "must name a seed for the pair study")
    specs = run_specs(pair_ctl, seeds, args.channel, fleet_ctl, sizes)
    if not specs:
        raise EtmavError("nothing to fly: --controllers none and --vehicles none")
    out = Path(args.out)
    try:
        (out / "runs").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EtmavError(f"cannot write into --out {out}: {exc.strerror or exc}") from exc
    duration = scenario.duration_s if args.duration is None else args.duration
    head = {
        "scenario": source.name,
        "command": "etmav compare "
        + shlex.join(sys.argv[2:] if sys.argv[1:2] == ["compare"] else sys.argv[1:]),
        "commit": commit(),
        "date": utc_date(),
        "duration_s": duration,
        "speed": args.speed,
        "tolerance_m": scenario.tolerance_m,
        "pairs_channel": args.channel,
        "channel_config": dataclasses.asdict(radio),
    }
    try:
        with stop_signals():  # SIGINT, SIGTERM, SIGHUP: the run flying stopped, the rest not flown
            runs, stopped = _fly_all(specs, doc, scenario, out, args, radio, duration, head)
    except RunInterrupted as exc:  # between two runs: the report already holds every one flown
        runs, stopped = [], exc.signal_name
    if stopped is not None:
        print(
            f"interrupted by {stopped}: every process stopped; {out / 'report.md'} holds the "
            "runs flown before it (--resume flies the rest)"
        )
        return EXIT_INTERRUPTED
    print(f"wrote {out / 'report.md'} and {out / 'report.json'} ({len(runs)} runs)")
    return 0


def _fly_all(
    specs: list[RunSpec],
    doc: dict[str, Any],
    scenario: Scenario,
    out: Path,
    args: argparse.Namespace,
    radio: ChannelConfig,
    duration: float,
    head: dict[str, Any],
) -> tuple[list[dict[str, Any]], str | None]:
    """Every run's record, and the stop signal that ended the study early (None: it did not);
    the report is written after every run, so an interrupted study leaves what it flew."""
    from tqdm import tqdm

    runs: list[dict[str, Any]] = []
    failed_fleet: set[str] = set()
    width = max([s.vehicles or len(scenario.vehicles) for s in specs])
    with (
        reserve_offset(width) as ports,
        tqdm(total=len(specs), unit="run", desc="compare", disable=None) as bar,
    ):
        for spec in specs:
            bar.set_postfix_str(spec.name)
            if spec.vehicles is not None and spec.controller.key in failed_fleet:
                bar.update(1)  # a larger fleet of a controller that already failed: not flown
                continue
            record = _fly_one(spec, doc, out, args, radio, duration, ports.offset)
            if record.get("interrupted"):  # a stop signal in the flight: not a result to report
                return runs, str(record["interrupted"])
            runs.append(record)
            if spec.vehicles is not None and not record["all_docked"]:
                failed_fleet.add(spec.controller.key)
            _write_report(out, head, runs, plots=False)
            bar.update(1)
            tqdm.write(_line(record))
    _write_report(out, head, runs, plots=not args.no_plots)
    return runs, None


def _fly_one(
    spec: RunSpec,
    doc: dict[str, Any],
    out: Path,
    args: argparse.Namespace,
    radio: ChannelConfig,
    duration: float,
    offset: int,
) -> dict[str, Any]:
    import json

    text = scenario_text(doc, spec)
    scenario = read_scenario(Reader.from_text(text, spec.name))
    run_dir = out / "runs" / spec.name
    done = run_dir / "summary.json"
    flown = run_dir / "scenario.yaml"
    if args.resume and done.exists() and flown.exists() and flown.read_text() == text:
        return run_record(spec, json.loads(done.read_text()), run_dir, scenario.tolerance_m)
    run_dir.mkdir(parents=True, exist_ok=True)
    done.unlink(missing_ok=True)
    n = len(scenario.vehicles)
    speed = args.speed * min(1.0, 2.0 / n)
    opts = SitlOptions(
        speed=speed,
        duration_s=duration,
        port_offset=offset,
        planner_process=True,
        channel=radio if spec.channel == "radio" else None,
    )
    wall = clock.MonotonicClock()
    summary = fly_scenario(scenario, run_dir, opts, text)
    if summary.get("interrupted"):  # stopped part-way: kept for the record, never reported
        write_text_atomic(run_dir / "interrupted.json", json.dumps(summary, indent=1) + "\n")
        return {"interrupted": summary["interrupted"]}
    summary["wall_s"] = wall.wall()
    write_text_atomic(done, json.dumps(summary, indent=1) + "\n")
    return run_record(spec, summary, run_dir, scenario.tolerance_m)


def _write_report(
    out: Path, head: dict[str, Any], runs: list[dict[str, Any]], *, plots: bool
) -> None:
    doc = {**head, "runs": runs, "aggregate": aggregate(runs)}
    doc["largest_fleet"] = doc["aggregate"]["largest_fleet"]
    figures: list[str] = []
    if plots:
        from etmav.tools.compare_plot import plot_report

        figures = plot_report(doc, out)
    write_json(out / "report.json", doc)
    write_text_atomic(out / "report.md", markdown(doc, figures))


def _line(r: dict[str, Any]) -> str:
    err = r["max_final_position_error_m"]
    where = f"{r['vehicles']} vehicles" if r["study"] != PAIRS else f"seed {r['seed']}"
    docked = "docked" if r["all_docked"] else "NOT docked"
    return (
        f"{r['controller_key']}, {where}, {r['channel']}: plan link "
        f"{r['links']['plan']['messages']} messages, worst final error {100 * err:.2f} cm, "
        f"{docked}, max queue delay {r['max_queue_delay_s']:.3f} s"
    )
