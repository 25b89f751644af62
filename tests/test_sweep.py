"""`etmav sweep`: the points, the closed loop each runs, the table (reproducible, resumable), local
processes and a Dask cluster giving the same rows, and the command line's errors."""

from __future__ import annotations

from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from etmav.control.controller import Planner, dual_mode_triple_integrator
from etmav.control.trigger import PeriodicTrigger
from etmav.core.config_reader import Reader
from etmav.core.controller_config import ControllerConfig
from etmav.core.errors import ConfigError
from etmav.core.ports import reserve_offset
from etmav.core.scenario import read_scenario
from etmav.hybrid.closed_loop import ClosedLoop, Sinusoid
from etmav.tools import cli
from etmav.tools.sweep import run_sweep
from etmav.tools.sweep_points import (
    SweepRow,
    run_closed_loop,
    sitl_outcome,
    sitl_scenario,
)
from etmav.tools.sweep_space import Axis, RunSettings, SweepPoint, SweepSpace
from etmav.tools.sweep_table import COLUMNS, read_table, write_table

REPO = Path(__file__).resolve().parent.parent
RUN = RunSettings(horizon_s=4.0)


def _space(**axes: tuple[float, ...]) -> SweepSpace:
    values = {"delta": (0.05,), "tau_bar": (1.0,), "eps_bar": (0.1,), "eps_ratio": (0.5,)}
    values |= {"max_jerk": (1.0,), "rho": (0.0, 0.1)} | axes
    return SweepSpace(
        triggers=("event", "periodic:0.1"),
        seeds=(0, 1, 2),
        **{k: Axis(f"--{k.replace('_', '-')}", tuple(v)) for k, v in values.items()},
    )


def _points() -> list[SweepPoint]:
    return _space(delta=(0.02, 0.05)).grid(RUN)


# -- points -----------------------------------------------------------------------------------


def test_grid_does_not_repeat_periodic_points_over_delta_and_tau_bar() -> None:
    space = _space(delta=(0.02, 0.05), tau_bar=(0.5, 1.0))
    points = space.grid(RUN)
    event = [p for p in points if p.trigger == "event"]
    periodic = [p for p in points if p.trigger == "periodic:0.1"]
    assert len(event) == 2 * 2 * 2 * 3  # δ, τ̄, ρ, seeds
    assert len(periodic) == 2 * 3  # ρ, seeds
    assert all(p.delta is None and p.tau_bar is None for p in periodic)
    assert len({p.key for p in points}) == len(points)
    assert [p.seed for p in points[:3]] == [0, 1, 2]  # the seed varies fastest


def test_key_changes_with_every_parameter() -> None:
    p = _points()[0]
    for f in fields(SweepPoint):
        v = getattr(p, f.name)
        other = {str: "periodic:0.2", int: v + 1 if isinstance(v, int) else v}.get(type(v))
        if isinstance(v, float):
            other = v * 1.5 + 0.001
        assert other is not None, f.name
        assert replace(p, **{f.name: other}).key != p.key, f.name


def test_random_sample_is_seeded_and_inside_its_ranges() -> None:
    space = replace(
        _space(),
        delta=Axis("--delta", span=(0.01, 0.05)),
        tau_bar=Axis("--tau-bar", span=(0.5, 2.0)),
    )
    a, b, c = space.sample(50, 3, RUN), space.sample(50, 3, RUN), space.sample(50, 4, RUN)
    assert a == b and a != c
    event = [p for p in a if p.trigger == "event"]
    assert event and all(0.01 <= p.delta <= 0.05 for p in event)  # type: ignore[operator]
    assert all(0.5 <= p.tau_bar <= 2.0 for p in event)  # type: ignore[operator]
    assert {p.rho for p in a} <= {0.0, 0.1}


def test_grid_refuses_a_range() -> None:
    space = replace(_space(), delta=Axis("--delta", span=(0.01, 0.05)))
    with pytest.raises(ConfigError, match="--delta.*random"):
        space.grid(RUN)


def test_seed_draws_the_initial_state_in_the_box() -> None:
    p = _points()[0]
    x0 = np.array(p.initial_state())
    assert np.all(np.abs(x0) <= p.x0_box)
    np.testing.assert_array_equal(x0, np.random.default_rng(p.seed).uniform(-1, 1, 3))
    assert replace(p, seed=p.seed + 1).initial_state() != p.initial_state()


# -- one point -------------------------------------------------------------------------------


@pytest.mark.parametrize("trigger", ["event", "periodic:0.1"])
def test_a_point_is_its_closed_loop(trigger: str) -> None:
    point = next(p for p in _points() if p.trigger == trigger and p.rho == 0.1)
    row = run_closed_loop(point)
    cfg = ControllerConfig(delta=point.delta or 0.05, tau_bar=point.tau_bar or 1.0)
    graph, event_trigger = dual_mode_triple_integrator(cfg)
    trig = event_trigger if trigger == "event" else PeriodicTrigger(0.1)
    res = ClosedLoop(Planner(graph), trig, Sinusoid(0.1)).run(
        point.initial_state(), point.horizon_s
    )
    o = row.outcome
    assert o.status == "horizon"
    # events at the horizon itself (periodic MPC's tick at T) plan for after it: not counted
    events = [e for e in res.events if e.t < point.horizon_s - 1e-6]
    assert o.messages == len(events) == o.delta_events + o.timer_events
    assert o.messages_per_s == len(events) / point.horizon_s
    before = res.solution.j <= len(events)
    assert o.max_tracking_error == float(np.max(res.tracking_error()[before]))
    final = res.solution.xi[before][-1, :3]
    assert o.final_state_norm == pytest.approx(np.linalg.norm(final), rel=1e-14)
    assert abs(res.solution.t[before][-1] - point.horizon_s) < 1e-6
    if trigger == "event":
        assert o.max_tracking_error <= point.delta + 1e-9  # type: ignore[operator]
    else:  # the ticks k·0.1 < T
        assert o.messages == round(point.horizon_s / 0.1) - 1 and o.delta_events == 0


def test_a_shared_lqr_gain_builds_the_same_controller() -> None:
    from etmav.control.lqr import lqr

    cfg = ControllerConfig(delta=0.03, tau_bar=0.7)
    A, B = [[0, 1, 0], [0, 0, 1], [0, 0, 0]], [[0], [0], [1]]
    gain = lqr(A, B, cfg.Q_matrix, [[cfg.R]])
    runs = []
    for shared in (None, gain):
        graph, trigger = dual_mode_triple_integrator(cfg, gain=shared)
        runs.append(ClosedLoop(Planner(graph), trigger, Sinusoid(0.1)).run([0.5, -0.2, 0.1], 4.0))
    assert [(e.t, e.reason) for e in runs[0].events] == [(e.t, e.reason) for e in runs[1].events]
    other = lqr(A, B, np.diag([1.0, 1.0, 1.0]), [[1.0]])
    with pytest.raises(ValueError, match="gain is the LQR solution"):
        dual_mode_triple_integrator(cfg, gain=other)


# -- the table: reproducible, resumable -------------------------------------------------------


def test_table_round_trips_exactly(tmp_path: Path) -> None:
    rows = [run_closed_loop(p) for p in _points()[:6]]
    rows.append(replace(rows[0], point=replace(rows[0].point, seed=99)))
    write_table(tmp_path / "t.csv", rows)
    back, bad = read_table(tmp_path / "t.csv")
    assert bad == 0 and back == rows


def test_a_table_of_other_columns_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "old.csv"
    path.write_text(",".join(COLUMNS[:-1]) + "\n")
    with pytest.raises(ConfigError, match="--out"):
        run_sweep(_points(), path)


def test_sweep_is_reproducible(tmp_path: Path) -> None:
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    run_sweep(_points(), a)
    run_sweep(_points(), b)
    assert a.read_bytes() == b.read_bytes()


def test_resume_runs_only_the_missing_points(tmp_path: Path) -> None:
    points = _points()
    fresh, resumed = tmp_path / "fresh.csv", tmp_path / "resumed.csv"
    run_sweep(points, fresh)
    first = run_sweep(points[:10], resumed)
    assert (first.ran, first.skipped) == (10, 0)
    seen: list[str] = []
    second = run_sweep(points, resumed, on_rows=lambda rows: seen.extend(r.point.key for r in rows))
    assert (second.ran, second.skipped) == (len(points) - 10, 10)
    assert sorted(seen) == sorted(p.key for p in points[10:])
    assert resumed.read_bytes() == fresh.read_bytes()
    third = run_sweep(points, resumed, on_rows=lambda rows: seen.extend(["again"]))
    assert third.ran == 0 and "again" not in seen


def test_resume_after_a_killed_write_redoes_the_broken_line(tmp_path: Path) -> None:
    points = _points()
    fresh, killed = tmp_path / "fresh.csv", tmp_path / "killed.csv"
    run_sweep(points, fresh)
    text = fresh.read_text()
    cut = text.rstrip("\n").rfind("\n") + 40  # in the middle of the last row
    killed.write_text(text[:cut])
    report = run_sweep(points, killed)
    assert report.ran == 1
    assert killed.read_bytes() == fresh.read_bytes()


def test_rows_of_other_sweeps_are_kept(tmp_path: Path) -> None:
    path = tmp_path / "t.csv"
    points = _points()
    run_sweep(points[:5], path)
    report = run_sweep(points[5:8], path)
    rows, _ = read_table(path)
    assert [r.point.key for r in rows] == [p.key for p in points[5:8] + points[:5]]
    assert [r.point for r in report.rows] == points[5:8]


# -- local processes and a Dask cluster: the same rows ----------------------------------------


@pytest.mark.sitl
def test_local_processes_and_a_dask_cluster_give_the_same_rows(tmp_path: Path) -> None:
    distributed = pytest.importorskip("dask.distributed")
    points = _points()
    here, pool, dask = tmp_path / "here.csv", tmp_path / "pool.csv", tmp_path / "dask.csv"
    reference = run_sweep(points, here, workers=1)
    local = run_sweep(points, pool, workers=2)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        remote = run_sweep(points, dask, dask_address=cluster.scheduler_address)
    assert local.ran == remote.ran == len(points)
    assert local.rows == reference.rows == remote.rows
    assert pool.read_bytes() == here.read_bytes() == dask.read_bytes()


# -- SITL points ------------------------------------------------------------------------------


def test_sitl_scenario_carries_the_point(tmp_path: Path) -> None:
    base = yaml.safe_load((REPO / "configs" / "docking.yaml").read_text())
    point = replace(_points()[0], delta=0.03, tau_bar=0.7, eps_bar=0.12, max_jerk=1.5)
    data = sitl_scenario(base, point)
    scenario = read_scenario(Reader(data, "", "scenario.yaml"))
    ctl = scenario.daemon.controller
    assert (ctl.delta, ctl.tau_bar, ctl.eps_bar, ctl.eps) == (0.03, 0.7, 0.12, point.eps)
    assert scenario.duration_s == point.horizon_s
    assert data["vehicle"]["max_jerk_m_s3"] == [1.5, 1.5, 1.5]
    assert base["controller"]["delta"] == 0.05  # the base is not modified


def test_sitl_outcome_sums_the_vehicles() -> None:
    ev = [{"t": 1.0, "axis": "n", "reason": "timer"}, {"t": 2.0, "axis": "e", "reason": "delta"}]
    summary = {
        "ok": False,
        "vehicles": [
            {
                "name": "left",
                "events": ev,
                "failsafes": [],
                "final_position_error_m": 0.01,
                "final_speed_m_s": 0.02,
            },
            {
                "name": "right",
                "events": ev[:1],
                "failsafes": [{"kind": "tilt"}],
                "final_position_error_m": 0.03,
                "final_speed_m_s": 0.01,
            },
        ],
    }
    o = sitl_outcome(summary, 12.0)
    assert (o.status, o.messages, o.delta_events, o.timer_events) == ("failed", 3, 1, 2)
    assert o.messages_per_s == 3 / 12.0
    assert (o.final_position_error, o.final_speed) == (0.03, 0.02)
    assert "right: tilt" in o.message and o.max_tracking_error is None


# -- the command line -------------------------------------------------------------------------


def _cli(tmp_path: Path, *args: str) -> list[str]:
    return ["sweep", "--out", str(tmp_path / "s.csv"), "--no-progress", "--workers", "1", *args]


@pytest.mark.parametrize(
    ("args", "option", "words"),
    [
        (["--delta", "-1"], "--delta", "> 0"),
        (["--delta", "abc"], "--delta", "not a number"),
        (["--delta", "0.01:0.05"], "--delta", "random"),
        (["--delta", "0.2"], "--delta", "Assumption 2"),
        (["--max-jerk", "0.3"], "--max-jerk", "input limit"),
        (["--eps-ratio", "1"], "--eps-ratio", "< 1"),
        (["--rho", "-0.1"], "--rho", ">= 0"),
        (["--tau-bar", "1:2:1"], "--tau-bar", "N >= 2"),
        (["--trigger", "periodic:0"], "--trigger", "> 0"),
        (["--trigger", "sometimes"], "--trigger", "unknown kind"),
        (["--seeds", "-3"], "--seeds", ">= 0"),
        (["--seeds", "5:2"], "--seeds", "A < B"),
        (["--horizon", "0"], "--horizon", "> 0"),
        (["--random", "0"], "--random", ">= 1"),
        (["--sample-seed", "3"], "--sample-seed", "--random"),
        (["--workers", "0"], "--workers", ">= 1"),
        (["--dask", "tcp://127.0.0.1:1"], "--workers", "--dask"),
        (["--sitl", "--trigger", "event", "periodic:0.1"], "--trigger", "SITL"),
        (["--sitl", "--rho", "0.1"], "--rho", "SITL"),
        (["--sitl", "--sitl-speed", "100"], "--sitl-speed", "(0, 50]"),
    ],
)
def test_bad_options_name_the_option_value_and_rule(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    args: list[str],
    option: str,
    words: str,
) -> None:
    assert cli.main(_cli(tmp_path, *args)) == 2
    err = capsys.readouterr().err
    assert f"config error: {option}: " in err and words in err
    assert not (tmp_path / "s.csv").exists()


def test_the_table_must_be_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["sweep", "--out", str(tmp_path / "s.parquet"), "--no-progress"]) == 2
    assert "--out" in capsys.readouterr().err


def test_command_writes_table_and_figure(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("matplotlib")
    png = tmp_path / "f.png"
    args = _cli(
        tmp_path,
        "--seeds",
        "0:2",
        "--horizon",
        "3",
        "--trigger",
        "event",
        "periodic:0.5",
        "--rho",
        "0.1",
        "--plot",
        str(png),
    )
    assert cli.main(args) == 0
    rows, _ = read_table(tmp_path / "s.csv")
    assert len(rows) == 2 * 2  # kinds, seeds
    assert all(isinstance(r, SweepRow) and r.outcome.status == "horizon" for r in rows)
    assert png.stat().st_size > 10_000
    assert cli.main(args) == 0
    assert "ran 0, skipped 4" in capsys.readouterr().out


@pytest.mark.sitl
def test_a_sitl_point_flies_the_scenario_with_its_values(tmp_path: Path) -> None:
    """One point through `etmav sitl`: the flight's scenario carries the point's δ, its events
    become the row's messages."""
    out = tmp_path / "sitl.csv"
    args = [
        "sweep",
        "--sitl",
        "--seeds",
        "1",
        "--delta",
        "0.04",
        "--horizon",
        "12",  # the docking's own: at 6 s a module was still 7 cm out once (a failed point)
        "--sitl-speed",
        "2",  # as every flying test: at 3 a loaded 2-core machine's stalls of 60 ms are 180 ms
        # of the vehicles' time, over the latency failsafe's 150 ms (measured: 2 of 3 runs here)
        "--workers",
        "1",
        "--out",
        str(out),
        "--no-progress",
    ]
    with reserve_offset(2) as ports:  # ports no other run of this machine holds
        code = cli.main([*args, "--sitl-port-offset", str(ports.offset)])
    (row,) = read_table(out)[0]
    o = row.outcome
    assert code == 0, (o.status, o.message, o.final_position_error)
    assert o.status == "ok" and o.messages == o.delta_events + o.timer_events > 0
    assert o.messages_per_s == o.messages / 12.0 and o.final_position_error is not None
    flight = tmp_path / "sitl_sitl" / row.point.key
    assert yaml.safe_load((flight / "scenario.yaml").read_text())["controller"]["delta"] == 0.04
    summary = yaml.safe_load((flight / "summary.json").read_text())
    assert o.messages == sum(len(v["events"]) for v in summary["vehicles"])
