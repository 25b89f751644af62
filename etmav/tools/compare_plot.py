"""``etmav compare``'s figures (matplotlib, written as PNG into the report's directory):

- ``pairs_links.png``: plan-link messages and bytes per second per controller (log scale), each
  seed a point, the setpoint stream as a reference line;
- ``pairs_errors.png``: the worst vehicle's final position error per controller and seed, with
  the tolerance;
- ``fleet.png``: against the fleet size N on one radio, the worst final error (with the
  tolerance), the longest queueing delay, and the plan-link bytes carried (with the radio's
  capacity);
- ``tradeoff.png``: events per second per axis against the final and the tracking error, SITL
  and the exact closed loop on the same axes (:mod:`etmav.tools.compare_tradeoff`);
- ``queue_delay.png``: every plan-link message's wait for the radio over the flight, in the
  largest fleet each controller flew (a queue that grows is a radio that is too slow).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from etmav.tools.compare_plan import FLEET, PAIRS
from etmav.tools.compare_tradeoff import plot_tradeoff

#: errors below this (zero up to rounding) are drawn at it on log scales, missing ones (a
#: daemon that died) at CEILING_M
FLOOR_M = 1e-5
CEILING_M = 10.0
_MARKERS = "osD^v<>ph"


def plot_report(doc: dict[str, Any], out: Path) -> list[str]:
    """Draw every figure the runs allow; their file names."""
    import matplotlib

    matplotlib.use("Agg")
    names = []
    pairs = [r for r in doc["runs"] if r["study"] == PAIRS]
    fleet = [r for r in doc["runs"] if r["study"] == FLEET]
    if pairs:
        names += [_pairs_links(pairs, out), _pairs_errors(pairs, doc["tolerance_m"], out)]
        tradeoff = plot_tradeoff(doc, out)
        names += [tradeoff] if tradeoff else []
    if fleet:
        names += [_fleet(fleet, doc, out), _queue_delay(fleet, out)]
    return names


def _clip(x: float | None) -> float:
    if x is None or not math.isfinite(x):
        return CEILING_M
    return min(max(x, FLOOR_M), CEILING_M)


def _keys(runs: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(r["controller_key"] for r in runs))


def _labels(runs: list[dict[str, Any]]) -> dict[str, str]:
    return {r["controller_key"]: r["controller_label"] for r in runs}


def _pairs_links(runs: list[dict[str, Any]], out: Path) -> str:
    import matplotlib.pyplot as plt

    keys, labels = _keys(runs), _labels(runs)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    panels = (
        ("plan_messages_per_s", "setpoint_messages_per_s", "messages / s"),
        ("plan_bytes_per_s", "setpoint_bytes_per_s", "bytes / s (MAVLink 2 frames)"),
    )
    for ax, (field, ref, ylabel) in zip(axes, panels, strict=True):
        for i, key in enumerate(keys):
            ys = [r[field] for r in runs if r["controller_key"] == key]
            ax.scatter(
                [i] * len(ys), ys, marker=_MARKERS[i % len(_MARKERS)], s=30, label=labels[key]
            )
        sp = [r[ref] for r in runs]
        ax.axhline(sum(sp) / len(sp), color="grey", ls="--", lw=1, label="setpoint stream")
        ax.set_yscale("log")
        ax.set_xticks(range(len(keys)), [labels[k] for k in keys], rotation=15)
        ax.set_xlim(-0.5, len(keys) - 0.5)
        ax.set_xlabel("controller")
        ax.set_ylabel(ylabel)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_title("plan link traffic, all vehicles (one point per seed)")
    axes[1].set_title("plan link bytes, all vehicles")
    axes[1].legend(fontsize=8)
    name = "pairs_links.png"
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    return name


def _pairs_errors(runs: list[dict[str, Any]], tol_m: float, out: Path) -> str:
    import matplotlib.pyplot as plt

    keys, labels = _keys(runs), _labels(runs)
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    for i, key in enumerate(keys):
        rs = [r for r in runs if r["controller_key"] == key]
        ys = [100 * _clip(r["max_final_position_error_m"]) for r in rs]
        ax.scatter([i] * len(ys), ys, marker=_MARKERS[i % len(_MARKERS)], s=30, label=labels[key])
    ax.axhline(100 * tol_m, color="red", ls="--", lw=1, label=f"tolerance {100 * tol_m:g} cm")
    ax.set_yscale("log")
    ax.set_xticks(range(len(keys)), [labels[k] for k in keys], rotation=15)
    ax.set_xlim(-0.5, len(keys) - 0.5)
    ax.set_xlabel("controller")
    ax.set_ylabel("final position error, worst vehicle [cm]")
    ax.set_title("final position error at the scenario's end (one point per seed)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    name = "pairs_errors.png"
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    return name


def _fleet(runs: list[dict[str, Any]], doc: dict[str, Any], out: Path) -> str:
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
    tol, cap = doc["tolerance_m"], doc["channel_config"]["capacity_bytes_s"]
    labels = _labels(runs)
    for i, key in enumerate(_keys(runs)):
        rs = sorted((r for r in runs if r["controller_key"] == key), key=lambda r: r["vehicles"])
        n = [r["vehicles"] for r in rs]
        m, lab = _MARKERS[i % len(_MARKERS)], labels[key]
        err = [100 * _clip(r["max_final_position_error_m"]) for r in rs]
        axes[0].plot(n, err, marker=m, label=lab)
        axes[1].plot(n, [max(r["max_queue_delay_s"], 1e-4) for r in rs], marker=m, label=lab)
        axes[2].plot(n, [r["plan_bytes_per_s"] for r in rs], marker=m, label=lab)
    axes[0].axhline(100 * tol, color="red", ls="--", lw=1, label=f"tolerance {100 * tol:g} cm")
    axes[2].axhline(cap, color="red", ls="--", lw=1, label=f"radio capacity {cap:g} B/s")
    titles = (
        ("worst final position error [cm]", "docking against fleet size"),
        ("longest queueing delay [s]", "waiting for the radio"),
        ("plan link bytes / s carried", "load on the radio"),
    )
    for ax, (ylabel, title) in zip(axes, titles, strict=True):
        ax.set_yscale("log")
        ax.set_xlabel("vehicles N on one radio")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    name = "fleet.png"
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    return name


def _queue_delay(runs: list[dict[str, Any]], out: Path) -> str:
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(8, 4.2), constrained_layout=True)
    labels = _labels(runs)
    for i, key in enumerate(_keys(runs)):
        r = max((r for r in runs if r["controller_key"] == key), key=lambda r: r["vehicles"])
        path = out / "runs" / r["name"] / "messages.csv"
        if not path.exists():
            continue
        cols = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
        cols = np.atleast_1d(cols)
        waited = cols["queue_delay_s"].astype(float)
        t = cols["enqueued_s"].astype(float)
        ok = np.isfinite(waited)
        if not ok.any():
            continue
        t0 = float(np.min(t[ok]))
        ax.plot(
            t[ok] - t0,
            np.maximum(waited[ok], 1e-4),
            _MARKERS[i % len(_MARKERS)],
            ms=2.5,
            alpha=0.6,
            label=f"{labels[key]}, N = {r['vehicles']}",
        )
    ax.set_yscale("log")
    ax.set_xlabel("time since the first plan-link message [s]")
    ax.set_ylabel("wait for the radio [s] (none: drawn at 0.1 ms)")
    ax.set_title("queueing delay of each plan-link message, largest fleet flown")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, markerscale=3)
    name = "queue_delay.png"
    fig.savefig(out / name, dpi=120)
    plt.close(fig)
    return name
