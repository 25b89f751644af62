"""The run's figures: the 3-D trajectories with a top view beside them, every target drawn above
the lines and module squares around it (in both views, where the vehicle's trace ends), named in
the top view, the views on one scale; and ``plot_run`` writes its three PNG files."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib  # the plot extra, which README's test command installs
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from etmav.tools.sitl_plots import _trajectories, plot_run  # noqa: E402

VEHICLES = [
    {"name": "left", "target_ned": [0.0, -0.05, -5.0]},
    {"name": "right", "target_ned": [0.0, 0.05, -5.0]},
]


def _trace(start: tuple[float, float, float], end: list[float]) -> dict[str, np.ndarray]:
    t = np.linspace(0.0, 6.0, 61)
    s = np.clip(t / 5.0, 0.0, 1.0)[:, None]
    p = np.asarray(start) + s * (np.asarray(end) - np.asarray(start))
    out = {"t_s": t, "thrust_norm": np.full(t.size, 0.49), "tilt_deg": np.zeros(t.size)}
    for i, a in enumerate("ned"):
        out[f"pos_{a}_m"] = p[:, i]
        out[f"ref_{a}_m"] = p[:, i]
    return out


TRACES = {
    "left": _trace((1.8, -0.1, -5.6), VEHICLES[0]["target_ned"]),
    "right": _trace((-1.0, 0.5, -5.3), VEHICLES[1]["target_ned"]),
}


def _offsets(ax: Any) -> list[tuple[float, float]]:
    return [tuple(map(float, o)) for c in ax.collections for o in c.get_offsets()]


def test_the_targets_are_on_top_in_both_views_and_named_in_the_top_view() -> None:
    fig = _trajectories(plt, VEHICLES, TRACES, 1.0)
    try:
        ax3, top = fig.axes
        assert ax3.name == "3d" and top.name == "rectilinear"
        assert "from above" in top.get_title()
        for v in VEHICLES:
            n, e, d = v["target_ned"]
            marks = [
                c for c in top.collections if np.allclose(c.get_offsets(), [[e, n]], atol=1e-9)
            ]
            assert len(marks) == 1, v["name"]  # exactly one X at the target: east right, north up
            above = max(line.get_zorder() for line in top.lines)  # trajectories and modules
            assert marks[0].get_zorder() > above
            assert marks[0].get_sizes()[0] > 100  # larger than a module square around it
            (label,) = [t for t in top.texts if t.get_text() == f"{v['name']}'s target"]
            assert label.xy == (e, n)
            in_3d = [
                np.column_stack([np.ravel(np.asarray(x, dtype=float)) for x in c._offsets3d])
                for c in ax3.collections
                if hasattr(c, "_offsets3d")  # the scatters of the 3-D view (matplotlib's own)
            ]
            xs = [p for p in in_3d if p.shape == (1, 3)]
            assert any(np.allclose(p, [[n, e, -d]]) for p in xs), v["name"]  # north, east, up
        assert top.get_aspect() == 1.0  # one scale: a module looks square, a path as it is
        assert ax3.get_zlabel() == "up [m]"
    finally:
        plt.close(fig)


def test_plot_run_writes_its_three_figures(tmp_path: Path) -> None:
    for name, tr in TRACES.items():
        cols = list(tr)
        rows = np.column_stack([tr[c] for c in cols])
        np.savetxt(
            tmp_path / f"{name}_trace.csv",
            rows,
            delimiter=",",
            header=",".join(cols),
            comments="",
        )
    paths = plot_run(tmp_path, VEHICLES)
    assert [p.name for p in paths] == ["trajectories_3d.png", "thrust.png", "errors.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
