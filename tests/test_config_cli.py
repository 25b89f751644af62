"""Strict configuration errors (YAML path + rule) and the `etmav paper` CLI end to end."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from etmav.core.controller_config import load_paper
from etmav.core.errors import ConfigError
from etmav.tools.cli import main

ROOT = Path(__file__).resolve().parent.parent


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


def test_shipped_config_is_the_paper() -> None:
    cfg = load_paper(ROOT / "configs" / "paper.yaml")
    assert cfg.x0 == (-0.2949, 0.1868, 0.1704)
    assert cfg.rhos == (0.0, 0.01, 0.1)
    assert (
        cfg.controller.delta == 0.05
        and cfg.controller.eps == 0.05
        and cfg.controller.eps_bar == 0.1
    )


@pytest.mark.parametrize(
    ("text", "path", "rule"),
    [
        ("controller: {delta: -1}", "controller.delta", "must be > 0"),
        ("controller: {dleta: 0.1}", "controller.dleta", "unknown key"),
        ("extra: 1", "extra", "unknown key"),
        ("scenario: {x0: [1, 2]}", "scenario.x0", "must have 3 entries"),
        ("scenario: {x0: [1, .nan, 2]}", "scenario.x0[1]", "must be finite"),
        ("scenario: {rho: [0.1, -1]}", "scenario.rho[1]", "must be >= 0"),
        ("controller: {eps: 0.2}", "controller.eps", "must be < eps_bar"),
        ("controller: {Q: [[1, 0], [0, 1]]}", "controller.Q", "3x3"),
        ("controller: {Q: [[1, 1, 0], [0, 1, 0], [0, 0, 1]]}", "controller.Q", "symmetric"),
        ("controller: {jump_rule: coin}", "controller.jump_rule", "must be one of"),
        ("plant: {A: [[0, 1, 0], [0, 0, 1], [0, 0, 1]]}", "plant.A", "triple integrator"),
        ("scenario: {horizon_s: yes}", "scenario.horizon_s", "must be a number"),
        ("controller: [1, 2]", "controller", "must be a mapping"),
    ],
)
def test_config_errors_name_the_path_and_the_rule(
    tmp_path: Path, text: str, path: str, rule: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_paper(write(tmp_path, text))
    assert info.value.path == path
    assert rule in str(info.value)


def test_missing_file_and_bad_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="neither a file nor a default config"):
        load_paper(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_paper(write(tmp_path, "a: [1, 2"))


def test_cli_exits_2_with_the_config_message(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    cfg = write(tmp_path, "controller: {delta: 0}")
    assert main(["paper", "--config", str(cfg), "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "controller.delta" in err and "must be > 0" in err


@pytest.mark.sitl
def test_cli_paper_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "out"
    js = tmp_path / "runs.json"
    # the installed console script, as a user runs it
    script = Path(sys.executable).parent / "etmav"
    assert script.exists(), f"console script not installed beside {sys.executable}"
    proc = subprocess.run(
        [str(script), "paper", "--out", str(out), "--json", str(js)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert (out / "figure1.png").stat().st_size > 20_000
    data = json.loads(js.read_text())
    assert [r["rho"] for r in data["runs"]] == [0.0, 0.01, 0.1]
    keys = {"rho", "x0", "horizon", "events", "max_tracking_error", "final_state", "final_V"}
    for r in data["runs"]:
        assert set(r) == keys
        assert r["x0"] == [-0.2949, 0.1868, 0.1704] and r["horizon"] == 10.0
        for e in r["events"]:
            assert set(e) == {"t", "reason", "mode", "x"} and len(e["x"]) == 3
            assert e["reason"] in ("timer", "delta") and e["t"] > 0
    first = data["runs"][0]["events"][0]
    assert first["reason"] == "timer" and first["mode"] == 2 and abs(first["t"] - 1.6195) < 0.005
    assert data["runs"][0]["max_tracking_error"] < 1e-3
    assert sum(e["reason"] == "delta" for e in data["runs"][2]["events"]) >= 3


def test_cli_overrides(tmp_path: Path) -> None:
    js = tmp_path / "r.json"
    rc = main(
        [
            "paper",
            "--no-plot",
            "--x0",
            "1",
            "0",
            "0",
            "--rho",
            "0.05",
            "--horizon",
            "4",
            "--json",
            str(js),
        ]
    )
    assert rc == 0
    run = json.loads(js.read_text())["runs"][0]
    assert run["rho"] == 0.05 and run["x0"] == [1.0, 0.0, 0.0] and run["horizon"] == 4.0
    assert main(["paper", "--no-plot", "--horizon", "-1"]) == 2


@pytest.mark.parametrize(
    ("text", "path"),
    [
        ("plant: {max_jerk: 0.2}", "plant.max_jerk"),
        ("controller: {delta: 0.2}", "controller.delta"),
        ("controller: {Q: [[0, 0, 0], [0, 0, 0], [0, 0, 0]]}", "controller.Q"),
    ],
)
def test_parameters_breaking_the_paper_are_config_errors(
    tmp_path: Path, text: str, path: str
) -> None:
    with pytest.raises(ConfigError) as info:
        load_paper(write(tmp_path, text))
    assert info.value.path == path


def test_early_stop_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["paper", "--no-plot", "--rho", "0", "--horizon", "30", "--max-jumps", "5"]) == 1
    assert "ended early" in capsys.readouterr().err
