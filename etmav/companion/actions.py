"""What the flight state machine asks for: small frozen values, carried out in order by the
shell (:meth:`etmav.companion.daemon.Daemon._do`: the session's) and by the vehicle's parts
(:meth:`etmav.companion.parts.VehicleParts.carry_out`: the stream's, the record's, the legs')."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RequestStreams:
    """Ask for the telemetry rates the daemon needs (and turn unused streams off)."""


@dataclass(frozen=True)
class RequestParam:
    name: str


@dataclass(frozen=True)
class StartStream:
    """Start the setpoint stream (and take the current heading as the one to hold)."""


@dataclass(frozen=True)
class StopStream:
    pass


@dataclass(frozen=True)
class Arm:
    pass


@dataclass(frozen=True)
class SetMode:
    mode: str
    #: the command that ends the flight: the shell retries it until answered
    final: bool = False


@dataclass(frozen=True)
class FlyTo:
    """Plan from the current state to ``target_ned_m`` (the take-off leg)."""

    target_ned_m: tuple[float, float, float]


@dataclass(frozen=True)
class Launch:
    """Fly into the scenario's initial state along the launch quintic."""


@dataclass(frozen=True)
class StartScenario:
    """t = 0 of the scenario: plan to the target from the state now."""


@dataclass(frozen=True)
class RecordFinal:
    """Record the final state (once)."""


@dataclass(frozen=True)
class ConfirmHeartbeat:
    """Ask the autopilot for a heartbeat now (MAV_CMD_REQUEST_MESSAGE): one heartbeat said the
    vehicle left OFFBOARD or disarmed, and one datagram does not end a flight."""


@dataclass(frozen=True)
class Failsafe:
    kind: str
    detail: str
    phase: str


Action = (
    RequestStreams
    | RequestParam
    | StartStream
    | StopStream
    | Arm
    | SetMode
    | FlyTo
    | Launch
    | StartScenario
    | RecordFinal
    | ConfirmHeartbeat
    | Failsafe
)
