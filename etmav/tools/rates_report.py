"""``etmav rates``' outputs: one JSON-shaped summary per file (:func:`summarise`), from which the
terminal table, the CSV rows and the side-by-side comparison are all drawn, so they cannot
disagree.

Per stream (message type from one sender): ``count``; ``rate_hz`` and ``bytes_per_s``, over the
span from the first to the last message kept in the file; ``bytes``, the frames on the wire
(header, payload, checksum and signature; the tlog's stamps are not on the wire);
``interarrival_s`` p50, p95 (nearest rank, within 0.24 %) and max; and the ``longest_gap``: its
length, its start in seconds from the first message kept, and in UTC.
"""

from __future__ import annotations

import csv
import datetime as dt
import fnmatch
import io
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from etmav.tools.rates_scan import Damage
from etmav.tools.rates_stats import FileStats, Stream

#: Columns of the CSV, one row per stream.
CSV_COLUMNS = (
    "file",
    "type",
    "msg_id",
    "system",
    "component",
    "direction",
    "count",
    "rate_hz",
    "bytes",
    "bytes_per_s",
    "interarrival_p50_s",
    "interarrival_p95_s",
    "interarrival_max_s",
    "longest_gap_s",
    "longest_gap_start_s",
    "longest_gap_start_utc",
    "sender_messages",
    "sender_lost",
)
COMPARE_METRICS = ("bytes_per_s", "rate_hz", "count", "bytes")


@dataclass(frozen=True)
class Direction:
    """Whose frames are ``out``: the daemon's sender (system, component); the rest are ``in``.
    A file in which that sender never appears has no directions."""

    own: tuple[int, int]

    def of(self, sender: tuple[int, int], present: bool) -> str:
        if not present:
            return ""
        return "out" if sender == self.own else "in"


def utc(stamp_us: int) -> str:
    t = dt.datetime.fromtimestamp(stamp_us / 1e6, tz=dt.UTC)
    return t.isoformat(timespec="microseconds").replace("+00:00", "Z")


def _round(x: float | None, digits: int = 6) -> float | None:
    return None if x is None else round(x, digits)


def _stream_row(
    s: Stream, stats: FileStats, span_s: float, direction: str, sender: dict[str, int]
) -> dict[str, Any]:
    has_gaps = s.max_gap_us >= 0
    return {
        "type": stats.defs.name(s.msg_id),
        "msg_id": s.msg_id,
        "system": s.system,
        "component": s.component,
        "direction": direction,
        "count": s.count,
        "rate_hz": _round(s.count / span_s) if span_s > 0 else None,
        "bytes": s.frame_bytes,
        "bytes_per_s": _round(s.frame_bytes / span_s, 3) if span_s > 0 else None,
        "interarrival_s": {
            "p50": _round(s.quantile_s(0.5)),
            "p95": _round(s.quantile_s(0.95)),
            "max": _round(s.max_gap_us * 1e-6) if has_gaps else None,
        },
        "longest_gap": None
        if not has_gaps
        else {
            "s": _round(s.max_gap_us * 1e-6),
            "start_s": _round((s.max_gap_start_us - stats.first_us) * 1e-6),
            "start_utc": utc(s.max_gap_start_us),
        },
        "sender_messages": sender.get("messages"),
        "sender_lost": sender.get("lost"),
    }


def summarise(
    path: str | Path,
    stats: FileStats,
    damage: Damage | None,
    direction: Direction,
    *,
    size_bytes: int,
    bytes_read: int,
) -> dict[str, Any]:
    """The JSON-shaped summary of one file (the shape ``--json`` writes)."""
    span_s = (stats.last_us - stats.first_us) * 1e-6 if stats.first_us >= 0 else 0.0
    present = any((s.system, s.component) == direction.own for s in stats.streams.values())
    senders = {k: {"messages": v.count, "lost": v.lost} for k, v in sorted(stats.senders.items())}
    streams = [
        _stream_row(s, stats, span_s, direction.of(k[1:], present), senders.get(k[1:], {}))
        for k, s in stats.streams.items()
    ]
    streams.sort(key=lambda r: (-r["bytes"], r["type"], r["system"], r["component"]))
    silence = stats.silence
    return {
        "path": str(path),
        "size_bytes": size_bytes,
        "bytes_read": bytes_read,
        "complete": damage is None,
        "warnings": warnings(path, stats, damage),
        "start_utc": utc(stats.first_us) if stats.first_us >= 0 else None,
        "end_utc": utc(stats.last_us) if stats.first_us >= 0 else None,
        "duration_s": _round(span_s),
        "records": stats.records,
        "messages": stats.messages,
        "bytes": sum(s.frame_bytes for s in stats.streams.values()),
        "bad_frames": stats.bad,
        "unknown_messages": stats.unknown,
        "own_sender": f"{direction.own[0]}:{direction.own[1]}" if present else None,
        "streams": streams,
        "senders": [
            {
                "system": k[0],
                "component": k[1],
                "direction": direction.of(k, present),
                "messages": v["messages"],
                "lost": v["lost"],
                "loss_pct": _round(100.0 * v["lost"] / (v["messages"] + v["lost"]), 3),
            }
            for k, v in senders.items()
        ],
        "longest_silence": None
        if silence.max_gap_us < 0
        else {
            "s": _round(silence.max_gap_us * 1e-6),
            "start_s": _round((silence.max_gap_start_us - stats.first_us) * 1e-6),
            "start_utc": utc(silence.max_gap_start_us),
        },
    }


def warnings(path: str | Path, stats: FileStats, damage: Damage | None) -> list[str]:
    """What a reader of the numbers must know: where reading stopped, bad frames."""
    out = []
    if damage is not None:
        out.append(f"{damage.message(path)}; the {stats.records} records before it are counted")
    if stats.bad:
        out.append(
            f"{path}: {stats.bad} records fail their checksum or flags (pymavlink's BAD_DATA, "
            f"not counted), the first at byte offset {stats.first_bad_offset}"
        )
    if stats.out_of_order:
        out.append(f"{path}: {stats.out_of_order} stamps go back in time (gaps counted as 0)")
    return out


def select_types(summary: dict[str, Any], patterns: Sequence[str]) -> dict[str, Any]:
    """The summary with only the streams whose type matches a pattern (fnmatch, as mavlogdump's
    --types); the file's totals stay those of every message."""
    if not patterns:
        return summary
    kept = [
        s for s in summary["streams"] if any(fnmatch.fnmatchcase(s["type"], p) for p in patterns)
    ]
    return {**summary, "streams": kept}


def csv_rows(summaries: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for f in summaries:
        for s in f["streams"]:
            gap = s["longest_gap"] or {}
            rows.append(
                {
                    "file": f["path"],
                    **{k: s[k] for k in CSV_COLUMNS[1:10]},
                    "interarrival_p50_s": s["interarrival_s"]["p50"],
                    "interarrival_p95_s": s["interarrival_s"]["p95"],
                    "interarrival_max_s": s["interarrival_s"]["max"],
                    "longest_gap_s": gap.get("s"),
                    "longest_gap_start_s": gap.get("start_s"),
                    "longest_gap_start_utc": gap.get("start_utc"),
                    "sender_messages": s["sender_messages"],
                    "sender_lost": s["sender_lost"],
                }
            )
    return rows


def to_csv(rows: Sequence[dict[str, Any]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: "" if row.get(k) is None else row[k] for k in columns})
    return buf.getvalue()


def compare(summaries: Sequence[dict[str, Any]], metric: str) -> dict[str, Any]:
    """One row per message type (its senders summed), a value per file: ``--compare``."""
    names = [f["path"] for f in summaries]
    table: dict[str, list[float | None]] = {}
    for k, f in enumerate(summaries):
        for s in f["streams"]:
            v = s[metric]
            if v is None:
                continue
            cell = table.setdefault(s["type"], [None] * len(summaries))
            cell[k] = (cell[k] or 0) + v
    rows: list[dict[str, Any]] = [{"type": t, "values": v} for t, v in table.items()]
    rows.sort(key=lambda r: (-max(x or 0 for x in r["values"]), r["type"]))
    return {"metric": metric, "files": names, "rows": rows}


# ---------------------------------------------------------------------------------------------
# the terminal


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x * 1e3:.1f}"


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None else format(x, fmt)


def table(summary: dict[str, Any]) -> str:
    """The terminal table of one file: streams by bytes, then senders and warnings."""
    f = summary
    lines = [
        f"{f['path']}: {f['messages']} messages in {f['records']} records over "
        f"{_num(f['duration_s'], '.1f')} s ({f['start_utc'] or '-'} .. {f['end_utc'] or '-'}), "
        f"{f['bytes']} bytes on the wire"
    ]
    head = (
        f"{'type':<30} {'sender':>7} {'dir':>3} {'count':>8} {'Hz':>8} {'B/s':>9} "
        f"{'p50 ms':>8} {'p95 ms':>8} {'max ms':>9} {'gap at s':>9}"
    )
    lines += [head, "-" * len(head)]
    for s in f["streams"]:
        gap = s["longest_gap"]
        lines.append(
            f"{s['type'][:30]:<30} {s['system']:>3}:{s['component']:<3} {s['direction'] or '-':>3} "
            f"{s['count']:>8} {_num(s['rate_hz'], '.2f'):>8} {_num(s['bytes_per_s'], '.1f'):>9} "
            f"{_ms(s['interarrival_s']['p50']):>8} {_ms(s['interarrival_s']['p95']):>8} "
            f"{_ms(s['interarrival_s']['max']):>9} "
            f"{_num(gap['start_s'] if gap else None, '.2f'):>9}"
        )
    lines.append("")
    lines.append(f"{'sender':>7} {'dir':>3} {'messages':>9} {'lost':>7} {'loss %':>7}")
    for s in f["senders"]:
        lines.append(
            f"{s['system']:>3}:{s['component']:<3} {s['direction'] or '-':>3} "
            f"{s['messages']:>9} {s['lost']:>7} {s['loss_pct']:>7.2f}"
        )
    silence = f["longest_silence"]
    if silence:
        lines.append(
            f"longest silence: {silence['s']:.3f} s from {silence['start_s']:.2f} s "
            f"({silence['start_utc']})"
        )
    return "\n".join(lines)


def compare_table(comparison: dict[str, Any]) -> str:
    files = comparison["files"]
    width = max(12, *(min(len(Path(p).name), 24) for p in files))
    head = f"{comparison['metric']:<30} " + " ".join(f"{Path(p).name[:24]:>{width}}" for p in files)
    lines = [head, "-" * len(head)]
    for r in comparison["rows"]:
        cells = " ".join(f"{_num(v, '.2f'):>{width}}" for v in r["values"])
        lines.append(f"{r['type'][:30]:<30} {cells}")
    return "\n".join(lines)
