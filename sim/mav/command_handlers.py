"""COMMAND_LONG / COMMAND_INT as PX4's ``MavlinkReceiver::handle_message_command_both`` takes
them: who a command is for, what the mavlink module answers itself (message intervals, message
requests, capabilities, protocol version, home), and what goes to the commander.

* Target (``evaluate_target_ok``): our system id and the autopilot component or 0; for
  REQUEST_AUTOPILOT_CAPABILITIES and REQUEST_PROTOCOL_VERSION also system 0 and any component.
  A command for another component or system is answered COMMAND_ACK FAILED (PX4 without
  forwarding), never silently dropped.
* A command from our own system and component is ignored ("ignoring CMD with same SYS/COMP ID").
* COMMAND_INT's x and y become params 5 and 6 divided by 1e7 (degrees), as PX4 does.
* Every other command goes to the commander and is ACK'd with its result, at once.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from typing import Any

from etmav.mav.wire import spec as codec
from sim.actuator import StateView
from sim.commander import Commander
from sim.mav.link import Link
from sim.mav.protocol import (
    MAV_COMP_ID_ALL,
    MAV_COMP_ID_AUTOPILOT1,
    Handler,
    ProtocolContext,
    ProtocolHandler,
)
from sim.mav.telemetry import Telemetry
from sim.modes import MAV_RESULT_ACCEPTED, MAV_RESULT_DENIED, MAV_RESULT_FAILED

log = logging.getLogger("sim.mavlink")

MAV_CMD_REQUEST_PROTOCOL_VERSION = 519
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MSG_ID_AUTOPILOT_VERSION = 148
MSG_ID_HOME_POSITION = 242
MSG_ID_PROTOCOL_VERSION = 300
MAX_MSG_ID = 16777215
#: Commands any component of our system (or a broadcast) may be sent (PX4's evaluate_target_ok).
ANY_COMPONENT_COMMANDS = frozenset(
    {MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, MAV_CMD_REQUEST_PROTOCOL_VERSION}
)

C_COMMAND_ACK = codec("COMMAND_ACK")
C_MESSAGE_INTERVAL = codec("MESSAGE_INTERVAL")
HEARTBEAT_ID = codec("HEARTBEAT").msg_id


def target_ok(command: int, target_system: int, target_component: int, system_id: int) -> bool:
    if command in ANY_COMPONENT_COMMANDS:
        return target_system in (0, system_id)
    return target_system == system_id and target_component in (
        MAV_COMP_ID_AUTOPILOT1,
        MAV_COMP_ID_ALL,
    )


def msg_id_param(x: float) -> int | None:
    """A message id from a command's float param, rounded as PX4 does ((int)(x + 0.5f))."""
    if not math.isfinite(x):
        return None
    v = int(x + 0.5)
    return v if 0 <= v <= MAX_MSG_ID else None


class CommandHandler(ProtocolHandler):
    """COMMAND_LONG and COMMAND_INT of one vehicle."""

    def __init__(
        self,
        ctx: ProtocolContext,
        *,
        commander: Commander,
        telemetry: Telemetry,
        state: Callable[[], StateView],
        send_built: Callable[[Link, Any, Sequence[Any], float], None],
    ) -> None:
        super().__init__(ctx)
        self.commander = commander
        self.telemetry = telemetry
        self.state = state
        self.send_built = send_built

    def handlers(self) -> dict[str, Handler]:
        return {"COMMAND_LONG": self.on_command_long, "COMMAND_INT": self.on_command_int}

    def on_command_long(self, link: Link, msg: Any, now_s: float) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, p, now_s, None)

    def on_command_int(self, link: Link, msg: Any, now_s: float) -> None:
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        self._command(link, msg, p, now_s, msg.frame)

    def ack(self, link: Link, msg: Any, command: int, result: int, now_s: float) -> None:
        fields = {"command": command & 0xFFFF, "result": result, "progress": 0}
        fields |= {"result_param2": 0}
        fields |= {"target_system": msg.get_srcSystem(), "target_component": msg.get_srcComponent()}
        self.send(link, C_COMMAND_ACK, fields, now_s)

    def _command(
        self, link: Link, msg: Any, p: Sequence[float], now_s: float, frame: int | None
    ) -> None:
        command = msg.command
        if not target_ok(command, msg.target_system, msg.target_component, self.system_id):
            self.counters.add("rx_foreign")
            self.ack(link, msg, command, MAV_RESULT_FAILED, now_s)
            return
        if (
            msg.get_srcSystem() == self.system_id
            and msg.get_srcComponent() == MAV_COMP_ID_AUTOPILOT1
        ):
            self.counters.add("rx_own_commands")
            return
        self.counters.add("rx_commands")
        local = self._local(command)
        if local is not None:
            result = local(link, p, now_s)
        else:
            result = self.commander.handle_command(
                command, p, now_s, self.state(), frame=frame
            ).result
        self.ack(link, msg, command, result, now_s)

    def _local(self, command: int) -> Callable[[Link, Sequence[float], float], int] | None:
        return {
            MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
            MAV_CMD_REQUEST_MESSAGE: self._request_message,
            MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda lk, p, t: self._send_message(
                lk, MSG_ID_AUTOPILOT_VERSION, t
            ),
            MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda lk, p, t: self._send_message(
                lk, MSG_ID_PROTOCOL_VERSION, t
            ),
            MAV_CMD_GET_HOME_POSITION: lambda lk, p, t: self._send_message(
                lk, MSG_ID_HOME_POSITION, t
            ),
        }.get(command)

    def _send_message(self, link: Link, msg_id: int, now_s: float) -> int:
        builder = self.telemetry.builders.get(msg_id)
        if builder is None:
            return MAV_RESULT_DENIED  # PX4: no stream of that message
        spec, args = builder(self.state(), now_s)  # type: ignore[arg-type]
        self.send_built(link, spec, args, now_s)
        return MAV_RESULT_ACCEPTED

    def _set_message_interval(self, link: Link, p: Sequence[float], now_s: float) -> int:
        """PX4's rules: HEARTBEAT fixed, unknown streams and a non-zero param 3, 4 or 7 (response
        target, which PX4 does not support) FAILED; interval < 0 (or -inf) off, 0 or NaN the
        default, > 0 (+inf: off) that interval in microseconds."""
        msg_id = msg_id_param(p[0])
        interval = p[1]
        if msg_id is None or msg_id == HEARTBEAT_ID or not link.streams.known(msg_id):
            return MAV_RESULT_FAILED
        if any(math.isfinite(p[i]) and int(p[i] + 0.5) != 0 for i in (2, 3, 6)):
            return MAV_RESULT_FAILED
        if math.isnan(interval) or abs(interval) <= 1e-5:
            interval = 0.0
        elif interval < 0 or math.isinf(interval):
            interval = -1.0
        link.streams.set_interval(msg_id, interval, now_s)
        log.debug("%s: %s interval of %d -> %g us", self.name, link.name, msg_id, interval)
        return MAV_RESULT_ACCEPTED

    def _get_message_interval(self, link: Link, p: Sequence[float], now_s: float) -> int:
        msg_id = msg_id_param(p[0])
        if msg_id is None:
            return MAV_RESULT_DENIED
        if link.streams.known(msg_id):
            iv = link.streams.interval_s(msg_id)
            interval_us = round(iv * 1e6) if iv > 0 else -1
        else:
            interval_us = 0  # MAVLink: 0 = not available
        self.send(
            link, C_MESSAGE_INTERVAL, {"message_id": msg_id, "interval_us": interval_us}, now_s
        )
        return MAV_RESULT_ACCEPTED

    def _request_message(self, link: Link, p: Sequence[float], now_s: float) -> int:
        msg_id = msg_id_param(p[0])
        if msg_id is None:
            return MAV_RESULT_DENIED
        return self._send_message(link, msg_id, now_s)
