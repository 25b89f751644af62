"""``etmav compare``'s numbers: one record per run from its ``summary.json`` and traces, the
report's aggregates (per controller over the seeds, the largest fleet each controller docks),
``report.json`` and ``report.md``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from etmav.core.files import write_text_atomic
from etmav.tools.compare_plan import FLEET, PAIRS, RunSpec

#: the event-triggered controller is judged against periodic MPC at this period (50 Hz)
BASELINE_PERIOD_S = 0.02


def run_record(
    spec: RunSpec, summary: dict[str, Any], run_dir: Path, tol_m: float
) -> dict[str, Any]:
    """One run's line in ``report.json``."""
    vehicles = summary["vehicles"]
    duration = float(summary["duration_s"])
    finals = [_num(v["final_position_error_m"]) for v in vehicles]
    tracks = [
        _trace_figures(run_dir / f"{v['name']}_trace.csv", v["target_ned"], tol_m) for v in vehicles
    ]
    links = summary["links"]
    planner_sides = [v["links"]["plan_planner_side"] or {} for v in vehicles]
    docked = [
        v["exit_code"] == 0 and not v["failsafes"] and _num(v["final_position_error_m"]) < tol_m
        for v in vehicles
    ]
    return {
        "name": spec.name,
        "study": spec.study,
        "controller": spec.controller.trigger,
        "controller_key": spec.controller.key,
        "controller_label": spec.controller.label,
        "period_s": spec.controller.period_s,
        "seed": spec.seed,
        "vehicles": len(vehicles),
        "channel": spec.channel,
        "duration_s": duration,
        "links": {
            k: {f: int(links[k][f]) for f in ("messages", "bytes")} for k in ("plan", "setpoint")
        },
        "plan_messages_per_s": links["plan"]["messages"] / duration,
        "plan_bytes_per_s": links["plan"]["bytes"] / duration,
        # the setpoint stream in the scenario (the trace has a row per setpoint), not in the
        # take-off and launch before it
        "setpoint_messages_per_s": sum(t[2] for t in tracks) / duration,
        "setpoint_bytes_per_s": sum(t[2] for t in tracks) / duration * _per_message(links),
        "max_final_position_error_m": max(finals, default=math.inf),
        "max_final_speed_m_s": max(
            (_num(v["final_speed_m_s"]) for v in vehicles), default=math.inf
        ),
        "max_tracking_error_m": max((t[0] for t in tracks), default=math.inf),
        "time_to_target_s": max((t[1] for t in tracks), default=math.inf),
        "ocp_solves": sum(int(p.get("plans_sent", 0)) for p in planner_sides),
        "planner_cpu_s": summary.get("planner_cpu_s"),
        "all_docked": all(docked),
        "docked": sum(docked),
        "failsafes": sorted({f["kind"] for v in vehicles for f in v["failsafes"]}),
        "exit_codes": [v["exit_code"] for v in vehicles],
        "max_queue_delay_s": float(summary["max_queue_delay_s"]),
        "lost_or_dropped": sum(
            int(p.get("lost", 0)) + int(p.get("dropped", 0)) for p in planner_sides
        ),
        "stale_plans": sum(
            int(v["details"].get("plan_link", {}).get("stale_plans", 0)) for v in vehicles
        ),
        "planner_silent": sum(len(v["details"].get("planner_silent", [])) for v in vehicles),
        "wall_s": summary.get("wall_s"),
    }


def _num(x: Any) -> float:
    """A figure that may be missing (a daemon that died) or NaN: infinity, the worst."""
    return math.inf if x is None or not math.isfinite(float(x)) else float(x)


def _per_message(links: dict[str, Any]) -> float:
    sp = links["setpoint"]
    return float(sp["bytes"]) / sp["messages"] if sp["messages"] else 0.0


def _trace_figures(trace: Path, target: list[float], tol_m: float) -> tuple[float, float, int]:
    """(max |p - p_ref| over the scenario, the time from which |p - target| stays < tol_m, the
    setpoints sent in the scenario)."""
    if not trace.exists():
        return math.inf, math.inf, 0
    with open(trace) as f:
        columns = f.readline().strip().split(",")
    data = np.loadtxt(trace, delimiter=",", skiprows=1, ndmin=2)
    if data.size == 0:
        return math.inf, math.inf, 0
    sent = int(np.count_nonzero(data[:, 0] >= 0.0))
    modes = data[:, [columns.index(f"mode_{a}") for a in "ned"]]
    data = data[(data[:, 0] >= 0.0) & np.all(modes > 0, axis=1)]  # on plans (not hovering)
    if len(data) == 0:
        return math.inf, math.inf, sent
    t, pos, ref = data[:, 0], data[:, 1:4], data[:, 10:13]
    tracking = float(np.max(np.linalg.norm(pos - ref, axis=1)))
    outside = np.nonzero(np.linalg.norm(pos - np.asarray(target), axis=1) >= tol_m)[0]
    if len(outside) == 0:
        reached = float(t[0])
    elif outside[-1] == len(t) - 1:
        reached = math.inf  # not there at the end
    else:
        reached = float(t[outside[-1] + 1])
    return tracking, reached, sent


def aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per controller over the pair study's seeds; the fleet study's largest fleet."""
    pairs: dict[str, dict[str, Any]] = {}
    for key in dict.fromkeys(r["controller_key"] for r in runs if r["study"] == PAIRS):
        rs = [r for r in runs if r["study"] == PAIRS and r["controller_key"] == key]
        pairs[key] = {
            "seeds": [r["seed"] for r in rs],
            "plan_messages_per_s": _mean(r["plan_messages_per_s"] for r in rs),
            "plan_bytes_per_s": _mean(r["plan_bytes_per_s"] for r in rs),
            "setpoint_messages_per_s": _mean(r["setpoint_messages_per_s"] for r in rs),
            "mean_final_position_error_m": _mean(r["max_final_position_error_m"] for r in rs),
            "max_final_position_error_m": max(r["max_final_position_error_m"] for r in rs),
            "max_tracking_error_m": max(r["max_tracking_error_m"] for r in rs),
            "max_time_to_target_s": max(r["time_to_target_s"] for r in rs),
            "ocp_solves_per_s": _mean(r["ocp_solves"] / r["duration_s"] for r in rs),
            "planner_cpu_s_per_s": _per_s(rs, "planner_cpu_s"),
            "all_docked": all(r["all_docked"] for r in rs),
            "failsafes": sorted({f for r in rs for f in r["failsafes"]}),
            "period_s": rs[0].get("period_s"),
        }
    out: dict[str, Any] = {"pairs": pairs, "largest_fleet": largest_fleet(runs)}
    out["event_vs_periodic"] = _versus(pairs)
    out["equal_accuracy"] = equal_accuracy(pairs)
    return out


#: how the periodic rate the saving is measured against is chosen
EQUAL_ACCURACY = (
    "the periodic rate with the fewest plan-link messages a second that docked every vehicle on "
    "every seed with a worst final error and a worst time to target no larger than the "
    "event-triggered controller's"
)
_FIGURES = (
    "plan_messages_per_s",
    "plan_bytes_per_s",
    "ocp_solves_per_s",
    "planner_cpu_s_per_s",
    "max_final_position_error_m",
    "max_time_to_target_s",
)


def _per_s(rs: list[dict[str, Any]], field: str) -> float | None:
    """The mean of ``field`` a second of flight, None if a run does not say it (an older
    report, a planner in the daemon's process)."""
    values = [r.get(field) for r in rs]
    known = [float(v) for v in values if v is not None]
    if len(known) < len(values):
        return None
    return _mean(v / r["duration_s"] for v, r in zip(known, rs, strict=True))


def equal_accuracy(pairs: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The saving at equal accuracy (:data:`EQUAL_ACCURACY`): the ratios of plan-link messages,
    bytes and OCP solves against the matched periodic rate; no ratio (``verdict`` says why)
    where the event-triggered controller failed to dock or no periodic rate flown matched."""
    ev = pairs.get("event")
    if ev is None:
        return None
    doc: dict[str, Any] = {
        "criterion": EQUAL_ACCURACY,
        "event": {k: ev[k] for k in _FIGURES},
        "periodic": None,
        "plan_messages_ratio": None,
        "plan_bytes_ratio": None,
        "ocp_solves_ratio": None,
        "planner_cpu_ratio": None,
    }
    if not ev["all_docked"]:
        doc["verdict"] = "the event-triggered controller did not dock every vehicle: no ratio"
        return doc
    matched = [
        (k, p)
        for k, p in pairs.items()
        if k != "event"
        and p["all_docked"]
        and p["max_final_position_error_m"] <= ev["max_final_position_error_m"]
        and p["max_time_to_target_s"] <= ev["max_time_to_target_s"]
    ]
    if not matched:
        flown = ", ".join(k for k in pairs if k != "event") or "none"
        doc["verdict"] = f"no periodic rate flown ({flown}) was as accurate: no ratio"
        return doc
    key, p = min(matched, key=lambda kp: kp[1]["plan_messages_per_s"])
    doc["periodic"] = {"key": key, "period_s": p["period_s"], **{k: p[k] for k in _FIGURES}}
    for name, field in (
        ("plan_messages_ratio", "plan_messages_per_s"),
        ("plan_bytes_ratio", "plan_bytes_per_s"),
        ("ocp_solves_ratio", "ocp_solves_per_s"),
        ("planner_cpu_ratio", "planner_cpu_s_per_s"),
    ):
        doc[name] = p[field] / ev[field] if p[field] is not None and ev[field] else None
    doc["verdict"] = f"matched by {key}"
    return doc


def largest_fleet(runs: list[dict[str, Any]]) -> dict[str, int]:
    """Per controller: the largest N such that every fleet of N or fewer tried docked."""
    out: dict[str, int] = {}
    for key in dict.fromkeys(r["controller_key"] for r in runs if r["study"] == FLEET):
        rs = sorted(
            (r for r in runs if r["study"] == FLEET and r["controller_key"] == key),
            key=lambda r: r["vehicles"],
        )
        best = 0
        for r in rs:
            if not r["all_docked"]:
                break
            best = r["vehicles"]
        out[key] = best
    return out


def _versus(pairs: dict[str, dict[str, Any]]) -> dict[str, Any] | None:
    """The event-triggered plan link against 50 Hz periodic MPC: how many times fewer messages
    and bytes, and the final errors' ratio (event / periodic, per seed's worst vehicle)."""
    base = pairs.get(f"periodic_{BASELINE_PERIOD_S:g}")
    ev = pairs.get("event")
    if base is None or ev is None:
        return None
    failed = [name for name, p in (("event", ev), ("the baseline", base)) if not p["all_docked"]]
    if failed:  # a ratio against a run that did not dock measures nothing
        return {
            "baseline": f"periodic_{BASELINE_PERIOD_S:g}",
            "no_ratio": f"{' and '.join(failed)} did not dock every vehicle on every seed",
        }
    return {
        "baseline": f"periodic_{BASELINE_PERIOD_S:g}",
        "messages_ratio": base["plan_messages_per_s"] / ev["plan_messages_per_s"],
        "bytes_ratio": base["plan_bytes_per_s"] / ev["plan_bytes_per_s"],
        "final_error_ratio": ev["max_final_position_error_m"] / base["max_final_position_error_m"],
    }


def _mean(xs: Any) -> float:
    v = [float(x) for x in xs]
    return sum(v) / len(v) if v else math.nan


def write_json(path: Path, doc: dict[str, Any]) -> None:
    write_text_atomic(path, json.dumps(_finite(doc), indent=1) + "\n")


def _finite(x: Any) -> Any:
    """JSON has no infinity: a figure never reached is null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return x
