"""Message rates of any tlog: what went over the link, when, and what it cost.

Reads the standard .tlog (an 8-byte big-endian microsecond stamp before each raw MAVLink 1 or 2
frame, signed frames included; ours, MAVProxy's, QGroundControl's, pymavlink's) with pymavlink's
message definitions (--dialect, default pymavlink's ``all``) and etmav's plan-link dialect. Per
message type and sender (system:component) and, for etmav's own tlogs, per direction (frames of
the daemon's sender --own, default 245:191, are ``out``): count, mean rate, bytes per second on
the wire (framing and signature included), inter-arrival p50/p95/max, the longest gap and when,
and per sender the sequence-number losses as pymavlink's mavloss.py counts them. Counts are
pymavlink's: a record holds a message when pymavlink decodes it (checksum with CRC_EXTRA, flags).

    etmav rates out/sitl/left.tlog
    etmav rates flight.tlog --type 'ATTITUDE*' --since 60 --until 120 --json -
    etmav rates a.tlog b.tlog --compare --metric rate_hz --csv rates.csv
    etmav rates flight.tlog --plot rates.png --window 0.5

--type keeps the rows of the matching types (the file's totals stay those of every message);
--since/--until keep the records in a time window, and everything (losses included) is counted
over it.

The file streams through in chunks of a few MB (memory flat in its size, a progress bar on long
files on a terminal). A truncated or corrupted file is read up to the damage, with a warning that
names the byte offset. Exit status: 0 when every file was analysed (warnings or not), 2 for a bad
option or a missing file (the message names the option, the value and the rule).
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from etmav.core.errors import ConfigError, ParameterError, check_choice, check_number, options
from etmav.core.files import write_text_atomic
from etmav.mav.link import COMPANION_COMPONENT_ID, COMPANION_SYSTEM_ID
from etmav.tools.rates_report import (
    COMPARE_METRICS,
    CSV_COLUMNS,
    Direction,
    compare,
    compare_table,
    csv_rows,
    select_types,
    summarise,
    table,
    to_csv,
)
from etmav.tools.rates_scan import Damage, Definitions, TlogScanner
from etmav.tools.rates_stats import FileStats, TimeWindow

#: Files larger than this get a progress bar (on a terminal).
PROGRESS_BYTES = 64 << 20


@dataclass(frozen=True)
class RatesOptions:
    """The checked options of one run."""

    window_s: float = 1.0
    own: tuple[int, int] = (COMPANION_SYSTEM_ID, COMPANION_COMPONENT_ID)
    metric: str = COMPARE_METRICS[0]
    plot_types: int = 8

    def __post_init__(self) -> None:
        check_number("window_s", self.window_s, gt=0, unit="s")
        if len(self.own) != 2 or not all(isinstance(v, int) and 0 <= v <= 255 for v in self.own):
            raise ParameterError("own", f"must be SYSTEM:COMPONENT, each 0..255, got {self.own!r}")
        check_choice("metric", self.metric, COMPARE_METRICS)
        if not (isinstance(self.plot_types, int) and self.plot_types >= 1):
            raise ParameterError("plot_types", f"must be an integer >= 1, got {self.plot_types!r}")


@dataclass(frozen=True)
class Analysis:
    """One file read: the accumulated statistics, the damage that stopped it (None: read to the
    end), how many bytes were read and the file's size."""

    path: Path
    stats: FileStats
    damage: Damage | None
    bytes_read: int
    size_bytes: int


def definitions(dialect_name: str = "all") -> tuple[Definitions, list[str]]:
    """Message definitions: pymavlink's dialect ``dialect_name`` and etmav's plan-link dialect
    (when it can be generated), and warnings."""
    try:
        base = importlib.import_module(f"pymavlink.dialects.v20.{dialect_name}")
    except ImportError:
        raise ConfigError(
            "--dialect", f"{dialect_name!r} is not a pymavlink MAVLink 2 dialect"
        ) from None
    modules: list[ModuleType] = [base]
    notes = []
    try:
        from etmav.scheduler import dialect

        modules.append(dialect.load())
    except Exception as exc:  # noqa: BLE001 - the plan dialect is optional: say why and go on
        notes.append(
            f"the plan-link dialect is not available ({exc}): its messages show as UNKNOWN"
        )
    return Definitions.of(*modules), notes


def analyse(
    path: str | Path,
    defs: Definitions,
    *,
    window: TimeWindow | None = None,
    plot_window_s: float = 0.0,
    progress: bool = False,
) -> Analysis:
    """Read one tlog to its end or its damage."""
    p = Path(path)
    size = p.stat().st_size
    bar: Any = None
    if progress and size > PROGRESS_BYTES:
        from tqdm import tqdm

        bar = tqdm(total=size, unit="B", unit_scale=True, desc=p.name, disable=None, leave=False)
    stats = FileStats(defs, window, plot_window_s)
    scanner = TlogScanner(p, defs, progress=None if bar is None else bar.update)
    try:
        for records in scanner:
            stats.add(records)
    finally:
        if bar is not None:
            bar.close()
    return Analysis(p, stats, scanner.damage, scanner.bytes_read, size)


# ---------------------------------------------------------------------------------------------
# the command


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("files", nargs="+", type=Path, metavar="FILE.tlog", help="tlog files")
    parser.add_argument(
        "--type",
        action="append",
        default=[],
        metavar="NAME",
        help="only these message types (repeatable, comma-separated, wildcards: 'ATTITUDE*')",
    )
    parser.add_argument(
        "--since", metavar="T", help="from T: seconds after the log's first record, or UTC ISO"
    )
    parser.add_argument("--until", metavar="T", help="before T (as --since)")
    parser.add_argument("--json", metavar="FILE", help="write the summary as JSON ('-': stdout)")
    parser.add_argument("--csv", metavar="FILE", help="write one row per stream ('-': stdout)")
    parser.add_argument("--plot", type=Path, metavar="FILE.png", help="rate over time, gaps marked")
    parser.add_argument("--window", type=float, default=1.0, metavar="S", help="plot window (s)")
    parser.add_argument(
        "--plot-types", type=int, default=8, metavar="N", help="types plotted (most bytes first)"
    )
    parser.add_argument("--compare", action="store_true", help="one table, a column per file")
    parser.add_argument(
        "--metric",
        default=COMPARE_METRICS[0],
        help=f"the --compare column: {', '.join(COMPARE_METRICS)}",
    )
    parser.add_argument(
        "--own",
        default=f"{COMPANION_SYSTEM_ID}:{COMPANION_COMPONENT_ID}",
        metavar="SYS:COMP",
        help="the daemon's sender: its frames are 'out', the others 'in' (default %(default)s)",
    )
    parser.add_argument("--dialect", default="all", help="pymavlink dialect (default: all)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _own(text: str) -> tuple[int, int]:
    try:
        a, b = text.split(":")
        return int(a), int(b)
    except ValueError:
        raise ConfigError("--own", f"must be SYS:COMP (two integers), got {text!r}") from None


def _time(option: str, text: str | None) -> tuple[int | None, bool]:
    """(microseconds, absolute) of a --since/--until value."""
    if text is None:
        return None, False
    try:
        return int(round(float(text) * 1e6)), False
    except ValueError:
        pass
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        raise ConfigError(
            option, f"must be seconds after the first record or a UTC ISO time, got {text!r}"
        ) from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return int(round(t.timestamp() * 1e6)), True


def _window(args: argparse.Namespace) -> TimeWindow:
    since, abs_since = _time("--since", args.since)
    until, abs_until = _time("--until", args.until)
    if since is not None and until is not None:
        if abs_since != abs_until:
            raise ConfigError("--until", "must be of the same kind as --since (seconds or UTC)")
        if until <= since:
            raise ConfigError("--until", f"must be after --since ({args.since}), got {args.until}")
    return TimeWindow(since, until, abs_since or abs_until)


def _types(args: argparse.Namespace, defs: Definitions) -> list[str]:
    import fnmatch

    patterns = [p.strip() for item in args.type for p in item.split(",") if p.strip()]
    names = set(defs.names.values())
    for p in patterns:
        if not p.startswith("UNKNOWN_") and not fnmatch.filter(names, p):
            raise ConfigError("--type", f"{p!r} matches no message of the dialect {args.dialect}")
    return patterns


def _write(target: str, text: str) -> None:
    if target == "-":
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
    else:
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(target, text)


def run(args: argparse.Namespace) -> int:
    names = {"window_s": "--window", "own": "--own", "metric": "--metric"}
    with options({**names, "plot_types": "--plot-types"}):
        opts = RatesOptions(args.window, _own(args.own), args.metric, args.plot_types)
    direction = Direction(opts.own)
    for f in args.files:
        if not f.is_file():
            raise ConfigError("FILE", f"{f}: no such file")
    if args.compare and len(args.files) < 2:
        raise ConfigError("--compare", "needs at least two files")
    window = _window(args)
    defs, notes = definitions(args.dialect)
    patterns = _types(args, defs)
    for note in notes:
        print(f"etmav rates: warning: {note}", file=sys.stderr)
    analyses, summaries = [], []
    for f in args.files:
        a = analyse(
            f,
            defs,
            window=window,
            plot_window_s=opts.window_s if args.plot else 0.0,
            progress=not args.no_progress,
        )
        summary = summarise(
            f, a.stats, a.damage, direction, size_bytes=a.size_bytes, bytes_read=a.bytes_read
        )
        for w in summary["warnings"]:
            print(f"etmav rates: warning: {w}", file=sys.stderr)
        analyses.append(a)
        summaries.append(select_types(summary, patterns))
    _outputs(args, opts, analyses, summaries)
    return 0


def _outputs(
    args: argparse.Namespace,
    opts: RatesOptions,
    analyses: list[Analysis],
    summaries: list[dict[str, Any]],
) -> None:
    comparison = compare(summaries, opts.metric) if args.compare else None
    if args.json is not None:
        doc: dict[str, Any] = {"files": summaries}
        if comparison is not None:
            doc["compare"] = comparison
        _write(args.json, json.dumps(doc, indent=1))
    if args.csv is not None:
        if comparison is None:
            _write(args.csv, to_csv(csv_rows(summaries), CSV_COLUMNS))
        else:
            rows = [
                {"type": r["type"], **dict(zip(comparison["files"], r["values"], strict=True))}
                for r in comparison["rows"]
            ]
            _write(args.csv, to_csv(rows, ["type", *comparison["files"]]))
    if "-" not in (args.json, args.csv):
        if comparison is not None:
            print(compare_table(comparison))
        else:
            print("\n\n".join(table(s) for s in summaries))
    if args.plot is not None:
        try:
            from etmav.tools.rates_plot import plot_rates
        except ImportError:
            raise ConfigError("--plot", "needs matplotlib: pip install 'etmav[plot]'") from None
        plot_rates(analyses, summaries, args.plot, window_s=opts.window_s, top=opts.plot_types)
        print(f"figure: {args.plot}", file=sys.stderr)
