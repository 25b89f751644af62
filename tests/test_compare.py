"""``etmav compare``: its run specs and scenarios (pure), its records and aggregates from a
run's files, and one small comparison flown end to end (marked sitl)."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from etmav.companion.recorder import TRACE_COLUMNS
from etmav.core.config_reader import Reader, parse_yaml
from etmav.core.defaults import resolve
from etmav.core.errors import ParameterError
from etmav.core.ports import reserve_offset
from etmav.core.scenario import read_scenario
from etmav.tools.compare_plan import (
    FLEET,
    PAIRS,
    SPACING_M,
    Controller,
    RunSpec,
    parse_controllers,
    parse_ints,
    run_specs,
    scenario_text,
)
from etmav.tools.compare_report import aggregate, largest_fleet, run_record

REPO = Path(__file__).resolve().parents[1]
EVENT, P10 = Controller("event"), Controller("periodic", 0.1)


def _docking() -> dict[str, Any]:
    src = resolve("docking")
    doc: dict[str, Any] = parse_yaml(src.text, src.name)
    return doc


# -- specs and scenarios ---------------------------------------------------------------------


def test_controllers_and_lists_parse_and_bad_items_name_the_option() -> None:
    assert parse_controllers("event,periodic:0.02", "--controllers") == (
        EVENT,
        Controller("periodic", 0.02),
    )
    assert parse_ints("1..3,8", "--vehicles", 1, 16) == (1, 2, 3, 8)
    assert parse_ints("none", "--vehicles", 1, 16) == ()
    for bad, rule in (
        ("periodic:0", "0.001 <= PERIOD_S"),
        ("periodic:x", "0.001 <= PERIOD_S"),
        ("lqr", "event or periodic"),
        ("event,event", "twice"),
    ):
        with pytest.raises(ParameterError, match=rule) as e:
            parse_controllers(bad, "--controllers")
        assert e.value.param == "--controllers"
    with pytest.raises(ParameterError, match="1..16"):
        parse_ints("0..3", "--vehicles", 1, 16)
    with pytest.raises(ParameterError, match="a list like"):
        parse_ints("1-3", "--vehicles", 1, 16)


def test_specs_fly_every_controller_on_every_seed_and_the_fleets_on_the_radio() -> None:
    specs = run_specs((EVENT, P10), (1, 2), "ideal", (EVENT,), (1, 2, 3))
    pairs = [s for s in specs if s.study == PAIRS]
    fleet = [s for s in specs if s.study == FLEET]
    assert {(s.controller, s.seed) for s in pairs} == {(c, k) for c in (EVENT, P10) for k in (1, 2)}
    assert all(s.vehicles is None and s.channel == "ideal" for s in pairs)
    assert [(s.vehicles, s.seed, s.channel) for s in fleet] == [(n, 1, "radio") for n in (1, 2, 3)]
    assert len({s.name for s in specs}) == len(specs)  # one directory each


def test_a_spec_scenario_is_the_docking_with_its_trigger_seed_and_fleet() -> None:
    doc = _docking()
    text = scenario_text(doc, RunSpec(FLEET, P10, 7, 4, "radio"))
    sc = read_scenario(Reader.from_text(text, "t"))
    assert sc.daemon.controller.trigger == "periodic" and sc.daemon.controller.period_s == 0.1
    assert sc.seed == 7 and len(sc.vehicles) == 4
    east = [v.target_ned_m[1] for v in sc.vehicles]
    assert np.allclose(np.diff(east), SPACING_M) and abs(sum(east)) < 1e-12
    assert {v.target_ned_m[2] for v in sc.vehicles} == {-5.0}
    # a pair of the docking's formation is the docking's own targets
    pair = read_scenario(
        Reader.from_text(scenario_text(doc, RunSpec(FLEET, EVENT, 1, 2, "radio")), "t")
    )
    own = read_scenario(resolve("docking").reader())
    assert np.allclose(
        [v.target_ned_m for v in pair.vehicles], [v.target_ned_m for v in own.vehicles]
    )
    # the event-triggered scenario leaves the controller as the docking has it
    ev = read_scenario(
        Reader.from_text(scenario_text(doc, RunSpec(PAIRS, EVENT, 3, None, "ideal")), "t")
    )
    assert (
        ev.daemon.controller == own.daemon.controller and ev.vehicles == own.with_seed(3).vehicles
    )


# -- records from a run's files --------------------------------------------------------------


def _trace(path: Path, target: tuple[float, float, float], *, miss_after: float | None) -> None:
    """A synthetic trace: on plans from t = 0, 0.1 m off the plan at t = 1, at the target from
    t = 2 (or leaving it again at ``miss_after``)."""
    rows = []
    for k in range(-10, 301):
        t = 0.02 * k
        pos = np.array(target) + (np.array([0.5, 0, 0]) if t < 2.0 else 0.0)
        if miss_after is not None and t >= miss_after:
            pos = pos + np.array([0.0, 0.1, 0.0])
        ref = pos - (np.array([0.1, 0, 0]) if abs(t - 1.0) < 1e-9 else 0.0)
        row = dict.fromkeys(TRACE_COLUMNS, 0.0)
        row["t_s"] = t
        for i, a in enumerate("ned"):
            row[f"pos_{a}_m"], row[f"ref_pos_{a}_m"] = pos[i], ref[i]
            row[f"mode_{a}"] = 0 if t < 0 else 1
        rows.append(row)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TRACE_COLUMNS)
        w.writeheader()
        w.writerows(rows)


def _summary(errors: list[float | None], codes: list[int]) -> dict[str, Any]:
    vs = []
    for i, (e, c) in enumerate(zip(errors, codes, strict=True)):
        planner = {"reports_received": 10, "plans_sent": 10 + i, "lost": 1, "dropped": 0}
        vs.append(
            {
                "name": f"m{i + 1}",
                "target_ned": [0.0, 0.1 * i, -5.0],
                "final_position_error_m": e,
                "final_speed_m_s": 0.01,
                "failsafes": [] if c == 0 else [{"kind": "divergence"}],
                "exit_code": c,
                "links": {"plan_planner_side": planner},
                "details": {"plan_link": {"stale_plans": 2}, "planner_silent": [{}]},
            }
        )
    return {
        "duration_s": 6.0,
        "vehicles": vs,
        "links": {
            "plan": {"messages": 60, "bytes": 3000},
            "setpoint": {"messages": 600, "bytes": 30600},
        },
        "max_queue_delay_s": 0.25,
    }


def test_a_record_has_the_issue_keys_and_measures_the_traces(tmp_path: Path) -> None:
    _trace(tmp_path / "m1_trace.csv", (0.0, 0.0, -5.0), miss_after=None)
    _trace(tmp_path / "m2_trace.csv", (0.0, 0.1, -5.0), miss_after=5.0)
    spec = RunSpec(FLEET, P10, 1, 2, "radio")
    r = run_record(spec, _summary([0.01, 0.1], [0, 1]), tmp_path, 0.03)
    assert {"controller", "period_s", "seed", "vehicles", "channel", "links", "all_docked"} <= set(
        r
    )
    assert (r["controller"], r["period_s"], r["vehicles"], r["channel"]) == (
        "periodic",
        0.1,
        2,
        "radio",
    )
    assert r["links"] == {
        "plan": {"messages": 60, "bytes": 3000},
        "setpoint": {"messages": 600, "bytes": 30600},
    }
    assert r["plan_messages_per_s"] == 10.0 and r["plan_bytes_per_s"] == 500.0
    # the setpoints of the scenario: the traces' rows from t = 0 (301 each), 51 bytes each
    assert r["setpoint_messages_per_s"] == pytest.approx(2 * 301 / 6.0)
    assert r["setpoint_bytes_per_s"] == pytest.approx(2 * 301 / 6.0 * 51.0)
    assert r["max_final_position_error_m"] == 0.1 and not r["all_docked"] and r["docked"] == 1
    assert r["max_tracking_error_m"] == pytest.approx(0.1)  # the 0.1 m off the plan at t = 1
    assert r["time_to_target_s"] == math.inf  # m2 left the target set at 5 s, not back by 6 s
    assert r["ocp_solves"] == 21 and r["lost_or_dropped"] == 2
    assert r["stale_plans"] == 4 and r["planner_silent"] == 2
    assert r["failsafes"] == ["divergence"] and r["max_queue_delay_s"] == 0.25
    one = run_record(spec, _summary([0.01], [0]), tmp_path, 0.03)
    assert one["all_docked"] and one["time_to_target_s"] == pytest.approx(2.0)
    # a daemon that died: no final error: never docked, the worst figure
    dead = run_record(spec, _summary([None], [1]), tmp_path, 0.03)
    assert dead["max_final_position_error_m"] == math.inf and not dead["all_docked"]


def _rec(study: str, key: str, n: int, docked: bool, **kw: float) -> dict[str, Any]:
    base = {
        "study": study,
        "controller_key": key,
        "vehicles": n,
        "all_docked": docked,
        "seed": 1,
        "duration_s": 10.0,
        "ocp_solves": 10,
        "plan_messages_per_s": 1.0,
        "plan_bytes_per_s": 100.0,
        "setpoint_messages_per_s": 50.0,
        "max_final_position_error_m": 0.01,
        "max_tracking_error_m": 0.1,
        "time_to_target_s": 3.0,
        "failsafes": [],
    }
    return base | kw


def test_the_largest_fleet_is_the_last_size_before_the_first_miss() -> None:
    runs = [_rec(FLEET, "event", n, True) for n in (1, 2, 3)]
    runs += [_rec(FLEET, "periodic_0.1", 1, True), _rec(FLEET, "periodic_0.1", 2, False)]
    runs += [_rec(FLEET, "periodic_0.05", 1, False)]
    assert largest_fleet(runs) == {"event": 3, "periodic_0.1": 1, "periodic_0.05": 0}


def test_event_against_50_hz_periodic_ratios() -> None:
    runs = [
        _rec(PAIRS, "event", 2, True, plan_messages_per_s=10.0, plan_bytes_per_s=700.0),
        _rec(PAIRS, "periodic_0.02", 2, True, plan_messages_per_s=600.0, plan_bytes_per_s=35000.0),
        _rec(
            PAIRS,
            "periodic_0.02",
            2,
            True,
            plan_messages_per_s=600.0,
            plan_bytes_per_s=35000.0,
            max_final_position_error_m=0.02,
        ),
    ]
    v = aggregate(runs)["event_vs_periodic"]
    assert v["messages_ratio"] == 60.0 and v["bytes_ratio"] == 50.0
    assert v["final_error_ratio"] == 0.5  # event's worst 1 cm against periodic's worst 2 cm


def test_a_ratio_is_never_taken_against_a_run_that_did_not_dock() -> None:
    runs = [
        _rec(PAIRS, "event", 2, True, plan_messages_per_s=10.0),
        _rec(PAIRS, "periodic_0.02", 2, False, plan_messages_per_s=600.0),
    ]
    agg = aggregate(runs)
    assert agg["event_vs_periodic"]["no_ratio"].startswith("the baseline did not dock")
    assert "messages_ratio" not in agg["event_vs_periodic"]
    eq = agg["equal_accuracy"]
    assert eq["periodic"] is None and eq["plan_messages_ratio"] is None
    assert eq["verdict"].startswith("no periodic rate flown (periodic_0.02)")


def test_the_equal_accuracy_saving_is_against_the_cheapest_periodic_rate_as_good() -> None:
    def periodic(period: float, err: float, ttt: float, docked: bool = True) -> dict[str, Any]:
        return _rec(
            PAIRS,
            f"periodic_{period:g}",
            2,
            docked,
            period_s=period,
            plan_messages_per_s=6.0 / period,
            plan_bytes_per_s=400.0 / period,
            ocp_solves=int(30 / period),
            planner_cpu_s=0.4 / period,
            max_final_position_error_m=err,
            time_to_target_s=ttt,
        )

    runs = [
        _rec(
            PAIRS,
            "event",
            2,
            True,
            plan_messages_per_s=10.0,
            plan_bytes_per_s=700.0,
            planner_cpu_s=0.5,
        ),
        periodic(0.2, 0.02, 3.0),  # cheapest, but less accurate: not a match
        periodic(0.1, 0.01, 4.0),  # as accurate, but slower to the target: not a match
        periodic(0.05, 0.01, 3.0),  # the match
        periodic(0.01, 0.005, 2.0),  # better still, but dearer
        periodic(0.04, 0.001, 1.0, docked=False),  # never a match
    ]
    eq = aggregate(runs)["equal_accuracy"]
    assert eq["periodic"]["key"] == "periodic_0.05" and eq["periodic"]["period_s"] == 0.05
    assert eq["plan_messages_ratio"] == pytest.approx(120.0 / 10.0)
    assert eq["plan_bytes_ratio"] == pytest.approx(8000.0 / 700.0)
    assert eq["ocp_solves_ratio"] == pytest.approx(60.0 / 1.0)  # 600 solves / 10 s against 10
    assert eq["planner_cpu_ratio"] == pytest.approx(8.0 / 0.5)  # the planner's own CPU seconds
    unknown = aggregate([{**r, "planner_cpu_s": None} for r in runs])["equal_accuracy"]
    assert unknown["planner_cpu_ratio"] is None  # a run that did not say it: no ratio
    assert eq["criterion"] and eq["verdict"] == "matched by periodic_0.05"
    bad = aggregate([{**runs[0], "all_docked": False}, *runs[1:]])["equal_accuracy"]
    assert bad["periodic"] is None and "event-triggered controller did not dock" in bad["verdict"]


# -- end to end ------------------------------------------------------------------------------


@pytest.mark.sitl
def test_a_small_comparison_writes_its_report_from_what_was_flown(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    cmd = [sys.executable, "-m", "etmav", "compare", "--out", str(out), "--seeds", "2"]
    cmd += [
        "--controllers",
        "event,periodic:0.1",
        "--vehicles",
        "1",
        "--fleet-controllers",
        "event",
    ]
    cmd += ["--speed", "2", "--duration", "8"]
    with reserve_offset(2):  # compare reserves its own block; this keeps other tests clear
        proc = subprocess.run(
            cmd, cwd=REPO, capture_output=True, text=True, timeout=400, check=False
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    doc = json.loads((out / "report.json").read_text())
    assert [(r["study"], r["controller_key"]) for r in doc["runs"]] == [
        (PAIRS, "event"),
        (PAIRS, "periodic_0.1"),
        (FLEET, "event"),
    ]
    for r in doc["runs"]:
        run_dir = out / "runs" / r["name"]
        with open(run_dir / "messages.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        # the report's plan link is the planner's accounting of the wire, message by message
        assert r["links"]["plan"]["messages"] == len(rows) > 0
        assert r["links"]["plan"]["bytes"] == sum(int(x["wire_bytes"]) for x in rows)
        summary = json.loads((run_dir / "summary.json").read_text())
        assert r["links"]["setpoint"]["messages"] == sum(
            v["setpoints_sent"] for v in summary["vehicles"]
        )
        assert r["duration_s"] == 8.0
    event, periodic = doc["runs"][0], doc["runs"][1]
    # 10 Hz on three axes and two vehicles: about 2 x 3 x 10 x 8 reports and as many plans
    assert periodic["links"]["plan"]["messages"] > 0.8 * 2 * 2 * 3 * 10 * 8
    # (5.4x fewer on a quiet machine; a loaded one, its loop late, triggers more: 3.1x seen)
    assert event["links"]["plan"]["messages"] < periodic["links"]["plan"]["messages"] / 2.5
    assert set(doc["largest_fleet"]) == {"event"}
    md = (out / "report.md").read_text()
    for fig in (
        "pairs_links.png",
        "pairs_errors.png",
        "tradeoff.png",
        "fleet.png",
        "queue_delay.png",
    ):
        assert (out / fig).stat().st_size > 10_000 and f"]({fig})" in md


def test_the_trade_off_puts_sitl_per_axis_and_leaves_out_runs_that_did_not_dock() -> None:
    from etmav.tools.compare_tradeoff import exact_points, sitl_points

    runs = [
        _rec(PAIRS, "event", 2, True, plan_messages_per_s=12.0, max_tracking_error_m=0.02),
        _rec(PAIRS, "periodic_0.1", 2, True, plan_messages_per_s=120.0),
        _rec(PAIRS, "periodic_0.1", 2, False, plan_messages_per_s=120.0),
        _rec(FLEET, "event", 3, True),
    ]
    pts = sitl_points(runs)
    # 12 messages a second: 6 reports and 6 plans, over 3 axes and 2 vehicles
    assert pts["event"] == [(1.0, 0.01, 0.02)]
    assert pts["periodic_0.1"] == [(10.0, 0.01, 0.1)]  # the run that missed is not a point
    # the exact loop of 10 Hz periodic MPC re-plans 10 times a second on its axis
    exact = exact_points("periodic_0.1", 0.1, 5.0)
    assert exact and all(abs(p[0] - 10.0) < 0.5 for p in exact)
