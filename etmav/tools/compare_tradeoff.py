"""``etmav compare``'s trade-off figure, ``tradeoff.png``: what each controller sends against how
accurate it is, in SITL (the runs of the pair study) and in the exact closed loop (10) of the
same controllers (the sweep's runner: the triple integrator, exact flow, under the paper's
input disturbance ρ = 0.1: at ρ = 0 the exact loop is exact, nothing to trade), on the same
axes.

The common currency is events per second per axis: a plan-link message is a report or a plan,
so SITL's plan messages a second are divided by 2 x 3 axes x the vehicles; the exact loop has
one axis and counts its events. Errors are metres in both: SITL's worst vehicle's final distance
to its target and its largest distance from the plan; the exact loop's |x1(T)| and its largest
|x - x*|. The paper's setting (the event trigger, δ = 0.05, τ̄ = 1 s) is marked.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import astuple
from pathlib import Path
from typing import Any

from etmav.tools.compare_plan import PAIRS
from etmav.tools.sweep_points import run_closed_loop
from etmav.tools.sweep_space import RunSettings, SweepPoint

#: the exact loop's initial states: the sweep's seeds (x(0) uniform in [-1, 1]^3)
EXACT_SEEDS = tuple(range(10))
#: the paper's setting, which the docking config also flies
PAPER_DELTA, PAPER_TAU_BAR = 0.05, 1.0
#: the exact loop's input disturbance (the middle one of the paper's figure 1)
EXACT_RHO = 0.1
_cache: dict[tuple[str, float | None, float], list[tuple[float, float, float]]] = {}


def exact_points(
    key: str, period_s: float | None, horizon_s: float
) -> list[tuple[float, float, float]]:
    """(events/s, |x1(T)|, max |x - x*|) of the exact closed loop per seed, for the controller
    ``key`` (event: the paper's δ and τ̄; else periodic at ``period_s``); computed once."""
    memo = (key, period_s, horizon_s)
    if memo not in _cache:
        run = RunSettings(horizon_s=horizon_s)
        trigger = "event" if period_s is None else f"periodic:{period_s:g}"
        event = period_s is None
        rows = []
        for seed in EXACT_SEEDS:
            p = SweepPoint(
                trigger,
                PAPER_DELTA if event else None,
                PAPER_TAU_BAR if event else None,
                0.1,
                0.5,
                1.0,
                EXACT_RHO,
                seed,
                *astuple(run),
            )
            o = run_closed_loop(p).outcome
            if o.status == "horizon" and o.final_position_error is not None:
                rows.append((o.messages_per_s, o.final_position_error, o.max_tracking_error or 0.0))
        _cache[memo] = rows
    return _cache[memo]


def sitl_points(runs: Sequence[dict[str, Any]]) -> dict[str, list[tuple[float, float, float]]]:
    """Per controller key: (events/s per axis, worst final error, max tracking error) per run of
    the pair study that docked (a run that did not dock is not a point of the trade-off)."""
    out: dict[str, list[tuple[float, float, float]]] = {}
    for r in runs:
        if r["study"] != PAIRS or not r["all_docked"]:
            continue
        per_axis = r["plan_messages_per_s"] / (2 * 3 * r["vehicles"])
        row = (per_axis, r["max_final_position_error_m"], r["max_tracking_error_m"])
        out.setdefault(r["controller_key"], []).append(row)
    return out


def plot_tradeoff(doc: dict[str, Any], out: Path, floor_m: float = 1e-7) -> str | None:
    """Draw ``tradeoff.png`` from the report ``doc``; None without a docked pair run."""
    import matplotlib.pyplot as plt

    pairs = [r for r in doc["runs"] if r["study"] == PAIRS]
    sitl = sitl_points(pairs)
    if not sitl:
        return None
    labels = {r["controller_key"]: r["controller_label"] for r in pairs}
    periods = {r["controller_key"]: r["period_s"] for r in pairs}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, key in enumerate(labels):
        exact = exact_points(key, periods[key], float(doc["duration_s"]))
        pts = sitl.get(key, [])
        for ax, k in zip(axes, (1, 2), strict=True):
            _draw(ax, k, key, labels[key], pts, exact, colors[i % len(colors)], floor_m)
    tol = float(doc["tolerance_m"])
    for ax, what in zip(
        axes, ("worst final position error (m)", "largest |p - p*| (m)"), strict=True
    ):
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("events per second per axis")
        ax.set_ylabel(what)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].axhline(tol, color="red", ls="--", lw=1, label=f"tolerance {tol * 100:g} cm")
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, fontsize=7, loc="lower center", ncol=5, frameon=False)
    fig.suptitle(
        "messages against accuracy: SITL in still air (filled, one point per seed that docked) "
        f"and the exact closed loop (hollow, seeds 0..{len(EXACT_SEEDS) - 1}, ρ = {EXACT_RHO:g})",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    name = "tradeoff.png"
    fig.savefig(out / name, dpi=110)
    plt.close(fig)
    return name


def _draw(
    ax: Any,
    k: int,
    key: str,
    label: str,
    pts: list[tuple[float, float, float]],
    exact: list[tuple[float, float, float]],
    color: str,
    floor_m: float,
) -> None:
    """One controller's points on one panel (``k``: 1 final error, 2 tracking error)."""
    ax.scatter(
        [p[0] for p in pts],
        [max(p[k], floor_m) for p in pts],
        color=color,
        marker="o",
        label=f"{label}, SITL",
    )
    ax.scatter(
        [p[0] for p in exact],
        [max(p[k], floor_m) for p in exact],
        facecolors="none",
        edgecolors=color,
        marker="s",
        label=f"{label}, exact loop",
    )
    if key == "event" and pts:
        ax.annotate(
            f"the paper's setting\n(δ = {PAPER_DELTA:g}, τ̄ = {PAPER_TAU_BAR:g} s)",
            (pts[0][0], max(pts[0][k], floor_m)),
            textcoords="offset points",
            xytext=(30, 25),
            fontsize=8,
            arrowprops={"arrowstyle": "->", "lw": 0.8},
        )
