"""Configs that cannot lie: a key given twice, a YAML bomb, a huge list and a flight of a
thousand hours are each refused with one error that names the rule (PyYAML alone takes the
last duplicate silently, and expands aliases into as many values as they nest to)."""

from __future__ import annotations

from pathlib import Path

import pytest

from etmav.core.config_reader import MAX_CONFIG_BYTES, MAX_CONFIG_VALUES, parse_yaml
from etmav.core.errors import ConfigError
from etmav.core.scenario import load_scenario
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


def test_sitl_removes_only_its_own_results() -> None:
    from etmav.tools.sitl import result_names

    names = result_names(["left", "right"])
    assert {"summary.json", "left.json", "right.progress.json"} <= set(names)
    assert "package.json" not in names and "notes.json" not in names
