"""What the flight state machine sees: one :class:`~etmav.companion.flight.Observation` made of
the session's view of the autopilot, the estimate, the setpoint counters and the command in
flight. Pure: it reads the state objects it is given, no clock, no I/O."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from etmav.companion import flight as fl
from etmav.companion.setpoint import SetpointCounters
from etmav.companion.telemetry import VehicleTelemetry
from etmav.mav.session import Command, Px4Session

#: Phases whose rules look at the position (the take-off leg, the ground check at engaging).
NEEDS_POSITION = frozenset(
    {fl.Phase.PRESTREAM, fl.Phase.ARMING, fl.Phase.ENGAGING, fl.Phase.TAKEOFF}
)


def command_state(cmd: Command | None) -> fl.CommandState:
    if cmd is None:
        return fl.CommandState.NONE
    if cmd.pending:
        return fl.CommandState.PENDING
    return fl.CommandState.ACCEPTED if cmd.accepted else fl.CommandState.REFUSED


def observe(
    now: float,
    vehicle_t: float | None,
    session: Px4Session,
    tel: VehicleTelemetry,
    setpoints: SetpointCounters,
    command: Command | None,
    stop: str | None,
    *,
    with_position: bool,
) -> fl.Observation:
    v = session.vehicle
    est = tel.estimator
    obs = fl.Observation(
        now=now,
        vehicle_t=vehicle_t,
        autopilot=v is not None,
        heartbeat_age_s=session.heartbeat_age(now),
        mode=v.mode if v is not None and v.heartbeats else None,
        armed=v is not None and v.armed,
        on_ground=tel.on_ground,
        hover_thrust_known=est is not None,
        estimate_ready=tel.ready,
        telemetry_stale=est is not None and est.is_stale(now),
        position_age_s=est.position_age_s(now) if est is not None else math.inf,
        setpoints_sent=setpoints.sent,
        rejected_in_row=setpoints.rejected_in_row,
        rejection=setpoints.last_rejection,
        command=command_state(command),
        command_text=command.describe() if command is not None else "",
        stop_requested=stop,
    )
    if est is None or not tel.ready or not with_position:
        return obs
    st = est.state()
    return dataclasses.replace(
        obs,
        target_error_m=float(np.linalg.norm(st.x[:, 0])),
        speed_m_s=float(np.linalg.norm(st.vel_ned_m_s)),
        down_m=float(st.pos_ned_m[2]),
    )
