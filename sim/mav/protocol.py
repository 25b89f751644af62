"""What the MAVLink protocol handlers of one vehicle share: the shape of a handler and of the
reply function the endpoint gives them, and PX4's rule for which messages are meant for us."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from etmav.mav.wire import MessageSpec
from sim.counts import Counts
from sim.mav.link import Link

MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ALL = 0

#: ``send(link, spec, {field: value}, now_s)``: fields by name (arrays as sequences)
Send = Callable[[Link, MessageSpec, Mapping[str, Any], float], None]
#: ``handler(link, message, now_s)``
Handler = Callable[[Link, Any, float], None]


def for_us(target_system: int, target_component: int, system_id: int) -> bool:
    """PX4's test for setpoints, parameters and missions: our system or broadcast (0), the
    autopilot component or all (0)."""
    return target_system in (0, system_id) and target_component in (
        MAV_COMP_ID_ALL,
        MAV_COMP_ID_AUTOPILOT1,
    )


@dataclass(frozen=True)
class ProtocolContext:
    """What every protocol handler of one vehicle is given: its system id and name, the reply
    function, and the endpoint's counters."""

    system_id: int
    name: str
    send: Send
    counters: Counts


class ProtocolHandler:
    """Base of the protocol handlers: the shared context, read through properties."""

    def __init__(self, ctx: ProtocolContext) -> None:
        self.ctx = ctx

    @property
    def system_id(self) -> int:
        return self.ctx.system_id

    @property
    def name(self) -> str:
        return self.ctx.name

    @property
    def counters(self) -> Counts:
        return self.ctx.counters

    def send(self, link: Link, spec: MessageSpec, fields: Mapping[str, Any], now_s: float) -> None:
        self.ctx.send(link, spec, fields, now_s)
