"""What the flight state machine sees: the :class:`Phase` it is in, and one
:class:`Observation` made of the session's view of the autopilot, the estimate, the setpoint
counters, the command in flight and the link's figures (:func:`observe`). Pure: it reads the
state objects it is given, no clock, no I/O."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any

from etmav.companion.preflight import Checklist, Status
from etmav.companion.setpoint import SetpointCounters
from etmav.companion.telemetry import VehicleTelemetry
from etmav.mav.counters import LinkCounters
from etmav.mav.session import Command, Px4Session
from etmav.vehicle.envelope import hold_envelope
from etmav.vehicle.estimation import StateEstimator


class Phase(enum.Enum):
    CONNECT = "connect"
    CONFIGURE = "configure"
    PRESTREAM = "prestream"
    ARMING = "arming"
    ENGAGING = "engaging"
    TAKEOFF = "takeoff"
    LAUNCH = "launch"
    FLYING = "flying"
    ENDING = "ending"
    WAITING = "waiting"  # for an autopilot that went quiet
    DONE = "done"
    FAILED = "failed"

    @property
    def controlled(self) -> bool:
        """The controller's reference drives the setpoints (else: hover, level)."""
        return self in _CONTROLLED

    @property
    def streaming(self) -> bool:
        """Phases in which the setpoint stream runs (or has just been stopped, ``ending``)."""
        return self in _STREAMING


_CONTROLLED = frozenset({Phase.TAKEOFF, Phase.LAUNCH, Phase.FLYING})
_STREAMING = frozenset(
    {
        Phase.PRESTREAM,
        Phase.ARMING,
        Phase.ENGAGING,
        Phase.TAKEOFF,
        Phase.LAUNCH,
        Phase.FLYING,
        Phase.ENDING,
    }
)


class CommandState(enum.Enum):
    NONE = "none"
    PENDING = "pending"
    ACCEPTED = "accepted"
    REFUSED = "refused"  # refused, failed or timed out


@dataclass(frozen=True)
class Observation:
    """What the shell knows at one step. Times: ``now`` local seconds, ``vehicle_t`` the
    vehicle's clock (None before the first sample)."""

    now: float
    vehicle_t: float | None = None
    autopilot: bool = False
    heartbeat_age_s: float = math.inf
    #: the autopilot's heartbeats heard so far (a second one confirms what the first said)
    heartbeats: int = 0
    mode: str | None = None
    armed: bool = False
    on_ground: bool = False
    #: position samples the estimate has taken (in order, on the autopilot's clock) so far
    positions: int = 0
    hover_thrust_known: bool = False
    estimate_ready: bool = False
    telemetry_stale: bool = False
    #: the autopilot restarted (its clock went back): what it said, '' if it did not
    autopilot_restarted: str = ""
    position_age_s: float = math.inf
    #: since the older of the newest position and attitude (what makes the telemetry stale)
    telemetry_age_s: float = math.inf
    setpoints_sent: int = 0
    rejected_in_row: int = 0
    rejection: str = ""
    command: CommandState = CommandState.NONE
    command_text: str = ""
    stop_requested: str | None = None
    #: distance (m) to the current leg's target and speed (m/s)
    target_error_m: float = math.inf
    speed_m_s: float = math.inf
    down_m: float = 0.0
    #: the estimated position and velocity (NED, m, m/s; zeros without the position)
    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: the limit that holding station against the estimated disturbance breaks ('' if none)
    envelope_exceeded: str = ""
    #: since the newest valid frame of the autopilot (any message: the link is alive)
    autopilot_age_s: float = math.inf
    tilt_deg: float = 0.0
    #: |p - p*| of the plan being flown (m), and the link's one-way delay estimate (s)
    divergence_m: float = 0.0
    latency_s: float = 0.0
    latency_known: bool = False
    #: the preflight checklist's lines that failed and that are not known yet ("": none), looked
    #: at before arming or engaging (:mod:`etmav.companion.preflight`)
    preflight_failed: str = ""
    preflight_waiting: str = ""
    #: the link's signing: whether it signs, the frames refused for their signature and the
    #: system of the newest of them, and the frames accepted that carried a signature
    signing: bool = False
    bad_signatures: int = 0
    bad_signature_from: int | None = None
    signed_in: int = 0


#: Phases whose rules look at the position (the take-off leg, the ground check at engaging).
NEEDS_POSITION = frozenset(
    {Phase.PRESTREAM, Phase.ARMING, Phase.ENGAGING, Phase.TAKEOFF, Phase.LAUNCH, Phase.FLYING}
)


def command_state(cmd: Command | None) -> CommandState:
    if cmd is None:
        return CommandState.NONE
    if cmd.pending:
        return CommandState.PENDING
    return CommandState.ACCEPTED if cmd.accepted else CommandState.REFUSED


def observe(  # noqa: PLR0913 - one argument per source of the observation
    now: float,
    session: Px4Session,
    tel: VehicleTelemetry,
    setpoints: SetpointCounters,
    command: Command | None,
    stop: str | None,
    *,
    with_position: bool,
    divergence_m: float = 0.0,
    latency_s: float | None = None,
    checklist: Checklist | None = None,
    link: LinkCounters | None = None,
) -> Observation:
    """``checklist``: the preflight checklist as it stands (looked at before arming);
    ``link``: the link's counters (its signing)."""
    v = session.vehicle
    est = tel.estimator
    r22 = est.rot_rows[2][2] if est is not None and tel.ready else 1.0
    kin = _kinematics(tel) if est is not None and tel.ready and with_position else None
    return Observation(
        now=now,
        vehicle_t=tel.vehicle_now(now) if tel.ready else None,
        autopilot=v is not None,
        heartbeat_age_s=session.heartbeat_age(now),
        heartbeats=v.heartbeats if v is not None else 0,
        mode=v.mode if v is not None and v.heartbeats else None,
        armed=v is not None and v.armed,
        on_ground=tel.on_ground,
        positions=est.counters.samples.get("position", 0) if est is not None else 0,
        hover_thrust_known=est is not None,
        estimate_ready=tel.ready,
        telemetry_stale=est is not None and est.is_stale(now),
        autopilot_restarted=_restarted(est),
        position_age_s=est.position_age_s(now) if est is not None else math.inf,
        telemetry_age_s=est.telemetry_age_s(now) if est is not None else math.inf,
        setpoints_sent=setpoints.sent,
        rejected_in_row=setpoints.rejected_in_row,
        rejection=setpoints.last_rejection,
        command=command_state(command),
        command_text=command.describe() if command is not None else "",
        stop_requested=stop,
        autopilot_age_s=session.frame_age(now),
        tilt_deg=math.degrees(math.acos(max(-1.0, min(1.0, r22)))),
        divergence_m=divergence_m,
        latency_s=0.0 if latency_s is None else latency_s,
        latency_known=latency_s is not None,
        **(kin or {}),
        preflight_failed=checklist.brief(Status.FAIL) if checklist is not None else "",
        preflight_waiting=checklist.brief(Status.WAIT) if checklist is not None else "",
        **(_signing(link) if link is not None else {}),
    )


def _restarted(est: StateEstimator | None) -> str:
    went = None if est is None else est.counters.clock_went_back
    if went is None:
        return ""
    return (
        f"its clock went back from {went[0]:.1f} s to {went[1]:.1f} s: the autopilot restarted, "
        "and the state it flew with is gone"
    )


def _signing(link: LinkCounters) -> dict[str, Any]:
    return {
        "signing": link.signing,
        "bad_signatures": link.wire.rejections["bad_signature"],
        "bad_signature_from": link.bad_signature_from,
        "signed_in": link.signed_in,
    }


def _kinematics(tel: VehicleTelemetry) -> dict[str, Any]:
    """The observation's fields that need the position: the target's distance, the speed, the
    position and velocity, and the limit the air breaks (if it does)."""
    est = tel.estimator
    assert est is not None
    st = est.state()
    x, vel, p = st.x, st.vel_ned_m_s, st.pos_ned_m
    envelope = ""
    if tel.hover_thrust is not None:
        lim = tel.cfg.limits
        dist = est.disturbance
        envelope = hold_envelope(
            dist.d,
            tel.hover_thrust,
            lim.max_tilt_rad,
            lim.thrust_norm_min,
            lim.thrust_norm_max,
            dist.k,
        ).exceeded
    return {
        "target_error_m": math.sqrt(float(x[0, 0] ** 2 + x[1, 0] ** 2 + x[2, 0] ** 2)),
        "speed_m_s": math.sqrt(float(vel[0] ** 2 + vel[1] ** 2 + vel[2] ** 2)),
        "down_m": float(p[2]),
        "pos_ned_m": (float(p[0]), float(p[1]), float(p[2])),
        "vel_ned_m_s": (float(vel[0]), float(vel[1]), float(vel[2])),
        "envelope_exceeded": envelope,
    }
