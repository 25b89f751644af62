"""The default configs ship inside the package and agree with the repository's readable copies;
``etmav config`` lists, shows and copies them; ``--config NAME`` takes them anywhere."""

from __future__ import annotations

from pathlib import Path

import pytest

from etmav.core import defaults
from etmav.core.errors import ConfigError
from etmav.core.scenario import load_scenario
from etmav.tools.cli import main

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("name", defaults.names())
def test_the_shipped_default_is_the_repositorys_copy(name: str) -> None:
    shipped = defaults.default_text(name)
    readable = (REPO / "configs" / defaults.DEFAULTS[name][0]).read_text(encoding="utf-8")
    assert shipped == readable, f"etmav/configs and configs/ differ for {name}: copy one over"


def test_a_default_is_taken_by_name_and_a_file_wins_over_a_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # far from the repository
    assert load_scenario("docking").source == "etmav:docking"
    (tmp_path / "docking").write_text((REPO / "configs" / "docking.yaml").read_text())
    assert load_scenario("docking").source == "docking"  # the file in this directory
    with pytest.raises(ConfigError, match="neither a file nor a default config"):
        load_scenario("nope")


def test_config_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["config", "list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in defaults.names())
    assert main(["config", "show", "paper"]) == 0
    assert capsys.readouterr().out == defaults.default_text("paper")
    assert main(["config", "copy", "docking", str(tmp_path)]) == 0
    copied = tmp_path / "docking.yaml"
    assert copied.read_text() == defaults.default_text("docking")
    assert load_scenario(copied).vehicles  # a copy is a valid config to edit
    assert main(["config", "copy", "docking", str(copied)]) == 2  # no silent overwrite
    assert "--force" in capsys.readouterr().err
    assert main(["config", "copy", "docking", str(copied), "--force"]) == 0
    assert main(["config", "show", "nope"]) == 2


def test_the_service_flies_the_shipped_first_flight_from_the_ground_with_its_start_stated() -> None:
    """deploy/etmav.env names a vehicle of the scenario the docs tell the user to copy there
    (`etmav config copy tethered /etc/etmav/scenario.yaml`): on the ground, a start stated,
    never a random launch on a real vehicle; and no install step names a package index."""
    env = dict(
        line.split("=", 1)
        for line in (REPO / "deploy" / "etmav.env").read_text().splitlines()
        if line and not line.startswith("#")
    )
    docs = (REPO / "docs" / "real-vehicle.md").read_text()
    assert "etmav config copy tethered /etc/etmav/scenario.yaml" in docs
    assert env["ETMAV_CONFIG"] == "/etc/etmav/scenario.yaml"
    scenario = load_scenario("tethered")
    [vehicle] = [v for v in scenario.vehicles if v.name == env["ETMAV_VEHICLE"]]
    assert not vehicle.random_spawn and vehicle.spawn.kind == "ground"
    assert vehicle.spawn.start_ned_m is not None
    assert "pip install 'etmav[" not in docs and "pip install etmav" not in docs
