"""Figures of an `etmav sitl` run (matplotlib, headless): 3-D trajectories with the modules drawn
at intervals (the paper's figure 2) and a top view beside them, thrust over time, per-axis error
with event markers.

Input: the daemons' ``NAME_trace.csv`` and ``NAME.json`` in the run directory.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from etmav.vehicle.estimation import AXES

MODULE_SIDE_M = 0.1
COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def read_trace(path: str | Path) -> dict[str, np.ndarray]:
    """A trace's columns; a row cut short (the disk filled up mid-row, the daemon was killed
    mid-write) ends the trace there."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, data = (rows[0], rows[1:]) if rows else ([], [])
    values: list[list[float]] = []
    for r in data:
        try:
            if len(r) != len(header):
                break
            values.append([float(x) for x in r])
        except ValueError:
            break
    arr = np.array(values) if values else np.zeros((0, len(header)))
    return {name: arr[:, i] for i, name in enumerate(header)}


def _module_outline(center_neu: np.ndarray, side: float) -> np.ndarray:
    """A square module of the given side, level, around its centre (n, e, up)."""
    h = side / 2
    corners = np.array([[h, h], [h, -h], [-h, -h], [-h, h], [h, h]])
    return np.column_stack(
        [center_neu[0] + corners[:, 0], center_neu[1] + corners[:, 1], np.full(5, center_neu[2])]
    )


Traces = dict[str, dict[str, np.ndarray]]


def plot_run(
    run_dir: str | Path,
    vehicles: Sequence[dict[str, Any]],
    out_dir: str | Path | None = None,
    module_every_s: float = 1.0,
) -> list[Path]:
    """Write trajectories_3d.png, thrust.png and errors.png; return their paths (none when no
    vehicle's trace holds a row of the scenario)."""
    import matplotlib  # the plot extra: only when figures are asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    out = Path(out_dir) if out_dir is not None else run_dir
    out.mkdir(parents=True, exist_ok=True)
    traces: Traces = {}
    for v in vehicles:
        p = run_dir / f"{v['name']}_trace.csv"
        if p.exists():
            full = read_trace(p)
            keep = full["t_s"] >= 0  # the scenario only (launch/take-off rows: negative times)
            traces[v["name"]] = {k: a[keep] for k, a in full.items()}
    if not any(tr["t_s"].size for tr in traces.values()):
        return []  # no scenario flown (stopped before, or none of its trace written)
    figures = {
        "trajectories_3d.png": _trajectories(plt, vehicles, traces, module_every_s),
        "thrust.png": _thrust(plt, vehicles, traces),
        "errors.png": _errors(plt, vehicles, traces),
    }
    for name, fig in figures.items():
        fig.savefig(out / name, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return [out / name for name in figures]


def _trajectories(
    plt: Any, vehicles: Sequence[dict[str, Any]], traces: Traces, module_every_s: float
) -> Any:
    """3-D trajectories (north, east, up), the modules drawn every ``module_every_s``, and a
    top view beside them (east to the right, north up) where no module hides a target."""
    fig = plt.figure(figsize=(14.0, 6.0))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)
    for k, v in enumerate(vehicles):
        c = COLOURS[k % len(COLOURS)]
        tr = traces.get(v["name"])
        if tr is not None and tr["t_s"].size:
            _flown(ax, top, tr, c, v["name"], module_every_s)
        tgt = v["target_ned"]
        # drawn last and larger than a module, edged in black: on top of the squares around it
        style = {"color": c, "marker": "X", "s": 110, "edgecolors": "black", "linewidths": 0.8}
        ax.scatter([tgt[0]], [tgt[1]], [-tgt[2]], depthshade=False, **style)
        top.scatter([tgt[1]], [tgt[0]], zorder=5, **style)
        side = -1 if k % 2 == 0 else 1  # neighbours' labels on either side of their marks
        top.annotate(
            f"{v['name']}'s target",
            (tgt[1], tgt[0]),
            textcoords="offset points",
            xytext=(10 * side, 10 * side),
            ha="right" if side < 0 else "left",
            fontsize=8,
            color=c,
        )
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("up [m]")
    # one scale on all three axes, so that the modules and the tilt look as they are
    lims = np.array([ax.get_xlim3d(), ax.get_ylim3d(), ax.get_zlim3d()])
    spans = np.maximum(lims[:, 1] - lims[:, 0], 0.3)
    ax.set_box_aspect(tuple(spans / spans.max()))
    ax.set_title(f"trajectories, modules (0.1 m) every {module_every_s:.1f} s")
    ax.legend(loc="upper left")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("east [m]")
    top.set_ylabel("north [m]")
    top.grid(True, alpha=0.3)
    top.set_title("from above: starts o, targets X")
    fig.suptitle("docking")
    fig.subplots_adjust(wspace=0.4)
    return fig


def _flown(
    ax: Any, top: Any, tr: dict[str, np.ndarray], c: str, name: str, module_every_s: float
) -> None:
    """One vehicle's path in both views, its modules every ``module_every_s`` and its start."""
    n, e, up = tr["pos_n_m"], tr["pos_e_m"], -tr["pos_d_m"]
    ax.plot(n, e, up, color=c, lw=1.2, label=name)
    top.plot(e, n, color=c, lw=1.2, label=name)
    t = tr["t_s"]
    marks = np.searchsorted(t, np.arange(0.0, t[-1] + 1e-9, module_every_s))
    for j in np.unique(np.clip(marks, 0, t.size - 1)):
        sq = _module_outline(np.array([n[j], e[j], up[j]]), MODULE_SIDE_M)
        ax.plot(sq[:, 0], sq[:, 1], sq[:, 2], color=c, lw=1.0)
        top.plot(sq[:, 1], sq[:, 0], color=c, lw=0.8, alpha=0.6)
    ax.scatter([n[0]], [e[0]], [up[0]], color=c, marker="o", s=20)
    top.scatter([e[0]], [n[0]], color=c, marker="o", s=20)


def _thrust(plt: Any, vehicles: Sequence[dict[str, Any]], traces: Traces) -> Any:
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for k, v in enumerate(vehicles):
        tr = traces.get(v["name"])
        if tr is None:
            continue
        c = COLOURS[k % len(COLOURS)]
        a1.plot(tr["t_s"], tr["thrust_norm"], color=c, lw=1.0, label=v["name"])
        a2.plot(tr["t_s"], tr["tilt_deg"], color=c, lw=1.0, label=v["name"])
    a1.set_ylabel("thrust setpoint (normalised)")
    a2.set_ylabel("tilt [deg]")
    a2.set_xlabel("t [s]")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.grid(alpha=0.3)
    a1.set_title("collective thrust sent (SET_ATTITUDE_TARGET) and measured tilt")
    return fig


def _errors(plt: Any, vehicles: Sequence[dict[str, Any]], traces: Traces) -> Any:
    """Per-axis position error with the events marked."""
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for k, v in enumerate(vehicles):
        tr = traces.get(v["name"])
        if tr is None or not tr["t_s"].size:  # no trace, or none of the scenario written
            continue
        c = COLOURS[k % len(COLOURS)]
        for i, a in enumerate(AXES):
            err = tr[f"pos_{a}_m"] - v["target_ned"][i]
            axes[i].plot(tr["t_s"], err, color=c, lw=1.0, label=v["name"] if i == 0 else None)
            for e in (e for e in v.get("events", []) if e["axis"] == a):
                j = min(int(np.searchsorted(tr["t_s"], e["t"])), tr["t_s"].size - 1)
                delta = e["reason"] == "delta"
                axes[i].plot(
                    [e["t"]],
                    [err[j]],
                    marker="*" if delta else "o",
                    color=c,
                    ms=7 if delta else 4,
                    mfc=c if delta else "none",
                )
    for i, a in enumerate(AXES):
        axes[i].set_ylabel(f"{a} error [m]")
        axes[i].grid(alpha=0.3)
        axes[i].axhline(0.0, color="k", lw=0.5)
    axes[-1].set_xlabel("t [s]")
    axes[0].legend()
    axes[0].set_title("position error per axis; events: o timer, * send-on-delta")
    return fig


def tilt_deg_max(tr: dict[str, np.ndarray]) -> float:
    return float(np.max(tr["tilt_deg"])) if tr["tilt_deg"].size else math.nan
