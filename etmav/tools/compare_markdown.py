"""``report.md``: what a reader of ``etmav compare`` wants first, with the figures."""

from __future__ import annotations

import math
from typing import Any

from etmav.tools.compare_plan import FLEET


def markdown(doc: dict[str, Any], figures: list[str]) -> str:
    agg = doc["aggregate"]
    lines = [
        "# Event-triggered against periodic MPC",
        "",
        f"Scenario `{doc['scenario']}`, {doc['duration_s']:g} s per run; made by "
        f"`{doc['command']}` at commit {doc.get('commit', 'unknown')} on "
        f"{doc.get('date', 'an unknown date')}.",
        "Every plan-link message is counted on the wire (MAVLink 2 framing included) by the "
        "planner's process (`etmav planner`); the setpoint link by each daemon.",
        "",
    ]
    lines += _equal(agg.get("equal_accuracy"))
    lines += _versus(agg.get("event_vs_periodic"))
    lines += _pairs(agg["pairs"], doc)
    lines += _fleet(doc["runs"], agg["largest_fleet"], doc)
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{f}]({f})" for f in figures]
        lines.append("")
    lines += [
        "## Reading it",
        "",
        "- *plan link*: event reports (executor -> planner) and plans (planner -> executor), "
        "all vehicles, per second of scenario.",
        "- *final error*: the worst vehicle's distance to its target at the scenario's end.",
        "- *tracking error*: the largest distance between the flown position and the plan's.",
        "- *time to target*: from when the worst vehicle stays within the tolerance.",
        "- *docked*: exit code 0, no failsafe, within the tolerance at the end.",
        "- *periodic MPC*: the same planner, modes, setpoint path and prediction over the plan "
        "link's delay and the setpoints' commitment as the event-triggered executor. Its re-plans "
        "stay on a minimum-time arc until the arc's timer runs out or the state is where arcs end "
        "(x + δB inside M2); then the jump map G decides, as for the event-triggered controller. "
        "It samples on telemetry (50 Hz), so a faster period re-plans at 50 Hz. Each of its "
        "re-plans starts from the state measured then, tracking and estimation errors "
        "included, where an event-triggered plan is flown to its end unless the error reaches "
        "δ; in the exact closed loop (`etmav sweep`, exact states) the two are equally accurate "
        "in still air.",
        "- the fleet study's radio carries the plan links only; its queueing delay is the longest "
        "a message waited for the channel.",
        "",
    ]
    return "\n".join(lines)


def _equal(e: dict[str, Any] | None) -> list[str]:
    if e is None:
        return []
    out = ["## The saving at equal accuracy", "", f"Criterion: {e['criterion']}.", ""]
    ev, per = e["event"], e["periodic"]
    out.append(
        f"- event-triggered: {ev['plan_messages_per_s']:.1f} plan messages/s, worst final error "
        f"{100 * ev['max_final_position_error_m']:.2f} cm"
    )
    if per is None:
        return [*out, f"- **{e['verdict']}**", ""]
    return [
        *out,
        f"- matched by {per['key']} ({1.0 / per['period_s']:g} Hz): "
        f"{per['plan_messages_per_s']:.1f} plan messages/s, worst final error "
        f"{100 * per['max_final_position_error_m']:.2f} cm",
        f"- plan-link messages **{_times(e['plan_messages_ratio'])}** fewer, bytes "
        f"**{_times(e['plan_bytes_ratio'])}**, OCP solves **{_times(e['ocp_solves_ratio'])}**, "
        f"planner CPU seconds **{_times(e.get('planner_cpu_ratio'))}**",
        "",
    ]


def _times(r: float | None) -> str:
    return "n/a" if r is None else f"{r:.1f}x"


def _versus(v: dict[str, Any] | None) -> list[str]:
    if v is None:
        return []
    if "no_ratio" in v:
        head = "## Event-triggered against 50 Hz periodic MPC"
        return [head, "", f"- no ratio: {v['no_ratio']}", ""]
    return [
        "## Event-triggered against 50 Hz periodic MPC",
        "",
        f"- plan-link messages: **{v['messages_ratio']:.1f}x fewer** (target: at least 20x)",
        f"- plan-link bytes: **{v['bytes_ratio']:.1f}x fewer** (target: at least 20x)",
        f"- worst final error, event / periodic: **{v['final_error_ratio']:.2f}** "
        "(target: at most 2)",
        "",
    ]


def _pairs(pairs: dict[str, dict[str, Any]], doc: dict[str, Any]) -> list[str]:
    if not pairs:
        return []
    out = [
        f"## The scenario's vehicles, seeds {_seeds(pairs)}, channel {doc['pairs_channel']}",
        "",
        "| controller | plan msg/s | plan B/s | setpoint msg/s | OCP solves/s | final error "
        "mean / max (cm) | max tracking error (cm) | time to target (s) | all docked | failsafes |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    for key, p in pairs.items():
        out.append(
            f"| {key} | {p['plan_messages_per_s']:.1f} | {p['plan_bytes_per_s']:.0f} | "
            f"{p['setpoint_messages_per_s']:.1f} | {p['ocp_solves_per_s']:.1f} | "
            f"{_cm(p['mean_final_position_error_m'])} / {_cm(p['max_final_position_error_m'])} | "
            f"{_cm(p['max_tracking_error_m'])} | {_s(p['max_time_to_target_s'])} | "
            f"{'yes' if p['all_docked'] else 'no'} | {', '.join(p['failsafes']) or '-'} |"
        )
    return [*out, ""]


def _fleet(runs: list[dict[str, Any]], largest: dict[str, int], doc: dict[str, Any]) -> list[str]:
    fleet = [r for r in runs if r["study"] == FLEET]
    if not fleet:
        return []
    cap = doc["channel_config"]["capacity_bytes_s"]
    out = [
        f"## Fleets on one radio ({cap:g} B/s, {doc['channel_config']['policy']})",
        "",
        "Largest fleet docked within the tolerance: "
        + ", ".join(f"**{k}: {n}**" for k, n in largest.items()),
        "",
        "| controller | N | docked | plan B/s carried | max final error (cm) | max queue delay (s) "
        "| stale plans | failsafes |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in sorted(fleet, key=lambda r: (r["controller_key"], r["vehicles"])):
        out.append(
            f"| {r['controller_key']} | {r['vehicles']} | {r['docked']}/{r['vehicles']} | "
            f"{r['plan_bytes_per_s']:.0f} | {_cm(r['max_final_position_error_m'])} | "
            f"{r['max_queue_delay_s']:.3f} | {r['stale_plans']} | "
            f"{', '.join(r['failsafes']) or '-'} |"
        )
    return [*out, ""]


def _seeds(pairs: dict[str, dict[str, Any]]) -> str:
    seeds = sorted({s for p in pairs.values() for s in p["seeds"]})
    return ", ".join(str(s) for s in seeds)


def _cm(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{100 * x:.2f}"


def _s(x: float | None) -> str:
    return "never" if x is None or not math.isfinite(x) else f"{x:.2f}"
