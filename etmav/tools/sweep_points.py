"""Running one sweep point: the exact closed loop (10), or a SITL flight through ``etmav sitl``.

Closed loop: the dual-mode MPC of section IV-A on one triple integrator with the deterministic
jump rule, from the point's initial state, under u = u*(τ) + ρ sin(ωt), for the horizon; the
event trigger (δ, τ̄) or periodic MPC. The outcome counts one message per event (the re-plan it
causes; the first plan at t = 0 is not an event) and measures over the solution's samples
(every ``max_step`` = 0.01 s and at every event): the tracking error |x − x*(τ)| (Euclidean, the
trigger's norm) and the distance to the target |x|, their maxima and final values. An event at
the horizon itself (periodic MPC's last tick, which the event search puts a rounding error
before or after T) would plan for after the horizon: it is not counted, and the final values
are those before it, so periodic MPC at P over T s sends the messages of the ticks k·P < T.

SITL: ``etmav sitl --config F --seed N --out DIR --json DIR/summary.json --no-plots`` with F a
copy of the base scenario (``configs/docking.yaml``) carrying the point's controller values, max
jerk on every axis and the horizon as ``scenario.duration_s``; the seed draws the spawns. The
outcome sums the events of every vehicle and axis and takes the worst final position error and
speed over the vehicles; the tracking errors are not in the flight's summary and stay empty.
"""

from __future__ import annotations

import functools
import json
import math
import subprocess
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from etmav.control.controller import (
    MODE_LQR,
    TRIPLE_INTEGRATOR_A,
    TRIPLE_INTEGRATOR_B,
    ArcHold,
    Planner,
    dual_mode_triple_integrator,
)
from etmav.control.lqr import LqrGain, lqr
from etmav.control.modes import ModeGraph
from etmav.control.trigger import DELTA, TIMER, PeriodicTrigger, Trigger
from etmav.core.child import die_with_parent, python_module
from etmav.core.config_reader import load_yaml
from etmav.core.controller_config import ControllerConfig
from etmav.core.errors import AssumptionError, ConfigError, EtmavError
from etmav.core.files import write_text_atomic
from etmav.hybrid.closed_loop import I_Q, I_X, ClosedLoop, Sinusoid
from etmav.tools.sweep_space import SweepPoint

STATUS_ERROR = "error"
#: statuses of a point that ran to its end (the closed loop's horizon, a SITL flight that passed)
FINISHED = ("horizon", "ok")
# Periodic MPC has no δ; its mode graph is built with this δ, small enough that Assumption 2's
# δ-ball check (a condition of the event trigger) always passes.
_PERIODIC_GRAPH_DELTA = 1e-9
# AssumptionError.param -> the option at fault (the other conditions concern the sets ε̄, ε)
_OPTION = {"delta": "--delta", "max_jerk": "--max-jerk"}
#: events this close to the horizon count as at the horizon [s] (well above the event search's
#: rounding, 1e-12 s per event, well below any period)
HORIZON_TOL_S = 1e-6


@dataclass(frozen=True)
class SweepOutcome:
    """What a point measured. None: not measured by this runner (or no such event)."""

    status: str
    message: str
    messages: int
    delta_events: int
    timer_events: int
    messages_per_s: float
    first_switch_s: float | None
    final_mode: int | None
    max_tracking_error: float | None
    final_tracking_error: float | None
    max_state_norm: float | None
    final_state_norm: float | None
    final_position_error: float | None
    final_speed: float | None
    x0_1: float | None
    x0_2: float | None
    x0_3: float | None


@dataclass(frozen=True)
class SweepRow:
    point: SweepPoint
    outcome: SweepOutcome


@dataclass(frozen=True)
class SitlSettings:
    """Where SITL points fly from and write to; ``speed`` is ``etmav sitl --speed``; flight k
    (k mod 1000) uses ``--port-offset`` port_offset + 10·k."""

    base_config: str
    work_dir: str
    speed: float = 1.0
    port_offset: int = 0


def controller_config(point: SweepPoint) -> ControllerConfig:
    d = ControllerConfig()
    return replace(
        d,
        delta=_PERIODIC_GRAPH_DELTA if point.delta is None else point.delta,
        tau_bar=d.tau_bar if point.tau_bar is None else point.tau_bar,
        eps_bar=point.eps_bar,
        eps=point.eps,
    )


@functools.lru_cache(maxsize=8)
def _lqr_gain(Q: tuple[tuple[float, ...], ...], R: float) -> LqrGain:
    return lqr(TRIPLE_INTEGRATOR_A, TRIPLE_INTEGRATOR_B, np.asarray(Q), [[R]])


@functools.lru_cache(maxsize=512)
def _controller(cfg: ControllerConfig, max_jerk: float) -> tuple[ModeGraph, Trigger]:
    # one Riccati solution per process: the sweep's axes leave Q and R alone
    return dual_mode_triple_integrator(cfg, max_jerk, gain=_lqr_gain(cfg.Q, cfg.R))


def check_controllers(points: list[SweepPoint]) -> None:
    """Build every distinct controller once: a setting that breaks the paper's conditions is a
    ConfigError naming the option at fault, its value and the rule."""
    seen: set[tuple[ControllerConfig, float]] = set()
    for p in points:
        try:
            cfg = controller_config(p)
        except ValueError as exc:
            raise ConfigError(
                "--eps-ratio", f"{p.eps_ratio!r} with --eps-bar {p.eps_bar!r}: {exc}"
            ) from None
        if (cfg, p.max_jerk) in seen:
            continue
        seen.add((cfg, p.max_jerk))
        try:
            _controller(cfg, p.max_jerk)
        except AssumptionError as exc:
            option = _OPTION.get(exc.param or "", "--eps-bar")
            value = {"--delta": p.delta, "--max-jerk": p.max_jerk}.get(option, p.eps_bar)
            raise ConfigError(
                option,
                f"{value!r} breaks a condition of the controller (at δ = {p.delta!r}, "
                f"ε̄ = {p.eps_bar!r}, ε/ε̄ = {p.eps_ratio!r}, max jerk = {p.max_jerk!r}, "
                f"trigger {p.trigger}): {exc}",
            ) from None


def run_closed_loop(point: SweepPoint) -> SweepRow:
    """The point's closed loop over its horizon; an error inside a run is its outcome."""
    x0 = point.initial_state()
    cfg = controller_config(point)
    graph, event_trigger = _controller(cfg, point.max_jerk)
    period = point.period_s
    trigger = event_trigger if period is None else PeriodicTrigger(period)
    hold = None
    if period is not None:  # the event-triggered mode logic for periodic MPC's re-plans
        P = graph.modes[MODE_LQR].region.P  # type: ignore[attr-defined]
        hold = ArcHold(P, 0.0)  # exact states: a re-solved arc is the arc, and ends at its timer
    disturbance = Sinusoid(point.rho, point.disturbance_rad_s)
    loop = ClosedLoop(Planner(graph), trigger, disturbance, arc_hold=hold)
    try:
        res = loop.run(x0, point.horizon_s, max_jumps=point.max_jumps)
        tracking = np.asarray(res.tracking_error())
    except (EtmavError, ValueError, ArithmeticError) as exc:
        return SweepRow(point, _failed(f"{type(exc).__name__}: {exc}", x0))
    sol = res.solution
    events = [e for e in res.events if e.t < point.horizon_s - HORIZON_TOL_S]
    before = sol.j <= len(events)  # the samples before an event at the horizon
    tracking = tracking[before]
    x = sol.xi[before][:, I_X]
    final_mode = int(sol.xi[before][-1, I_Q])
    norms = np.sqrt(np.einsum("ij,ij->i", x, x))
    switch = next((e.t for e in events if e.mode_before != e.mode_after), None)
    outcome = SweepOutcome(
        status=sol.status,
        message="" if sol.status == "horizon" else sol.message,
        messages=len(events),
        delta_events=sum(e.reason == DELTA for e in events),
        timer_events=sum(e.reason == TIMER for e in events),
        messages_per_s=len(events) / point.horizon_s,
        first_switch_s=switch,
        final_mode=final_mode,
        max_tracking_error=float(np.max(tracking)),
        final_tracking_error=float(tracking[-1]),
        max_state_norm=float(np.max(norms)),
        final_state_norm=float(norms[-1]),
        final_position_error=abs(float(x[-1, 0])),
        final_speed=abs(float(x[-1, 1])),
        x0_1=x0[0],
        x0_2=x0[1],
        x0_3=x0[2],
    )
    return SweepRow(point, outcome)


def _failed(message: str, x0: tuple[float, float, float] | None = None) -> SweepOutcome:
    x1, x2, x3 = x0 if x0 is not None else (None, None, None)
    return SweepOutcome(
        STATUS_ERROR,
        message,
        0,
        0,
        0,
        math.nan,
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        None,
        x1,
        x2,
        x3,
    )


# -- SITL ----------------------------------------------------------------------------------------


def sitl_scenario(base: dict[str, Any], point: SweepPoint) -> dict[str, Any]:
    """The base scenario (parsed YAML) with the point's controller values, jerk and horizon."""
    out: dict[str, Any] = json.loads(json.dumps(base))  # a deep copy of plain YAML data
    ctl = out.setdefault("controller", {})
    if point.delta is not None:
        ctl["delta"] = point.delta
    if point.tau_bar is not None:
        ctl["tau_bar"] = point.tau_bar
    ctl["eps_bar"] = point.eps_bar
    ctl["eps"] = point.eps
    out.setdefault("vehicle", {})["max_jerk_m_s3"] = [point.max_jerk] * 3
    out.setdefault("scenario", {})["duration_s"] = point.horizon_s
    return out


def run_sitl(point: SweepPoint, sitl: SitlSettings, slot: int) -> SweepRow:
    """One flight; ``slot`` picks its ports, distinct for flights that run at the same time."""
    out = Path(sitl.work_dir) / point.key
    out.mkdir(parents=True, exist_ok=True)
    base = load_yaml(sitl.base_config)
    config = out / "scenario.yaml"
    write_text_atomic(config, yaml.safe_dump(sitl_scenario(base, point), sort_keys=False))
    summary_path = out / "summary.json"
    summary_path.unlink(missing_ok=True)
    cmd = [
        *python_module("etmav", "sitl"),
        "--config",
        str(config),
        "--seed",
        str(point.seed),
        "--out",
        str(out / "flight"),  # etmav sitl's own directory: the sweep's files stay beside it
        "--json",
        str(summary_path),
        "--no-plots",
        "--speed",
        repr(sitl.speed),
        "--port-offset",
        str(sitl.port_offset + 10 * slot),
    ]
    budget_s = (60.0 + 2 * point.horizon_s) / sitl.speed + 120.0
    with open(out / "sweep_sitl.log", "wb") as log:
        # dies with this process (a sweep worker); stopped with it when the sweep is stopped
        proc = subprocess.Popen(
            cmd,
            stdout=log,
            stderr=subprocess.STDOUT,
            preexec_fn=die_with_parent,  # noqa: PLW1509 - no thread holds a lock at this point
        )
        try:
            code = proc.wait(budget_s)
        except subprocess.TimeoutExpired:
            _stop(proc)
            return SweepRow(point, _failed(f"etmav sitl ran over {budget_s:.0f} s"))
        except BaseException:  # a stop signal: etmav sitl stops its flight's processes, exit 4
            _stop(proc)
            raise
    if not summary_path.exists():
        return SweepRow(point, _failed(f"etmav sitl exited {code} without a summary (see {out})"))
    return SweepRow(point, sitl_outcome(json.loads(summary_path.read_text()), point.horizon_s))


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM (etmav sitl then stops every process of its flight), SIGKILL after 15 s."""
    proc.terminate()
    try:
        proc.wait(15.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def sitl_outcome(summary: dict[str, Any], duration_s: float) -> SweepOutcome:
    """The outcome of a flight from its ``summary.json``."""
    vehicles = summary.get("vehicles", [])
    events = [e for v in vehicles for e in v.get("events") or []]
    failsafes = [
        f"{v.get('name')}: {f.get('kind')}" for v in vehicles for f in v.get("failsafes") or []
    ]

    def worst(key: str) -> float | None:
        vals = [v.get(key) for v in vehicles]
        return None if any(x is None for x in vals) or not vals else float(max(vals))

    return SweepOutcome(
        status="ok" if summary.get("ok") else "failed",
        message="; ".join(failsafes),
        messages=len(events),
        delta_events=sum(e.get("reason") == DELTA for e in events),
        timer_events=sum(e.get("reason") == TIMER for e in events),
        messages_per_s=len(events) / duration_s,
        first_switch_s=None,
        final_mode=None,
        max_tracking_error=None,
        final_tracking_error=None,
        max_state_norm=None,
        final_state_norm=None,
        final_position_error=worst("final_position_error_m"),
        final_speed=worst("final_speed_m_s"),
        x0_1=None,
        x0_2=None,
        x0_3=None,
    )
