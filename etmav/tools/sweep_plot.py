"""The trade-off figure of a sweep: messages per second against tracking error, per trigger kind.

Columns: the maximum and the final tracking error |x − x*(τ)| and the final distance to the
target |x(T)| (SITL rows: the final position error and speed of the worst vehicle), each against
messages per second (log scales). Rows: one per disturbance amplitude ρ (all ρ in one row when
the sweep has more than ``MAX_RHO_ROWS``). In each panel: the points of every trigger kind (small
markers), their medians (large markers; for the event trigger one per δ, joined into a curve),
the periodic kinds' medians joined by a dashed line, and a black star at the median of the points
with the paper's parameters (its section V). Errors below ``FLOOR`` (zero up to rounding, e.g.
without disturbance) are drawn at the floor.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from etmav.tools.sweep_points import SweepRow
from etmav.tools.sweep_space import TRIGGER_EVENT, period_of

FLOOR = 1e-9
MAX_RHO_ROWS = 4
#: the paper's section V: δ, τ̄, ε̄, ε, max jerk
PAPER = {"delta": 0.05, "tau_bar": 1.0, "eps_bar": 0.1, "eps": 0.05, "max_jerk": 1.0}
_CLOSED_LOOP_PANELS = (
    ("max_tracking_error", r"max tracking error $\max_t\,|x - x^\star(\tau)|$"),
    ("final_tracking_error", r"final tracking error $|x - x^\star(\tau)|$ at $T$"),
    ("final_state_norm", r"final distance to the target $|x(T)|$"),
)
_SITL_PANELS = (
    ("final_position_error", "final position error [m] (worst vehicle)"),
    ("final_speed", "final speed [m/s] (worst vehicle)"),
)
_MARKERS = "osD^v<>ph"


def is_paper(row: SweepRow) -> bool:
    """Event trigger with δ, τ̄, ε̄, ε and max jerk of the paper's section V."""
    p = row.point
    values = {"delta": p.delta, "tau_bar": p.tau_bar, "eps_bar": p.eps_bar, "eps": p.eps}
    values["max_jerk"] = p.max_jerk
    return p.trigger == TRIGGER_EVENT and all(
        v is not None and abs(v - PAPER[k]) <= 1e-12 for k, v in values.items()
    )


def _kind_order(kind: str) -> tuple[int, float]:
    period = period_of(kind)
    return (0, 0.0) if period is None else (1, -period)


def _label(kind: str) -> str:
    period = period_of(kind)
    return "event-triggered" if period is None else f"periodic MPC every {period:g} s"


def _col(rows: Sequence[SweepRow], column: str) -> np.ndarray:
    return np.array([getattr(r.outcome, column) for r in rows], dtype=float)


def _medians(rows: Sequence[SweepRow], column: str) -> tuple[np.ndarray, np.ndarray]:
    """(messages per second, error) medians per δ, ordered by messages per second."""
    groups: dict[float | None, list[SweepRow]] = {}
    for r in rows:
        groups.setdefault(r.point.delta, []).append(r)
    pts = sorted(
        (float(np.median(_col(g, "messages_per_s"))), float(np.median(_col(g, column))))
        for g in groups.values()
    )
    return np.array([p[0] for p in pts]), np.maximum(np.array([p[1] for p in pts]), FLOOR)


def plot_tradeoff(rows: Sequence[SweepRow], path: Path, *, subtitle: str = "") -> None:
    """Write the figure of the rows to ``path`` (PNG). Rows without a measurement are left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    closed = any(r.outcome.max_tracking_error is not None for r in rows)
    panels = _CLOSED_LOOP_PANELS if closed else _SITL_PANELS
    rows = [r for r in rows if getattr(r.outcome, panels[0][0]) is not None]
    rhos = sorted({r.point.rho for r in rows})
    groups = [[r for r in rows if r.point.rho == rho] for rho in rhos]
    titles = [f"ρ = {rho:g}" for rho in rhos]
    if len(rhos) > MAX_RHO_ROWS or not rhos:
        groups, titles = [rows], ["all ρ"]
    fig, axes = plt.subplots(
        len(groups),
        len(panels),
        figsize=(5.3 * len(panels), 3.6 * len(groups) + 1.6),
        sharex=True,
        squeeze=False,
    )
    kinds = sorted({r.point.trigger for r in rows}, key=_kind_order)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = {
        kind: {"color": colours[k % len(colours)], "marker": _MARKERS[k % len(_MARKERS)]}
        for k, kind in enumerate(kinds)
    }
    for row_axes, group, title in zip(axes, groups, titles, strict=True):
        for ax, (column, ylabel) in zip(row_axes, panels, strict=True):
            _panel(ax, group, column, styles)
            ax.set_title(f"{title}: {ylabel}", fontsize=9)
            ax.set_ylabel(ylabel if closed else ylabel.split(" (")[0], fontsize=8)
    per = "one per event: a re-plan" + ("" if closed else "; all vehicles and axes")
    for ax in axes[-1]:
        ax.set_xlabel(f"messages per second [1/s] ({per})")
    _legend(fig, styles, any(is_paper(r) for r in rows))
    units = "x = (position, velocity, acceleration): m, m/s, m/s² on a vehicle axis"
    fig.suptitle(
        "Communication against tracking: event-triggered vs periodic MPC"
        f" ({'triple integrator, exact closed loop' if closed else 'SITL flights'})\n"
        f"{len(rows)} points; {subtitle}"
        + (f"; {units}; below {FLOOR:g} drawn at {FLOOR:g}" if closed else ""),
        fontsize=11,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _panel(ax: Any, rows: Sequence[SweepRow], column: str, styles: dict[str, Any]) -> None:
    from matplotlib.ticker import LogLocator, ScalarFormatter

    periodic: list[tuple[float, float]] = []
    for kind, style in styles.items():
        sel = [r for r in rows if r.point.trigger == kind]
        if not sel:
            continue
        ax.scatter(
            _col(sel, "messages_per_s"),
            np.maximum(_col(sel, column), FLOOR),
            s=10,
            alpha=0.3,
            lw=0,
            **style,
        )
        mx, my = _medians(sel, column)
        ax.plot(mx, my, ms=9, mec="k", mew=0.8, lw=1.2, **style)
        if period_of(kind) is not None:
            periodic.append((float(mx[0]), float(my[0])))
    if len(periodic) > 1:
        px, py = zip(*sorted(periodic), strict=True)
        ax.plot(px, py, "k--", lw=0.9, zorder=1)
    paper = [r for r in rows if is_paper(r)]
    if paper:
        ax.plot(
            [np.median(_col(paper, "messages_per_s"))],
            [max(float(np.median(_col(paper, column))), FLOOR)],
            "*",
            color="k",
            ms=16,
            mec="w",
            zorder=7,
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(ScalarFormatter())
    ax.grid(alpha=0.3, which="both")


def _legend(fig: Any, styles: dict[str, Any], paper: bool) -> None:
    from matplotlib.lines import Line2D

    handles = []
    for kind, style in styles.items():
        handles.append(
            Line2D([], [], ls="", ms=5, alpha=0.5, label=f"{_label(kind)}: points", **style)
        )
        what = "median per δ" if period_of(kind) is None else "median"
        handles.append(Line2D([], [], ms=9, mec="k", label=f"{_label(kind)}: {what}", **style))
    if sum(period_of(kind) is not None for kind in styles) > 1:
        handles.append(Line2D([], [], color="k", ls="--", label="periodic MPC: medians joined"))
    star = "paper's parameters (δ 0.05, τ̄ 1 s, ε̄ 0.1, ε 0.05, jerk 1): median"
    handles.append(
        Line2D(
            [],
            [],
            ls="",
            marker="*",
            color="k",
            ms=12,
            label=star if paper else "paper's parameters: not in this sweep",
        )
    )
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=8, frameon=False)
