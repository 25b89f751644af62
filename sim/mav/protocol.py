"""What the MAVLink protocol handlers of one vehicle share: the shape of a handler and of the
reply function the endpoint gives them, and PX4's rule for which messages are meant for us."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from etmav.mav.wire import MessageSpec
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
