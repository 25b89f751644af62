"""The flight's result: the recorder's record with what the other parts counted (setpoints, the
plan link, clips, the time base, the estimator, the link, the autopilot's texts)."""

from __future__ import annotations

import dataclasses
from typing import Any

from etmav.companion.executor import AxisExecutor
from etmav.companion.flight import FlightStateMachine
from etmav.companion.recorder import FlightResult, Recorder, time_alarm_json
from etmav.companion.setpoint import SetpointCounters
from etmav.companion.telemetry import VehicleTelemetry
from etmav.companion.timebase import TimeBaseMonitor
from etmav.scheduler.plan_link import PlanLink


def flight_result(
    recorder: Recorder,
    flight: FlightStateMachine,
    setpoints: SetpointCounters,
    plan_link: PlanLink,
    telemetry: VehicleTelemetry,
    timebase: TimeBaseMonitor,
    link_counters: dict[str, Any],
    statustexts: list[str],
    executor: AxisExecutor,
) -> FlightResult:
    est, comp = telemetry.estimator, telemetry.composer
    t0 = flight.scenario_t0
    return recorder.result(
        setpoints_sent=setpoints.sent,
        setpoints_rejected=setpoints.rejected,
        phase=flight.phase.value,
        stop_reason=flight.stop_reason,
        exit_code=flight.exit_code,
        message=flight.message,
        plan_link={
            "plans": dataclasses.asdict(plan_link.plans),
            "event_reports": dataclasses.asdict(plan_link.reports),
            "rejected": dict(getattr(plan_link, "rejected", {})),
            "stale_plans": executor.stale_plans,  # arrived older than the plan flown: refused
            # reports sent to plans taken (vehicle time): what reports predict over
            "round_trip_s": {
                "smoothed": executor.delay.rtt_s,
                "max": executor.delay.max_rtt_s,
                "predicted_over": executor.delay.horizon_s,
            },
        },
        setpoint_link={"messages": setpoints.sent, "bytes": setpoints.bytes},
        clips=dict(comp.transform.clip_counts) if comp is not None else {},
        timesync={
            "disagreement_s": timebase.disagreement_s,
            "one_way_delay_s": timebase.one_way_delay_s,  # None until 3 replies
            "alarms": [time_alarm_json(a, t0) for a in timebase.alarms],
        },
        estimator=dataclasses.asdict(est.counters) if est is not None else {},
        plausibility={
            "rejected": dict(est.plausibility.rejected) if est is not None else {},
            "alarms": [{"kind": k, "detail": d} for k, d in est.plausibility.alarms] if est else [],
        },
        outages=[{"lost_s": a, "back_s": b} for a, b in flight.outages],
        # the planner silent beyond session.planner_timeout_s: the axis held with the LQR law
        planner_silent=[
            {"t": None if t0 is None else t - t0, "axis": "ned"[axis]}
            for t, axis in executor.local_holds
        ],
        link=link_counters,
        statustext=statustexts,
        # the largest |p - p*| from the reference in force (the divergence failsafe's), over
        # the flight and in each leg flown (takeoff, launch, scenario)
        max_divergence_m=executor.max_divergence_m,
        max_divergence_by_leg_m=dict(executor.max_divergence),
        launch_corrections=executor.launch_corrections,
        min_height_m=flight.min_height_m,
        disturbance=_disturbance(telemetry),
    )


def _disturbance(telemetry: VehicleTelemetry) -> dict[str, Any] | None:
    """The disturbance observer's newest estimate: d (NED, m/s^2) and its standard
    deviation, the drag error b (1/s) and the thrust gain error k."""
    est = telemetry.estimator
    if est is None:
        return None
    d = est.observer.estimate()
    return {
        "d_ned_m_s2": list(d.d),
        "d_std_m_s2": list(d.d_std),
        "drag_error_1_s": d.b,
        "thrust_gain_error": d.k,
        "updates": est.observer.updates,
    }
