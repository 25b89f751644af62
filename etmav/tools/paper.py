"""Reproduce figure 1 of Casau et al.: the dual-mode event-triggered MPC on a triple integrator
under the input-matched disturbance u = u*(τ) + ρ sin(0.2πt), for each ρ.

Writes ``figure1.png`` into --out (one colour per ρ: x1, x2, x3, |x − x*(τ)| with the δ line,
xᵀPx with the ε lines, stars at events, dashed lines at mode switches) and, with --json, the
events and figures of merit of every run. The initial state does not count as an event.

Example:  etmav paper --out out/paper --json out/paper/paper.json
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from etmav.control.controller import Planner, dual_mode_triple_integrator
from etmav.core.controller_config import PaperConfig, load_paper
from etmav.core.errors import ConfigError, options
from etmav.core.files import write_text_atomic
from etmav.hybrid.closed_loop import I_X, ClosedLoop, ClosedLoopResult, Sinusoid


def run_paper(cfg: PaperConfig, max_jumps: int = 10_000) -> list[tuple[float, ClosedLoopResult]]:
    """One closed-loop run per ρ; a fresh planner each (the random jump rule restarts its seed)."""
    graph, trigger = dual_mode_triple_integrator(cfg.controller, cfg.max_jerk)
    out = []
    for rho in cfg.rhos:
        planner = Planner(graph, rule=cfg.controller.jump_rule, seed=cfg.controller.seed)
        loop = ClosedLoop(planner, trigger, Sinusoid(rho, cfg.disturbance_rad_s))
        out.append((rho, loop.run(cfg.x0, cfg.horizon_s, max_jumps=max_jumps)))
    return out


def summarise(
    cfg: PaperConfig, rho: float, result: ClosedLoopResult, P: np.ndarray
) -> dict[str, Any]:
    sol = result.solution
    xf = sol.final[I_X]
    return {
        "rho": rho,
        "x0": list(cfg.x0),
        "horizon": cfg.horizon_s,
        "events": [
            {"t": ev.t, "reason": ev.reason, "mode": ev.mode_after, "x": list(ev.x)}
            for ev in result.events
        ],
        "max_tracking_error": float(np.max(result.tracking_error())),
        "final_state": [float(v) for v in xf],
        "final_V": float(xf @ P @ xf),
    }


def plot_figure(
    cfg: PaperConfig, runs: list[tuple[float, ClosedLoopResult]], P: np.ndarray, path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    labels = [
        "$x_1$ (position)",
        "$x_2$ (velocity)",
        "$x_3$ (acceleration)",
        r"$|x - x^\star(\tau)|$",
        r"$x^\top P x$",
    ]
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (rho, result) in enumerate(runs):
        c = colours[k % len(colours)]
        sol = result.solution
        x = sol.xi[:, I_X]
        err = result.tracking_error()
        V = result.lyapunov(P)
        series = [x[:, 0], x[:, 1], x[:, 2], err, V]
        ev_t = np.array([e.t for e in result.events])
        idx = np.searchsorted(sol.t, ev_t)
        for ax, y in zip(axes, series, strict=True):
            ax.plot(sol.t, y, color=c, lw=1.2, label=f"ρ = {rho:g}")
            if ev_t.size:
                ax.plot(ev_t, y[np.clip(idx, 0, y.size - 1)], "*", color=c, ms=8)
        for e in result.events:
            if e.mode_before != e.mode_after:
                for ax in axes:
                    ax.axvline(e.t, color=c, ls="--", lw=0.8)
    axes[3].axhline(cfg.controller.delta, color="k", ls=":", lw=1, label="δ")
    axes[4].axhline(cfg.controller.eps_bar, color="k", ls=":", lw=1, label=r"$\bar{\epsilon}$")
    axes[4].axhline(
        cfg.controller.eps, color="grey", ls="-.", lw=1, label=r"$\underline{\epsilon}$"
    )
    axes[4].set_yscale("log")
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[3].legend(loc="upper right", fontsize=8)
    axes[4].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(
        "Event-triggered dual-mode MPC on a triple integrator (Casau et al., fig. 1)\n"
        "stars: events; dashed: mode switches"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        default="paper",
        metavar="FILE|NAME",
        help="scenario YAML, or the name of a default config (default: paper, the paper's "
        "figure-1 values; see etmav config list)",
    )
    parser.add_argument(
        "--x0",
        type=float,
        nargs=3,
        metavar=("X1", "X2", "X3"),
        help="initial state (position, velocity, acceleration); default from the "
        "config. Write negative numbers in decimal notation (-0.001, not -1e-3)",
    )
    parser.add_argument(
        "--rho",
        type=float,
        nargs="+",
        metavar="R",
        help="disturbance amplitudes, one run each (default from the config)",
    )
    parser.add_argument(
        "--horizon", type=float, metavar="S", help="simulated time [s] (default from the config)"
    )
    parser.add_argument(
        "--max-jumps",
        type=int,
        default=10_000,
        metavar="N",
        help="stop a run after N events (default 10000)",
    )
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the runs as JSON")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("out/paper"),
        metavar="DIR",
        help="directory for figure1.png (default: out/paper)",
    )
    parser.add_argument("--no-plot", action="store_true", help="skip the figure")


def run(args: argparse.Namespace) -> int:
    cfg = load_paper(args.config)
    names = {"x0": "--x0", "rhos": "--rho", "horizon_s": "--horizon"}
    with options(names):  # the rules are PaperConfig's own
        if args.x0 is not None:
            cfg = replace(cfg, x0=tuple(args.x0))
        if args.rho is not None:
            cfg = replace(cfg, rhos=tuple(args.rho))
        if args.horizon is not None:
            cfg = replace(cfg, horizon_s=args.horizon)
    if args.max_jumps < 1:
        raise ConfigError("--max-jumps", f"must be >= 1, got {args.max_jumps}")
    graph, _ = dual_mode_triple_integrator(cfg.controller, cfg.max_jerk)
    P = graph.modes[2].region.P  # type: ignore[attr-defined]
    runs = run_paper(cfg, args.max_jumps)
    summaries = [summarise(cfg, rho, res, P) for rho, res in runs]
    failed = False
    for s, (_, res) in zip(summaries, runs, strict=True):
        print(_line(s, res))
        if res.solution.status != "horizon":
            print(
                f"etmav paper: rho = {s['rho']:g}: the run ended early: {res.solution.message}",
                file=sys.stderr,
            )
            failed = True
    if args.json is not None and not _write_json(args.json, summaries):
        return 1
    if not args.no_plot:
        png = args.out / "figure1.png"
        try:
            plot_figure(cfg, runs, P, png)
        except ImportError:
            print(
                "etmav paper: matplotlib is not installed (pip install 'etmav[plot]'); no figure",
                file=sys.stderr,
            )
            return 1
        print(f"figure: {png}")
    return 1 if failed else 0


def _line(s: dict[str, Any], res: ClosedLoopResult) -> str:
    kinds = {"timer": 0, "delta": 0}
    for e in s["events"]:
        kinds[e["reason"]] += 1
    first = next((e for e in res.events if e.mode_before != e.mode_after), None)
    switch = (
        f"first mode switch at t = {first.t:.4f} s ({first.reason})" if first else "no mode switch"
    )
    return (
        f"rho = {s['rho']:<5g} events: {kinds['timer']} timer, {kinds['delta']} delta; {switch}; "
        f"max |x - x*| = {s['max_tracking_error']:.3g}; final V = {s['final_V']:.3g} "
        f"[{res.solution.status}]"
    )


def _write_json(path: Path, summaries: list[dict[str, Any]]) -> bool:
    try:
        text = json.dumps({"runs": summaries}, indent=2, allow_nan=False)
    except ValueError:
        print(
            "etmav paper: a run produced non-finite numbers (the state overflowed); "
            "no JSON written",
            file=sys.stderr,
        )
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text + "\n")
    print(f"json: {path}")
    return True
