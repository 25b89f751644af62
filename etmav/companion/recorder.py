"""What a flight leaves behind: events, failsafes, the trace, latencies, tilt, the first plans'
deviation and the final state, gathered as they happen and returned as one frozen
:class:`FlightResult`. Rows of the trace, the events and the latencies go to a
:class:`RecordSink` as they happen (the outputs writer appends them to files); only what the
result needs stays in memory. Pure: values in, values out.
"""

from __future__ import annotations

import math
from array import array
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from etmav.companion.actions import Failsafe
from etmav.companion.executor import Answered
from etmav.companion.setpoint import Composed
from etmav.companion.timebase import TimeAlarm
from etmav.control.plan_eval import PlanEvaluator
from etmav.control.trigger import DELTA, TIMER
from etmav.core.scenario import DaemonTarget
from etmav.vehicle.estimation import AXES, StateSample
from etmav.vehicle.flatness import tilt_rad

TRACE_COLUMNS = (
    "t_s",
    *(f"pos_{a}_m" for a in AXES),
    *(f"vel_{a}_m_s" for a in AXES),
    *(f"acc_{a}_m_s2" for a in AXES),
    *(f"ref_pos_{a}_m" for a in AXES),
    *(f"ref_vel_{a}_m_s" for a in AXES),
    *(f"ref_acc_{a}_m_s2" for a in AXES),
    *(f"ref_jerk_{a}_m_s3" for a in AXES),
    "rate_roll_rad_s",
    "rate_pitch_rad_s",
    "rate_yaw_rad_s",
    "thrust_norm",
    "tilt_deg",
    *(f"mode_{a}" for a in AXES),
)
EVENT_COLUMNS = ("t_s", "axis", "reason", "mode_before", "mode", "p", "v", "a")


class RecordSink(Protocol):
    """Where rows go as they happen."""

    def trace(self, row: tuple[float, ...]) -> None: ...

    def event(self, row: tuple[Any, ...]) -> None: ...

    def latency(self, seconds: float) -> None: ...


@dataclass(frozen=True)
class FlightResult:
    """One flight, as ``NAME.json`` holds it (:meth:`as_json`)."""

    fields: dict[str, Any]

    def as_json(self) -> dict[str, Any]:
        return finite_json(self.fields)  # type: ignore[no-any-return]

    def __getitem__(self, key: str) -> Any:
        return self.fields[key]


def finite_json(obj: Any) -> Any:
    """JSON without NaN/inf (they become null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_json(v) for v in obj]
    return obj


@dataclass
class _Pending:
    """A setpoint just sent, waiting for the next sample to complete its trace row."""

    t_rel: float
    composed: Composed
    modes: tuple[int, int, int]
    target_ned_m: tuple[float, float, float]


@dataclass
class Recorder:
    target: DaemonTarget
    sink: RecordSink | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    failsafes: list[dict[str, Any]] = field(default_factory=list)
    max_tilt_deg: float = 0.0  # over the whole controlled flight (take-off, launch, scenario)
    max_tilt_flying_deg: float = 0.0  # over the scenario only
    first_plan_deviation_m: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    first_plans: list[PlanEvaluator | None] = field(default_factory=lambda: [None, None, None])
    initial_measured: list[list[float]] | None = None
    final: dict[str, float] = field(default_factory=dict)
    latencies_s: array[float] = field(default_factory=lambda: array("d"))
    _pending: _Pending | None = None

    # -- as it happens --------------------------------------------------------------------------
    def on_scenario_start(self, st: StateSample, evaluators: list[PlanEvaluator | None]) -> None:
        self.initial_measured = [list(st.pos_ned_m), list(st.vel_ned_m_s), list(st.acc_ned_m_s2)]
        self.first_plans = list(evaluators)

    def on_setpoint(
        self,
        composed: Composed,
        t_rel: float,
        modes: tuple[int, int, int],
        target_ned_m: tuple[float, float, float],
    ) -> None:
        """A controlled setpoint went out at scenario time ``t_rel``; its row completes with
        the next state sample (:meth:`on_sample`)."""
        self._pending = _Pending(t_rel, composed, modes, target_ned_m)

    def trace_time(self, vt: float, scenario_t0: float | None, launch_t0: float | None) -> float:
        """The trace's time of vehicle time ``vt``: the scenario's (negative during the launch;
        from -1000 on before it, in the take-off)."""
        if scenario_t0 is not None:
            return vt - scenario_t0
        if launch_t0 is not None:
            return vt - launch_t0 - self.target.launch_s
        return vt - 1000.0

    def on_latency(self, seconds: float) -> None:
        self.latencies_s.append(seconds)
        if self.sink is not None:
            self.sink.latency(seconds)

    def on_sample(
        self, st: StateSample, evaluators: list[PlanEvaluator | None], launching: bool
    ) -> None:
        self.flush_trace(st)
        if launching:
            return
        for i, ev in enumerate(evaluators):
            first = self.first_plans[i]
            if first is not None and ev is first:
                dev = abs(float(st.x[i, 0]) - ev.at(st.t_s)[0])
                self.first_plan_deviation_m[i] = max(self.first_plan_deviation_m[i], dev)

    def flush_trace(self, st: StateSample) -> None:
        p = self._pending
        if p is None:
            return
        self._pending = None
        if self.sink is None:
            return
        ref = p.composed.reference
        sp = p.composed.setpoint
        self.sink.trace(
            (
                p.t_rel,
                *st.pos_ned_m,
                *st.vel_ned_m_s,
                *st.acc_ned_m_s2,
                *(ref[i][0] + p.target_ned_m[i] for i in range(3)),
                *(r[1] for r in ref),
                *(r[2] for r in ref),
                *(r[3] for r in ref),
                *sp.rates_frd_rad_s,
                sp.thrust_norm,
                math.degrees(tilt_rad(st.rot_ned_frd)),
                *p.modes,
            )
        )

    def on_tilt(self, r22: float, flying: bool) -> None:
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, r22))))
        self.max_tilt_deg = max(self.max_tilt_deg, tilt)
        if flying:
            self.max_tilt_flying_deg = max(self.max_tilt_flying_deg, tilt)

    def on_event(self, ev: Answered, scenario_t0: float) -> None:
        if ev.report.reason not in (DELTA, TIMER):
            return
        row = {
            "t": ev.report.t - scenario_t0,
            "axis": AXES[ev.axis],
            "reason": ev.report.reason,
            "mode": ev.plan.q,
            "mode_before": ev.mode_before,
            "x": list(ev.report.x),
        }
        self.events.append(row)
        if self.sink is not None:
            self.sink.event(
                (row["t"], row["axis"], row["reason"], ev.mode_before, ev.plan.q, *ev.report.x)
            )

    def on_failsafe(self, f: Failsafe, t_rel: float | None) -> None:
        self.failsafes.append({"t": t_rel, "kind": f.kind, "detail": f.detail, "phase": f.phase})

    def on_final(self, st: StateSample | None, t_rel: float | None) -> None:
        if self.final or st is None:
            return
        target = np.asarray(self.target.target_ned_m)
        self.final = {
            "t": math.nan if t_rel is None else t_rel,
            "position_error_m": float(np.linalg.norm(st.pos_ned_m - target)),
            "speed_m_s": float(np.linalg.norm(st.vel_ned_m_s)),
        }

    # -- the result -----------------------------------------------------------------------------
    def latency_stats(self) -> dict[str, float]:
        if not self.latencies_s:
            return {}
        a = np.asarray(self.latencies_s) * 1e3
        return {
            "n": int(a.size),
            "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)),
            "max_ms": float(a.max()),
        }

    def result(self, **shell: Any) -> FlightResult:
        """The frozen result; ``shell`` adds what the daemon's shell knows (counters, phase,
        exit code, ...)."""
        tgt = self.target
        first = {
            AXES[i]: {
                "mode": ev.plan.q,
                "duration_s": ev.eta,
                "max_position_deviation_m": self.first_plan_deviation_m[i],
            }
            for i, ev in enumerate(self.first_plans)
            if ev is not None
        }
        fields = {
            "name": tgt.name,
            "target_ned_m": list(tgt.target_ned_m),
            # the autopilot's local frame in the scenario's (every position here is the latter's)
            "local_frame": tgt.frame.as_json(),
            "final_position_error_m": self.final.get("position_error_m", math.nan),
            "final_speed_m_s": self.final.get("speed_m_s", math.nan),
            "final_t_s": self.final.get("t", math.nan),
            "max_tilt_deg": self.max_tilt_deg,
            "max_tilt_flying_deg": self.max_tilt_flying_deg,
            "initial_state_planned": (
                [list(r) for r in tgt.initial_state] if tgt.initial_state else None
            ),
            "initial_state_measured": self.initial_measured,
            "first_plan": first,
            "events": [{k: e[k] for k in ("t", "axis", "reason", "mode")} for e in self.events],
            "failsafes": list(self.failsafes),
            "latency": self.latency_stats(),
            **shell,
        }
        return FlightResult(fields)


def time_alarm_json(a: TimeAlarm, scenario_t0: float | None) -> dict[str, Any]:
    t = None if a.vehicle_t is None or scenario_t0 is None else a.vehicle_t - scenario_t0
    return {"t": t, "disagreement_s": a.disagreement_s, "rtt_s": a.rtt_s}
