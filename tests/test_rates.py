"""``etmav rates``: counts against pymavlink's reading of the same tlog, the statistics against
their definitions, streaming (chunk sizes), filters, outputs and the command's errors. Tlogs
written by MAVProxy and by the daemon are in test_rates_sitl.py."""

from __future__ import annotations

import collections
import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from etmav.scheduler import dialect
from etmav.tools.cli import main
from etmav.tools.rates import analyse, definitions
from etmav.tools.rates_report import CSV_COLUMNS
from etmav.tools.rates_scan import Definitions
from tests import tlog_factory as tf

DEFS, _ = definitions("common")  # common + the plan dialect: pymavlink's etmav_plan


def _ours(path: Path, defs: Definitions = DEFS, **kw: Any) -> collections.Counter[Any]:
    a = analyse(path, defs, **kw)
    return collections.Counter(
        {(defs.name(k[0]), k[1], k[2]): s.count for k, s in a.stats.streams.items()}
    )


def _known(counts: collections.Counter[Any]) -> collections.Counter[Any]:
    return collections.Counter({k: v for k, v in counts.items() if not k[0].startswith("UNKNOWN_")})


def _by_type(counts: collections.Counter[Any]) -> collections.Counter[str]:
    out: collections.Counter[str] = collections.Counter()
    for (name, _, _), v in counts.items():
        out[name] += v
    return out


def _assert_counts_like_pymavlink(
    path: Path, defs: Definitions = DEFS, pym: str = "etmav_plan"
) -> None:
    oracle = tf.pymavlink_reads(path, pym)
    ours = _ours(path, defs)
    assert _known(ours) == _known(oracle.counts)
    # pymavlink puts an unknown id's messages under sender 0:0; per type they agree
    assert _by_type(ours) == _by_type(oracle.counts)
    a = analyse(path, defs)
    assert {k: (s.count, s.lost) for k, s in a.stats.senders.items()} == oracle.senders
    assert a.stats.bad == oracle.bad


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_counts_and_losses_equal_pymavlink_on_our_frames(tmp_path: Path, seed: int) -> None:
    recs = tf.traffic(seed, 2500)
    _assert_counts_like_pymavlink(tf.write_tlog(tmp_path / "t.tlog", recs))


def test_counts_equal_pymavlink_on_a_tlog_pymavlink_wrote(tmp_path: Path) -> None:
    path = tf.pymavlink_tlog(tmp_path, tf.traffic(7, 3000))
    _assert_counts_like_pymavlink(path)
    assert sum(_ours(path).values()) == 3000


def test_plan_link_messages_are_read_by_name(tmp_path: Path) -> None:
    path = tf.write_tlog(tmp_path / "t.tlog", tf.traffic(4, 1500))
    names = set(_by_type(_ours(path)))
    assert set(dialect.MESSAGES) <= names
    # also beside pymavlink's 'all' (the default), which has no plan-link messages itself
    defs_all, _ = definitions("all")
    assert set(dialect.MESSAGES) <= set(_by_type(_ours(path, defs_all)))
    _assert_counts_like_pymavlink(path, defs_all, "etmav_plan")


def test_frames_on_the_wire_count_framing_and_signature(tmp_path: Path) -> None:
    recs = tf.traffic(5, 2000)
    path = tf.write_tlog(tmp_path / "t.tlog", recs)
    a = analyse(path, DEFS)
    assert sum(s.frame_bytes for s in a.stats.streams.values()) == sum(len(r.frame) for r in recs)
    signed = [r for r in recs if r.frame[0] == 0xFD and r.frame[2] & 1]
    assert signed and all(len(r.frame) == 12 + r.frame[1] + 13 for r in signed)


def _ids(frame: bytes) -> tuple[int, int, int]:
    """(system, component, message id) from a frame's header."""
    if frame[0] == 0xFD:
        return frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[3], frame[4], frame[5]


def _stream(recs: list[tf.Rec], system: int, component: int, msg_id: int) -> list[int]:
    return [r.stamp_us for r in recs if _ids(r.frame) == (system, component, msg_id)]


def test_rates_quantiles_and_gaps_follow_their_definitions(tmp_path: Path) -> None:
    recs = tf.traffic(6, 4000)
    path = tf.write_tlog(tmp_path / "t.tlog", recs)
    out = tmp_path / "r.json"
    assert main(["rates", str(path), "--dialect", "common", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())["files"][0]
    span = (recs[-1].stamp_us - recs[0].stamp_us) * 1e-6
    assert summary["duration_s"] == pytest.approx(span, abs=1e-6)
    row = next(s for s in summary["streams"] if s["type"] == "ATTITUDE")
    stamps = np.asarray(_stream(recs, 1, 1, 30))
    assert row["count"] == len(stamps)
    assert row["rate_hz"] == pytest.approx(len(stamps) / span, rel=1e-6)
    dts = np.diff(stamps) * 1e-6
    for q in (0.5, 0.95):
        exact = float(np.quantile(dts, q, method="inverted_cdf"))
        assert row["interarrival_s"][f"p{round(q * 100)}"] == pytest.approx(exact, rel=2.5e-3)
    assert row["interarrival_s"]["max"] == pytest.approx(dts.max(), abs=1e-6)
    k = int(np.argmax(np.diff(stamps)))
    assert row["longest_gap"]["start_s"] == pytest.approx((stamps[k] - recs[0].stamp_us) * 1e-6)
    assert row["direction"] == "in"
    daemon = next(s for s in summary["streams"] if s["system"] == 245)
    assert daemon["direction"] == "out" and summary["own_sender"] == "245:191"


@pytest.mark.parametrize("chunk", [64, 333, 4096, 1 << 22])
def test_results_do_not_depend_on_how_the_file_is_chunked(tmp_path: Path, chunk: int) -> None:
    from etmav.tools.rates_scan import TlogScanner
    from etmav.tools.rates_stats import FileStats

    path = tf.write_tlog(tmp_path / "t.tlog", tf.traffic(8, 1500))
    whole = analyse(path, DEFS, plot_window_s=0.5).stats
    stats = FileStats(DEFS, plot_window_s=0.5)
    for records in TlogScanner(path, DEFS, chunk_bytes=chunk):
        stats.add(records)
    for key, s in whole.streams.items():
        t = stats.streams[key]
        assert (t.count, t.frame_bytes, t.max_gap_us, t.max_gap_start_us) == (
            s.count,
            s.frame_bytes,
            s.max_gap_us,
            s.max_gap_start_us,
        )
        assert np.array_equal(t.hist, s.hist) and sorted(t.gaps) == sorted(s.gaps)
    assert {k: (v.count, v.lost) for k, v in stats.senders.items()} == {
        k: (v.count, v.lost) for k, v in whole.senders.items()
    }
    assert all(np.array_equal(stats.windows[n], w) for n, w in whole.windows.items())


def _naive_starts(data: bytes) -> tuple[list[int], int]:
    """Record starts by the definition (a stamp, then a frame whose header gives its length),
    and where they end."""
    out, i = [], 0
    while i + 11 <= len(data) and data[i + 8] in (0xFD, 0xFE):
        if data[i + 8] == 0xFD:
            n = 8 + 12 + data[i + 9] + (13 if data[i + 10] & 1 else 0)
        else:
            n = 8 + 8 + data[i + 9]
        if i + n > len(data):
            break
        out.append(i)
        i += n
    return out, i


@pytest.mark.parametrize("seed", range(6))
def test_framing_equals_the_sequential_definition_with_lookalike_payloads(seed: int) -> None:
    from etmav.tools.rates_scan import frame_buffer

    rng = np.random.default_rng(seed)
    recs = tf.traffic(seed, 400, plan=False)
    data = bytearray(b"".join(r.stamp_us.to_bytes(8, "big") + r.frame for r in recs))
    # plant look-alike record starts (a stamp's first 3 bytes, 5 bytes, an STX) in the records
    for pos in rng.integers(0, len(data) - 12, 60).tolist():
        data[pos : pos + 3] = data[0:3]
        data[pos + 8] = int(rng.choice([0xFD, 0xFE]))
    expected, end = _naive_starts(bytes(data))
    starts, stop, damage = frame_buffer(bytes(data), at_end=True)
    assert starts.tolist() == expected
    assert stop == end
    assert (damage is None) == (end == len(data))
    if damage is not None:
        assert damage.offset == end


def test_framing_follows_stamps_that_change_their_top_bytes() -> None:
    from etmav.tools.rates_scan import _Candidates, frame_buffer

    recs = tf.traffic(21, 600, plan=False)
    jumps = [0 if i < 300 else 1 << 41 for i in range(len(recs))]  # 25 days on, midway
    jumps[0] = -recs[0].stamp_us  # and a first record stamped 0
    data = b"".join(
        (r.stamp_us + j).to_bytes(8, "big") + r.frame for r, j in zip(recs, jumps, strict=True)
    )
    expected, end = _naive_starts(data)
    starts, stop, damage = frame_buffer(data, at_end=True)
    assert starts.tolist() == expected and len(expected) == len(recs)
    assert stop == end == len(data) and damage is None
    # the first record's prefix finds nothing; candidates found anew find the rest
    assert len(_Candidates(np.frombuffer(data, np.uint8)).starts) < 10
    assert len(_Candidates(np.frombuffer(data, np.uint8), expected[40]).starts) >= 250


def test_a_truncated_file_is_read_up_to_the_cut(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recs = tf.traffic(9, 600)
    full = tf.write_tlog(tmp_path / "full.tlog", recs).read_bytes()
    ends = np.cumsum([8 + len(r.frame) for r in recs])
    rng = np.random.default_rng(0)
    for cut in rng.integers(1, len(full) - 1, 12).tolist():
        cut_file = tmp_path / "cut.tlog"
        cut_file.write_bytes(full[:cut])
        whole = int(np.searchsorted(ends, cut, side="right"))  # records entirely before the cut
        a = analyse(cut_file, DEFS)
        assert a.stats.records == whole
        starts = [0, *ends.tolist()]
        if cut != starts[whole]:
            assert a.damage is not None and a.damage.kind == "truncated"
            assert a.damage.offset == starts[whole]
            assert main(["rates", str(cut_file), "--dialect", "common"]) == 0
            err = capsys.readouterr().err
            assert f"truncated at byte offset {starts[whole]}" in err
            assert f"the {whole} records before it are counted" in err
            assert "Traceback" not in err


def test_a_corrupted_record_stops_the_framing_and_a_bad_checksum_is_bad_data(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recs = tf.traffic(10, 500, plan=False)
    data = bytearray(tf.write_tlog(tmp_path / "a.tlog", recs).read_bytes())
    starts = np.cumsum([0] + [8 + len(r.frame) for r in recs])
    # a payload byte flipped in a record of a known message: pymavlink's BAD_DATA, the rest
    # read on
    k = next(i for i in range(100, 200) if _ids(recs[i].frame)[2] != tf.UNKNOWN_ID)
    flipped = bytearray(data)
    flipped[int(starts[k]) + 8 + 11] ^= 0xFF
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(bytes(flipped))
    oracle = tf.pymavlink_reads(bad)
    a = analyse(bad, DEFS)
    assert a.damage is None and a.stats.bad == oracle.bad == 1
    assert _known(_ours(bad)) == _known(oracle.counts)
    assert a.stats.first_bad_offset == starts[k]
    # the STX of record 200 overwritten: the framing is lost there
    lost = bytearray(data)
    lost[int(starts[200]) + 8] = 0x00
    broken = tmp_path / "broken.tlog"
    broken.write_bytes(bytes(lost))
    a = analyse(broken, DEFS)
    assert a.stats.records == 200 and a.damage is not None
    assert (a.damage.kind, a.damage.offset) == ("framing", int(starts[200]))
    assert main(["rates", str(broken), str(bad), "--dialect", "common"]) == 0
    err = capsys.readouterr().err
    assert f"framing at byte offset {starts[200]}" in err
    assert f"the first at byte offset {starts[k]}" in err


def test_type_and_time_filters(tmp_path: Path) -> None:
    recs = tf.traffic(11, 3000)
    path = tf.write_tlog(tmp_path / "t.tlog", recs)
    t0 = recs[0].stamp_us
    out = tmp_path / "r.json"
    args = ["rates", str(path), "--dialect", "common", "--json", str(out)]
    assert main([*args, "--type", "ATT*,HEARTBEAT", "--since", "2", "--until", "9.5"]) == 0
    summary = json.loads(out.read_text())["files"][0]
    assert {s["type"] for s in summary["streams"]} == {"ATTITUDE", "HEARTBEAT"}
    kept = [r for r in recs if t0 + 2_000_000 <= r.stamp_us < t0 + 9_500_000]
    for s in summary["streams"]:
        ident = (s["system"], s["component"], s["msg_id"])
        assert s["count"] == sum(1 for r in kept if _ids(r.frame) == ident)
    import datetime as dt

    iso = dt.datetime.fromtimestamp((t0 + 2_000_000) / 1e6, tz=dt.UTC).isoformat()
    assert main([*args, "--type", "ATTITUDE", "--since", iso]) == 0
    by_iso = json.loads(out.read_text())["files"][0]["streams"][0]["count"]
    assert by_iso == sum(1 for r in recs if r.stamp_us >= t0 + 2_000_000 and _ids(r.frame)[2] == 30)


def test_compare_gives_a_column_per_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    a = tf.write_tlog(tmp_path / "a.tlog", tf.traffic(12, 800))
    b = tf.write_tlog(tmp_path / "b.tlog", tf.traffic(13, 1600, plan=False))
    out = tmp_path / "c.json"
    base = ["rates", str(a), str(b), "--dialect", "common", "--compare", "--metric", "count"]
    assert main([*base, "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [f["path"] for f in doc["files"]] == [str(a), str(b)]
    comp = doc["compare"]
    assert comp["metric"] == "count" and comp["files"] == [str(a), str(b)]
    for row in comp["rows"]:
        assert len(row["values"]) == 2
        for k, f in enumerate(doc["files"]):
            total = sum(s["count"] for s in f["streams"] if s["type"] == row["type"])
            assert row["values"][k] == (total or None)
    plan_row = next(r for r in comp["rows"] if r["type"] == dialect.PLAN_MINTIME)
    assert plan_row["values"][1] is None
    assert main(base) == 0
    table = capsys.readouterr().out
    assert "a.tlog" in table.splitlines()[0] and "b.tlog" in table.splitlines()[0]
    assert main([*base, "--csv", "-"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert list(rows[0]) == ["type", str(a), str(b)]


def test_json_and_csv_shapes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tf.write_tlog(tmp_path / "t.tlog", tf.traffic(14, 1200))
    assert main(["rates", str(path), "--json", "-"]) == 0
    doc = json.loads(capsys.readouterr().out)
    f = doc["files"][0]
    for key in (
        "path",
        "complete",
        "warnings",
        "duration_s",
        "records",
        "messages",
        "bytes",
        "bad_frames",
        "streams",
        "senders",
        "longest_silence",
        "own_sender",
    ):
        assert key in f
    s = f["streams"][0]
    assert set(s) >= {
        "type",
        "system",
        "component",
        "direction",
        "count",
        "rate_hz",
        "bytes",
        "bytes_per_s",
        "interarrival_s",
        "longest_gap",
    }
    assert set(s["interarrival_s"]) == {"p50", "p95", "max"}
    assert [x["bytes"] for x in f["streams"]] == sorted(
        (x["bytes"] for x in f["streams"]), reverse=True
    )
    assert set(f["senders"][0]) == {
        "system",
        "component",
        "direction",
        "messages",
        "lost",
        "loss_pct",
    }
    assert main(["rates", str(path), "--csv", "-"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert tuple(rows[0]) == CSV_COLUMNS and len(rows) == len(f["streams"])
    assert main(["rates", str(path)]) == 0
    table = capsys.readouterr().out
    assert table.splitlines()[1].split()[:3] == ["type", "sender", "dir"]


def test_own_sender_option_sets_the_directions(tmp_path: Path) -> None:
    path = tf.write_tlog(tmp_path / "t.tlog", tf.traffic(15, 600))
    out = tmp_path / "r.json"
    assert main(["rates", str(path), "--own", "255:190", "--json", str(out)]) == 0
    f = json.loads(out.read_text())["files"][0]
    assert {(s["system"], s["direction"]) for s in f["streams"]} == {
        (1, "in"),
        (245, "in"),
        (255, "out"),
    }
    assert main(["rates", str(path), "--own", "9:9", "--json", str(out)]) == 0
    f = json.loads(out.read_text())["files"][0]
    assert {s["direction"] for s in f["streams"]} == {""} and f["own_sender"] is None


def test_plot_is_written(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    recs = tf.traffic(16, 3000)
    path = tf.write_tlog(tmp_path / "t.tlog", recs)
    png = tmp_path / "rates.png"
    assert main(["rates", str(path), str(path), "--plot", str(png), "--window", "0.5"]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("extra", "option", "rule"),
    [
        (["--window", "0"], "--window", "must be > 0"),
        (["--own", "245"], "--own", "SYS:COMP"),
        (["--own", "300:1"], "--own", "0..255"),
        (["--type", "ATTITUDE_QUATERNOIN"], "--type", "matches no message"),
        (["--compare"], "--compare", "at least two files"),
        (["--since", "5", "--until", "2"], "--until", "must be after --since"),
        (["--since", "yesterday"], "--since", "seconds after the first record"),
        (["--metric", "speed"], "--metric", "must be one of"),
        (["--dialect", "klingon"], "--dialect", "not a pymavlink"),
        (["--plot-types", "0"], "--plot-types", ">= 1"),
    ],
)
def test_bad_options_exit_2_naming_the_option(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], option: str, rule: str
) -> None:
    path = tf.write_tlog(tmp_path / "t.tlog", tf.traffic(17, 50))
    assert main(["rates", str(path), *extra]) == 2
    err = capsys.readouterr().err
    assert option in err and rule in err and "Traceback" not in err


def test_a_missing_file_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["rates", str(tmp_path / "nope.tlog")]) == 2
    assert "nope.tlog: no such file" in capsys.readouterr().err


def test_an_empty_or_foreign_file_is_reported_not_raised(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    text = tmp_path / "notes.tlog"
    text.write_bytes(b"this is not a tlog at all, just words\n" * 3)
    assert main(["rates", str(empty), str(text), "--json", "-"]) == 0
    captured = capsys.readouterr()
    files = json.loads(captured.out)["files"]
    assert files[0]["messages"] == 0 and files[0]["complete"]
    assert files[1]["messages"] == 0 and not files[1]["complete"]
    assert "notes.tlog: framing at byte offset 0" in captured.err
