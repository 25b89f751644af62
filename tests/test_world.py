"""The scenario's ``world:`` section: the simulated airframe, physics and autopilot parameters a
flight test flies in, merged over the generated simulator config and checked by the simulator's
own reader at the scenario's paths."""

from __future__ import annotations

from pathlib import Path

import pytest

from etmav.core.config_reader import merge_mappings
from etmav.core.errors import ConfigError
from etmav.core.scenario import load_scenario, with_world
from etmav.tools.sitl_run import check_sim_config, sim_config
from sim.config import world_record


def _scenario(tmp_path: Path, world: str) -> Path:
    base = (Path(__file__).parents[1] / "configs" / "docking.yaml").read_text()
    path = tmp_path / "s.yaml"
    path.write_text(base + "\n" + world)
    return path


def test_merge_is_key_by_key_and_leaves_its_inputs_alone() -> None:
    base = {"a": {"b": 1, "c": {"d": 2}}, "e": [1]}
    over = {"a": {"c": {"d": 3, "f": 4}}, "e": [2]}
    assert merge_mappings(base, over) == {"a": {"b": 1, "c": {"d": 3, "f": 4}}, "e": [2]}
    assert base == {"a": {"b": 1, "c": {"d": 2}}, "e": [1]}


def test_a_world_reaches_the_simulator_and_its_record(tmp_path: Path) -> None:
    world = (
        "world:\n  physics:\n    wind: {mean_ned_m_s: [2.0, 0.0, 0.0], gust_std_m_s: 0.5}\n"
        "  airframe: {mass_kg: 1.2}\n  params: {MPC_THR_HOVER: 0.49}\n"
    )
    scenario = load_scenario(_scenario(tmp_path, world))
    cfg = sim_config(scenario, speed=1.0, ideal_rates=False)
    record = world_record(check_sim_config(cfg, scenario))
    assert record["physics"]["wind"]["mean_ned_m_s"] == [2.0, 0.0, 0.0]
    assert record["physics"]["wind"]["gust_std_m_s"] == 0.5
    assert record["airframe"]["mass_kg"] == 1.2
    # the autopilot keeps the nominal hover thrust while the airframe needs more
    assert record["params"]["MPC_THR_HOVER"] == 0.49
    assert record["airframe"]["hover_thrust_norm"] > 0.55


def test_without_a_world_the_autopilot_hovers_the_airframe(tmp_path: Path) -> None:
    scenario = load_scenario(_scenario(tmp_path, ""))
    record = world_record(
        check_sim_config(sim_config(scenario, speed=1.0, ideal_rates=False), scenario)
    )
    assert record["params"]["MPC_THR_HOVER"] == record["airframe"]["hover_thrust_norm"]
    assert record["physics"]["wind"]["mean_ned_m_s"] == [0.0, 0.0, 0.0]


@pytest.mark.parametrize(
    ("world", "path"),
    [
        ("world:\n  wind: {mean_ned_m_s: [1, 0, 0]}\n", "world.wind"),
        ("world:\n  physics: 3\n", "world.physics"),
        ("world:\n  physics:\n    wind: {speed: 3}\n", "world.physics.wind.speed"),
        ("world:\n  airframe: {mass_kg: -1}\n", "world.airframe.mass_kg"),
        ("world:\n  params: {MPC_THR_HOVER: 0.95}\n", "world.params.MPC_THR_HOVER"),
    ],
)
def test_a_bad_world_is_an_error_at_its_path_in_the_scenario(
    tmp_path: Path, world: str, path: str
) -> None:
    source = _scenario(tmp_path, world)
    with pytest.raises(ConfigError) as err:
        scenario = load_scenario(source)
        check_sim_config(sim_config(scenario, speed=1.0, ideal_rates=False), scenario)
    assert err.value.path == path, str(err.value)


def test_noise_is_given_once(tmp_path: Path) -> None:
    world = (
        "noise: {position_std_m: 0.005}\nworld:\n  physics:\n    noise: {position_std_m: 0.01}\n"
    )
    with pytest.raises(ConfigError, match="noise"):
        load_scenario(_scenario(tmp_path, world))


def test_command_line_overrides_merge_over_the_file(tmp_path: Path) -> None:
    world = "world:\n  physics:\n    wind: {mean_ned_m_s: [2.0, 0.0, 0.0], gust_std_m_s: 0.5}\n"
    scenario = with_world(
        load_scenario(_scenario(tmp_path, world)),
        {"physics": {"wind": {"mean_ned_m_s": [0.0, 3.0, 0.0]}}},
    )
    cfg = sim_config(scenario, speed=1.0, ideal_rates=False)
    wind = world_record(check_sim_config(cfg, scenario))["physics"]["wind"]
    assert wind["mean_ned_m_s"] == [0.0, 3.0, 0.0]
    assert wind["gust_std_m_s"] == 0.5
