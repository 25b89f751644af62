"""Configs that cannot lie: a key given twice, a YAML bomb, a huge list and a flight of a
thousand hours are each refused with one error that names the rule (PyYAML alone takes the
last duplicate silently, and expands aliases into as many values as they nest to)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from etmav.core.config_reader import MAX_CONFIG_BYTES, MAX_CONFIG_VALUES, parse_yaml
from etmav.core.errors import ConfigError
from etmav.core.scenario import load_scenario
from etmav.tools import run_dir
from etmav.tools.cli import main

REPO = Path(__file__).resolve().parents[1]


def _bomb(levels: int = 9) -> str:
    """The billion laughs: each level a list of nine aliases of the level below."""
    text, prev = 'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]\n', "a"
    for k in "bcdefghijklm"[: levels - 1]:
        text += f"{k}: &{k} [" + ", ".join([f"*{prev}"] * 9) + "]\n"
        prev = k
    return text


def test_a_key_given_twice_is_an_error_naming_both_lines() -> None:
    text = "scenario:\n  tolerance_m: 0.03\n  duration_s: 12\n  tolerance_m: 5.0\n"
    with pytest.raises(
        ConfigError, match=r"key .tolerance_m. given twice, on line 2 and on line 4"
    ):
        parse_yaml(text, "s.yaml")
    with pytest.raises(ConfigError, match="given twice"):
        parse_yaml("a: 1\na: 1\n", "s.yaml")  # even with the same value


def test_a_merge_key_is_overridden_by_the_mappings_own_keys() -> None:
    doc = parse_yaml("base: &b {x: 1, y: 2}\nd:\n  <<: *b\n  x: 3\n", "s.yaml")
    assert doc["d"] == {"x": 3, "y": 2}


def test_small_aliases_still_work() -> None:
    assert parse_yaml("j: &j [1, 1, 1]\nk: *j\n", "s.yaml") == {"j": [1, 1, 1], "k": [1, 1, 1]}


def test_a_yaml_bomb_is_refused_before_it_is_built() -> None:
    # 9^9 = 387 million values once expanded; three levels (729) is a config like any other
    assert len(parse_yaml(_bomb(3), "s.yaml")["c"]) == 9
    with pytest.raises(ConfigError, match=f"aliases expanded .* more than the {MAX_CONFIG_VALUES}"):
        parse_yaml(_bomb(9), "bomb.yaml")
    with pytest.raises(ConfigError, match="aliases expanded"):
        parse_yaml("a: &a [*a]\n", "loop.yaml")  # a list inside itself


def test_a_huge_list_and_a_huge_file_are_refused() -> None:
    with pytest.raises(ConfigError, match=f"more than the {MAX_CONFIG_VALUES} values"):
        parse_yaml("x: [" + ", ".join(["1"] * (MAX_CONFIG_VALUES + 10)) + "]\n", "list.yaml")
    big = "x: [" + ",".join(["1"] * (MAX_CONFIG_BYTES // 2 + 1)) + "]\n"
    with pytest.raises(ConfigError, match=f"more than the {MAX_CONFIG_BYTES} a config may be"):
        parse_yaml(big, "big.yaml")
    # just under the bound: read, as a config that size is meant
    assert len(parse_yaml("x: [" + ", ".join(["1"] * 5000) + "]\n", "ok.yaml")["x"]) == 5000


def test_yaml_12_floats_are_still_numbers() -> None:
    assert parse_yaml("a: 1e9\nb: +1e3\nc: -2E-3\n", "s.yaml") == {"a": 1e9, "b": 1e3, "c": -2e-3}


def test_a_duration_beyond_an_hour_is_refused(tmp_path: Path) -> None:
    text = (REPO / "configs" / "docking.yaml").read_text()
    assert "  duration_s: 12.0" in text
    p = tmp_path / "long.yaml"
    p.write_text(text.replace("  duration_s: 12.0", "  duration_s: 1.0e12", 1))
    with pytest.raises(ConfigError, match=r"duration_s.*<= 3600"):
        load_scenario(p)


@pytest.mark.parametrize("command", ["sitl", "fly"])
def test_the_cli_says_it_in_one_line_with_exit_2(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bomb = tmp_path / "bomb.yaml"
    bomb.write_text(_bomb(9))
    argv = [command, "--config", str(bomb)]
    argv += (
        ["--out", str(tmp_path / "out")]
        if command == "sitl"
        else ["--vehicle", "left", "--connect", "udpin:127.0.0.1:14540"]
    )
    assert main(argv) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bomb.yaml" in lines[0] and "a config may hold" in lines[0]
    assert not (tmp_path / "out").exists()  # refused before anything was written


DOCKING_TEXT = (REPO / "configs" / "docking.yaml").read_text()


def _edited(old: str, new: str) -> str:
    assert old in DOCKING_TEXT, old
    return DOCKING_TEXT.replace(old, new, 1)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        (_edited("  duration_s: 12.0", "  duration_s: 12.0\n  duration_s: 1.0e4"), "given twice"),
        (_edited("  duration_s: 12.0", "  duration_s: 1.0e12"), "duration_s"),
        (_edited("connect_timeout_s: 30.0", "connect_timeout_s: 1.0e9"), "connect_timeout_s"),
        (_edited("heartbeat_timeout_s: 3.0", "heartbeat_timeout_s: 3600"), "heartbeat_timeout_s"),
        (_edited("reconnect_window_s: 10.0", "reconnect_window_s: 1.0e6"), "reconnect_window_s"),
        (_edited("prestream_s: 1.0", "prestream_s: 1.0e5"), "prestream_s"),
        (_edited("divergence_s: 0.5", "divergence_s: 1.0e5"), "divergence_s"),
        (_edited("launch_s: 3.0", "launch_s: 1.0e7"), "launch_s"),
        ("a: [" + ",".join(["1"] * 300_000) + "]\n", "a config may hold"),
    ],
    ids=[
        "twice",
        "duration",
        "connect",
        "heartbeat",
        "reconnect",
        "prestream",
        "divergence",
        "launch",
        "huge_list",
    ],
)
def test_every_bad_config_is_one_line_naming_it_with_exit_2(
    text: str, says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Duplicate keys, a huge list, and a duration beyond its bound (each bound named): one
    line on stderr, exit 2, nothing written."""
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    assert main(["sitl", "--config", str(bad), "--out", str(tmp_path / "out")]) == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(lines) == 1 and says in lines[0], lines
    assert "given twice" in says or "may hold" in says or "<=" in lines[0], lines
    assert not (tmp_path / "out").exists()


def test_sitl_out_holding_foreign_files_is_refused_and_nothing_touched(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The files of a folder etmav did not write (package.json, notes.json) are never removed:
    ``etmav sitl --out`` refuses the folder in one line, exit 1, before anything is flown."""
    out = tmp_path / "project"
    out.mkdir()
    (out / "package.json").write_text("{}")
    (out / "notes.json").write_text('{"keep": true}')
    assert main(["sitl", "--out", str(out), "--no-plots"]) == 1
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "holds files that no etmav run wrote there" in err[0], err
    assert "notes.json, package.json" in err[0] and "nothing was removed" in err[0]
    assert sorted(p.name for p in out.iterdir()) == ["notes.json", "package.json"]
    assert (out / "notes.json").read_text() == '{"keep": true}'


def test_a_run_directory_is_reused_only_for_an_earlier_runs_files(tmp_path: Path) -> None:
    """An earlier run's files (its manifest complete) are removed before the next run, and only
    they; a file added beside them since, or the files of a run that never finished, refuse the
    folder with nothing removed."""
    out = tmp_path / "out"
    run_dir.claim(out, "etmav sitl", time.time() - 1.0)
    (out / "summary.json").write_text("{}")
    (out / "left.tlog").write_bytes(b"\xfd")
    assert run_dir.seal(out, "etmav sitl", time.time() - 1.0) == ["left.tlog", "summary.json"]
    run_dir.claim(out, "etmav sitl", time.time())  # the earlier run's results: removed
    assert [p.name for p in out.iterdir()] == [run_dir.MANIFEST]
    (out / "summary.json").write_text("{}")  # this run, killed before its end: never sealed
    with pytest.raises(run_dir.ForeignFilesError, match="never finished.*summary.json"):
        run_dir.claim(out, "etmav sitl", time.time())
    run_dir.seal(out, "etmav sitl", time.time() - 1.0)
    (out / "mine.txt").write_text("the user's")
    with pytest.raises(run_dir.ForeignFilesError, match="no etmav run wrote there: mine.txt"):
        run_dir.claim(out, "etmav sitl", time.time())
    assert (out / "summary.json").exists() and (out / "mine.txt").read_text() == "the user's"


def test_a_stop_before_any_child_started_still_leaves_a_summary_saying_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """SIGTERM before the simulator started: exit 4, and a summary.json that says nothing was
    flown (never a run without one), listed in the folder's manifest."""
    from etmav.tools import sitl
    from etmav.tools.run_children import RunInterrupted

    def stopped(*args: object) -> dict[str, object]:
        raise RunInterrupted("SIGTERM")

    monkeypatch.setattr(sitl, "fly_scenario", stopped)
    out = tmp_path / "out"
    assert main(["sitl", "--out", str(out), "--no-plots"]) == 4
    summary = json.loads((out / "summary.json").read_text())
    assert summary == {"ok": False, "interrupted": "SIGTERM", "flown": False, "vehicles": []}
    assert "nothing was flown" in capsys.readouterr().out
    manifest = json.loads((out / run_dir.MANIFEST).read_text())
    assert manifest["complete"] and manifest["files"] == ["summary.json"]
