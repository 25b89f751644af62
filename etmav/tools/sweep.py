"""Sweep the controller's parameters: what each setting costs in messages, what it buys in tracking.

Each point runs the exact closed loop (10) of the paper (the dual-mode MPC on one triple
integrator, u = u*(τ) + ρ sin(ωt)) for --horizon seconds or, with --sitl, flies the docking
scenario in SITL, and becomes one row of the table --out: its parameters, its messages (one per
event) and messages per second, the max and final tracking error |x − x*(τ)| and distance to the
target |x|, and a status. --plot draws messages per second against those errors, one marker set
per trigger kind, the paper's parameters circled.

    etmav sweep --delta 0.01:0.05:5 --rho 0 0.01 0.1 --seeds 0:20 \\
                --trigger event periodic:0.1 periodic:0.05 --plot out/sweep/tradeoff.png
    etmav sweep --random 2000 --delta 0.01:0.05 --tau-bar 0.5:2 --seeds 0:2000 --workers 2
    etmav sweep --seeds 0:100 --dask tcp://scheduler:8786

Axis values: V, LO:HI:N (N evenly spaced values, both ends) or, with --random, LO:HI (uniform).
Seeds: N or A:B (A to B−1); seed s draws x(0) uniformly from [−W, W]³ with numpy's
default_rng(s) (W = --x0-box), so a seed is the same initial state for every setting. Periodic
points (periodic:P: re-plan every P s, no send-on-delta) have no δ or τ̄ and are not repeated
over them.

Table: CSV, not Parquet: finished batches are appended and flushed as they come, so a killed
sweep keeps its work (a Parquet file cannot be appended to), and pyarrow would be a large
dependency for tables of a few MB. Resumable: a point is keyed by all of its parameters; a
re-run with the same --out skips the points already in it. Reproducible: the same options give
the same rows, bit for bit, in this process, on --workers processes or on a Dask cluster.

Exit status: 0 when every point ran to its end, 1 when some did not (the status column says
why), 2 for a bad option (the message names it, its value and the rule), 4 when SIGINT, SIGTERM
or SIGHUP stopped it: the points running then are stopped with their workers and flights (none
outlives the sweep), those finished stay in the table.
"""

from __future__ import annotations

import argparse
import hashlib
import math
import sys
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from etmav.core.errors import ConfigError
from etmav.core.exits import EXIT_INTERRUPTED
from etmav.tools.run_children import RunInterrupted, stop_signals
from etmav.tools.sweep_exec import default_workers, execute
from etmav.tools.sweep_points import FINISHED, SitlSettings, SweepRow, check_controllers
from etmav.tools.sweep_space import (
    Rule,
    RunSettings,
    SweepPoint,
    SweepSpace,
    parse_axis,
    parse_seeds,
    parse_trigger,
    period_of,
)
from etmav.tools.sweep_table import TableAppender, read_table, write_table

DEFAULT_SITL_CONFIG = Path(__file__).resolve().parent.parent.parent / "configs" / "docking.yaml"
DEFAULT_RHOS = ("0", "0.01", "0.1")


@dataclass(frozen=True)
class SweepReport:
    """``rows``: one per requested point, in the points' order; ``ran``: how many ran now."""

    rows: tuple[SweepRow, ...]
    ran: int
    skipped: int


def run_sweep(
    points: Sequence[SweepPoint],
    out: Path,
    *,
    workers: int = 1,
    dask_address: str | None = None,
    sitl: SitlSettings | None = None,
    progress: bool = False,
    on_rows: Callable[[list[SweepRow]], None] | None = None,
) -> SweepReport:
    """Run the points not yet in the table ``out``, appending rows as they finish; then rewrite
    the table with the requested points first, in order (rows of other sweeps kept after them).
    ``progress``: a progress bar on stderr when it is a terminal."""
    existing: dict[str, SweepRow] = {}
    if out.exists():
        rows, bad = read_table(out)
        existing = {r.point.key: r for r in rows}
        if bad:
            print(f"etmav sweep: {out}: {bad} unreadable line(s) dropped", file=sys.stderr)
        write_table(out, existing.values())  # drops a line a killed run left half-written
    todo = [p for p in points if p.key not in existing]
    done: dict[str, SweepRow] = {}
    from tqdm import tqdm

    with (
        TableAppender(out) as table,
        tqdm(
            total=len(todo), unit="point", desc="sweep", disable=None if progress else True
        ) as bar,
    ):

        def file_rows(rows: list[SweepRow]) -> None:
            table.append(rows)
            done.update((r.point.key, r) for r in rows)
            bar.update(len(rows))
            if on_rows is not None:
                on_rows(rows)

        execute(todo, file_rows, workers=workers, dask_address=dask_address, sitl=sitl)
    everything = {**existing, **done}
    wanted = {p.key for p in points}
    ordered = [everything[p.key] for p in points]
    write_table(out, [*ordered, *(r for k, r in everything.items() if k not in wanted)])
    return SweepReport(tuple(ordered), ran=len(done), skipped=len(points) - len(todo))


# -- the command line ---------------------------------------------------------------------------


def configure(parser: argparse.ArgumentParser) -> None:
    _axis_options(parser.add_argument_group("axes (several values each: a grid over all)"))
    _run_options(parser.add_argument_group("each run"))
    _where_options(parser.add_argument_group("where the points run"))
    _output_options(parser.add_argument_group("output"))


def _axis_options(ax: argparse._ArgumentGroup) -> None:
    ax.add_argument(
        "--trigger",
        nargs="+",
        default=["event"],
        metavar="KIND",
        help="event (the paper's trigger: send-on-delta δ and timers) and/or periodic:P "
        "(periodic MPC: re-plan every P seconds); default event",
    )
    for option, default, text in (
        ("--delta", "0.05", "send-on-delta threshold δ on |x − x*(τ)|, > 0"),
        ("--tau-bar", "1", "timer τ̄ of the LQR mode [s], > 0"),
        ("--eps-bar", "0.1", "ε̄: U2 = {xᵀPx < ε̄}, > 0"),
        ("--eps-ratio", "0.5", "ε/ε̄ in (0, 1): U1 = {xᵀPx > ε}"),
        ("--max-jerk", "1", "input limit |u| <= max jerk, > 0"),
    ):
        ax.add_argument(
            option,
            nargs="+",
            default=[default],
            metavar="V",
            help=f"{text}; default {default} (the paper's)",
        )
    ax.add_argument(
        "--rho",
        nargs="+",
        metavar="V",
        help="disturbance amplitude ρ of u = u*(τ) + ρ sin(ωt), >= 0; default 0 0.01 0.1 "
        "(the paper's three), 0 with --sitl",
    )
    ax.add_argument(
        "--seeds",
        nargs="+",
        default=["0"],
        metavar="S",
        help="seeds N or ranges A:B (A to B−1); each draws x(0) from [−W, W]³ (--x0-box), "
        "or the spawns with --sitl; default 0",
    )
    ax.add_argument(
        "--random",
        type=int,
        metavar="N",
        help="instead of the grid, N seeded random points: one draw per axis, uniform over a "
        "range LO:HI or among the listed values",
    )
    ax.add_argument("--sample-seed", type=int, metavar="S", help="seed of --random (default 0)")


def _run_options(run: argparse._ArgumentGroup) -> None:
    run.add_argument(
        "--horizon",
        type=float,
        default=10.0,
        metavar="S",
        help="simulated (or flown) time [s]; default 10",
    )
    run.add_argument(
        "--x0-box",
        type=float,
        default=1.0,
        metavar="W",
        help="initial states uniform in [−W, W]³, >= 0 (closed loop; SITL spawns come from "
        "the scenario); default 1",
    )
    run.add_argument(
        "--disturbance-rad-s",
        type=float,
        default=0.2 * math.pi,
        metavar="W",
        help="ω of the disturbance [rad/s], >= 0 (closed loop); default 0.2π (the paper's)",
    )
    run.add_argument(
        "--max-jumps",
        type=int,
        default=10_000,
        metavar="N",
        help="a run stops after N events (status max_jumps); default 10000",
    )


def _where_options(where: argparse._ArgumentGroup) -> None:
    where.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help=f"local processes (default: the CPUs, {default_workers()} here; 1 with --sitl, "
        "whose flights each run a simulator and a daemon per vehicle in real time); 1 runs the "
        "points in this process",
    )
    where.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="run on an existing dask.distributed cluster (e.g. tcp://host:8786) instead: the "
        "same points, the same rows; its workers need etmav installed (and, with --sitl, the "
        "paths of --sitl-config and --out); needs pip install 'etmav[sweep]'",
    )
    where.add_argument(
        "--sitl",
        action="store_true",
        help="each point is a SITL flight (etmav sitl) of --sitl-config with the point's "
        "controller values; event trigger only, ρ = 0; outputs under OUT's stem + _sitl/",
    )
    where.add_argument(
        "--sitl-config",
        type=Path,
        default=DEFAULT_SITL_CONFIG,
        metavar="FILE",
        help="base scenario of --sitl (default: configs/docking.yaml)",
    )
    where.add_argument(
        "--sitl-port-offset",
        type=int,
        default=0,
        metavar="K",
        help="flight k of a sweep uses etmav sitl --port-offset K + 10·(k mod 1000), in "
        "[0, 30000]; default 0 (PX4 SITL's ports for the first flight)",
    )
    where.add_argument(
        "--sitl-speed",
        type=float,
        default=1.0,
        metavar="F",
        help="etmav sitl --speed, in (0, 50]; default 1",
    )


def _output_options(out: argparse._ArgumentGroup) -> None:
    out.add_argument(
        "--out",
        type=Path,
        default=Path("out/sweep/sweep.csv"),
        metavar="FILE.csv",
        help="the table (CSV, not Parquet: see above; re-runs skip the points in it); default "
        "out/sweep/sweep.csv",
    )
    out.add_argument(
        "--plot",
        type=Path,
        metavar="FILE.png",
        help="the trade-off figure (needs pip install 'etmav[plot]')",
    )
    out.add_argument("--no-progress", action="store_true", help="no progress bar")


def _space(args: argparse.Namespace) -> SweepSpace:
    positive, open_unit = Rule(0.0), Rule(0.0, hi=1.0)
    rhos = args.rho if args.rho is not None else (["0"] if args.sitl else list(DEFAULT_RHOS))
    return SweepSpace(
        triggers=tuple(dict.fromkeys(parse_trigger(t) for t in args.trigger)),
        delta=parse_axis("--delta", args.delta, positive),
        tau_bar=parse_axis("--tau-bar", args.tau_bar, positive),
        eps_bar=parse_axis("--eps-bar", args.eps_bar, positive),
        eps_ratio=parse_axis("--eps-ratio", args.eps_ratio, open_unit),
        max_jerk=parse_axis("--max-jerk", args.max_jerk, positive),
        rho=parse_axis("--rho", rhos, Rule(0.0, lo_closed=True)),
        seeds=parse_seeds(args.seeds),
    )


def _check(ok: bool, option: str, value: object, rule: str) -> None:
    if not ok:
        raise ConfigError(option, f"{value!r}: {rule}")


def _settings(args: argparse.Namespace) -> tuple[RunSettings, SitlSettings | None]:
    _check(
        math.isfinite(args.horizon) and args.horizon > 0,
        "--horizon",
        args.horizon,
        "must be a finite number of seconds > 0",
    )
    _check(
        math.isfinite(args.x0_box) and args.x0_box >= 0,
        "--x0-box",
        args.x0_box,
        "must be a finite number >= 0",
    )
    _check(
        math.isfinite(args.disturbance_rad_s) and args.disturbance_rad_s >= 0,
        "--disturbance-rad-s",
        args.disturbance_rad_s,
        "must be a finite number >= 0",
    )
    _check(args.max_jumps >= 1, "--max-jumps", args.max_jumps, "must be an integer >= 1")
    _check(
        args.out.suffix == ".csv",
        "--out",
        str(args.out),
        "the table is CSV (see --help): name it FILE.csv",
    )
    if not args.sitl:
        run = RunSettings(args.horizon, args.x0_box, args.disturbance_rad_s, args.max_jumps)
        return run, None
    _check(0 < args.sitl_speed <= 50, "--sitl-speed", args.sitl_speed, "must be in (0, 50]")
    _check(
        0 <= args.sitl_port_offset <= 30_000,
        "--sitl-port-offset",
        args.sitl_port_offset,
        "must be an integer in [0, 30000]",
    )
    from etmav.core.scenario import load_scenario

    load_scenario(args.sitl_config)  # a ConfigError names the file and the key
    digest = hashlib.sha256(args.sitl_config.read_bytes()).hexdigest()[:12]
    runner = f"sitl:{digest}:speed={args.sitl_speed!r}"
    run = RunSettings(args.horizon, 0.0, 0.0, args.max_jumps, runner)
    work = args.out.with_name(args.out.stem + "_sitl")
    config, work_dir = str(args.sitl_config.resolve()), str(work.resolve())
    return run, SitlSettings(config, work_dir, args.sitl_speed, args.sitl_port_offset)


def _points(args: argparse.Namespace, space: SweepSpace, run: RunSettings) -> list[SweepPoint]:
    if args.sitl:
        for kind in space.triggers:
            _check(
                period_of(kind) is None,
                "--trigger",
                kind,
                "periodic MPC cannot fly in SITL yet (the companion daemon runs the event "
                "trigger only): drop it from --trigger or run without --sitl",
            )
        for rho in space.rho.values or space.rho.span or ():
            _check(
                rho == 0,
                "--rho",
                rho,
                "a SITL flight has no input disturbance ρ: use --rho 0 (the default with --sitl)",
            )
    if args.random is None:
        _check(
            args.sample_seed is None,
            "--sample-seed",
            args.sample_seed,
            "only applies to a random sample (--random N)",
        )
        points = space.grid(run)
    else:
        _check(args.random >= 1, "--random", args.random, "must be an integer >= 1")
        seed = 0 if args.sample_seed is None else args.sample_seed
        _check(seed >= 0, "--sample-seed", seed, "must be an integer >= 0")
        points = space.sample(args.random, seed, run)
    check_controllers(points)
    return points


def run(args: argparse.Namespace) -> int:
    space = _space(args)
    settings, sitl = _settings(args)
    points = _points(args, space, settings)
    if args.dask is not None:
        _check(
            args.workers is None,
            "--workers",
            args.workers,
            "cannot be combined with --dask: the cluster's workers run the points",
        )
    fallback = 1 if args.sitl else default_workers()
    workers = fallback if args.workers is None else args.workers
    _check(workers >= 1, "--workers", workers, "must be an integer >= 1")
    where = f"Dask at {args.dask}" if args.dask else f"{workers} worker(s)"
    print(f"etmav sweep: {len(points)} points ({settings.runner}) on {where} -> {args.out}")
    try:
        with stop_signals():  # SIGINT, SIGTERM, SIGHUP: the points running stopped, rows kept
            report = run_sweep(
                points,
                args.out,
                workers=workers,
                dask_address=args.dask,
                sitl=sitl,
                progress=not args.no_progress,
            )
    except RunInterrupted as exc:
        print(
            f"interrupted by {exc.signal_name}: every worker and flight stopped; the points that "
            f"finished are in {args.out} (run it again to run the rest)"
        )
        return EXIT_INTERRUPTED
    print(f"ran {report.ran}, skipped {report.skipped} already in {args.out}")
    _print_summary(report.rows)
    if args.plot is not None:
        try:
            from etmav.tools.sweep_plot import plot_tradeoff
        except ImportError:
            print(
                "etmav sweep: --plot needs matplotlib: pip install 'etmav[plot]'", file=sys.stderr
            )
            return 1
        rhos = ", ".join(f"{r:g}" for r in sorted({r.point.rho for r in report.rows}))
        subtitle = f"horizon {settings.horizon_s:g} s, ρ ∈ {{{rhos}}}"
        plot_tradeoff(report.rows, args.plot, subtitle=subtitle)
        print(f"figure: {args.plot}")
    unfinished = sum(r.outcome.status not in FINISHED for r in report.rows)
    if unfinished:
        print(f"etmav sweep: {unfinished} point(s) did not run to their end", file=sys.stderr)
    return 1 if unfinished else 0


def _print_summary(rows: Sequence[SweepRow]) -> None:
    """Per trigger kind: points, median messages per second and errors, statuses."""
    for kind in sorted({r.point.trigger for r in rows}):
        sel = [r.outcome for r in rows if r.point.trigger == kind]
        rate = np.median([o.messages_per_s for o in sel])
        errs = [o.max_tracking_error for o in sel if o.max_tracking_error is not None]
        finals = [o.final_state_norm for o in sel if o.final_state_norm is not None]
        statuses = ", ".join(f"{s} {n}" for s, n in Counter(o.status for o in sel).items())
        err = f"{np.median(errs):.3g}" if errs else "n/a"
        fin = f"{np.median(finals):.3g}" if finals else "n/a"
        print(
            f"  {kind:<16} {len(sel):6d} points  median {rate:6.2f} messages/s  "
            f"max |x - x*| {err}  final |x| {fin}  [{statuses}]"
        )
