"""``etmav rates --plot``: rate over time per message type, gaps marked.

Per file two panels sharing the time axis (seconds from the first message kept): above, the rate
of each of the ``top`` message types with the most bytes (all senders together), messages per
second in windows of ``window_s`` (a last window the log covers for less than half is left out),
on a log scale (a window without any message breaks the line);
below, one lane per plotted type with a bar over each of its long gaps, an inter-arrival longer
than :data:`GAP_FACTOR` times that stream's p95 (of the :data:`~etmav.tools.rates_stats.TOP_GAPS`
longest per stream).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

GAP_FACTOR = 3.0


def _gaps(analysis: Any, name: str, summary: dict[str, Any]) -> list[tuple[float, float]]:
    """(start s, length s) of the long gaps of every stream of message type ``name``."""
    stats = analysis.stats
    p95 = {
        (s["msg_id"], s["system"], s["component"]): s["interarrival_s"]["p95"]
        for s in summary["streams"]
        if s["type"] == name
    }
    out = []
    for key, stream in stats.streams.items():
        limit = p95.get(key)
        if limit is None:
            continue
        for gap_us, start_us in stream.gaps:
            if gap_us * 1e-6 > GAP_FACTOR * limit:
                out.append(((start_us - stats.first_us) * 1e-6, gap_us * 1e-6))
    return out


def _rates(analysis: Any, name: str, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(window centres s, messages/s) of one type; NaN for an empty window. A last window that
    the log covers for less than half its length is left out (its rate would be noise)."""
    counts = analysis.stats.windows.get(name, np.zeros(0))
    stats = analysis.stats
    n_full = (stats.last_us - stats.first_us) * 1e-6 / window_s
    if len(counts) and len(counts) - n_full > 0.5:
        counts = counts[:-1]
    t = (np.arange(len(counts)) + 0.5) * window_s
    return t, np.where(counts > 0, counts / window_s, np.nan)


def _tick(v: float, _: object) -> str:
    """Log-axis labels at 1, 2 and 5 times a power of ten."""
    lead = v / 10 ** math.floor(math.log10(v)) if v > 0 else 0
    return f"{v:g}" if any(abs(lead - d) < 1e-6 for d in (1, 2, 5)) else ""


def _top_types(summary: dict[str, Any], top: int) -> list[str]:
    by_type: dict[str, int] = {}
    for s in summary["streams"]:
        by_type[s["type"]] = by_type.get(s["type"], 0) + s["bytes"]
    return sorted(by_type, key=lambda t: (-by_type[t], t))[:top]


def plot_rates(
    analyses: Sequence[Any],
    summaries: Sequence[dict[str, Any]],
    path: str | Path,
    *,
    window_s: float,
    top: int = 8,
) -> None:
    """Draw the figure of every file (two panels each) into ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    n = len(analyses)
    fig, axes = plt.subplots(
        2 * n,
        1,
        figsize=(11, 5.2 * n),
        gridspec_kw={"height_ratios": [3, 1] * n},
        squeeze=False,
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (analysis, summary) in enumerate(zip(analyses, summaries, strict=True)):
        rate_ax, gap_ax = axes[2 * k, 0], axes[2 * k + 1, 0]
        names = _top_types(summary, top)
        for i, name in enumerate(names):
            colour = colours[i % len(colours)]
            t, rate = _rates(analysis, name, window_s)
            rate_ax.plot(t, rate, color=colour, lw=1.2, label=name)
            gaps = _gaps(analysis, name, summary)
            if gaps:
                gap_ax.broken_barh(gaps, (i - 0.35, 0.7), facecolors=colour)
        rate_ax.set_yscale("log")
        rate_ax.yaxis.set_major_formatter(FuncFormatter(_tick))
        rate_ax.yaxis.set_minor_formatter(FuncFormatter(_tick))
        rate_ax.set_ylabel(f"rate [messages/s]\n({window_s:g} s windows)")
        rate_ax.set_title(
            f"Message rates in {Path(summary['path']).name}: the {len(names)} types with the "
            f"most bytes ({summary['duration_s'] or 0:.1f} s, {summary['messages']} messages)"
        )
        rate_ax.grid(True, which="both", alpha=0.3)
        if names:
            rate_ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
        if not any(_gaps(analysis, name, summary) for name in names):
            gap_ax.text(0.5, 0.5, "no long gaps", transform=gap_ax.transAxes, ha="center")
        gap_ax.set_yticks(range(len(names)), [nm[:24] for nm in names], fontsize=7)
        gap_ax.set_ylim(-0.6, max(len(names), 1) - 0.4)
        gap_ax.invert_yaxis()
        gap_ax.set_xlim(rate_ax.get_xlim())
        gap_ax.set_xlabel("time since the first message [s]")
        gap_ax.set_title(
            f"gaps: inter-arrivals longer than {GAP_FACTOR:g} × the stream's p95", fontsize=9
        )
        gap_ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
