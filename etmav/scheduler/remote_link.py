"""The executor's end of a plan link to a planner in another process (``etmav planner``), over
UDP in the plan link's MAVLink dialect (:mod:`etmav.scheduler.messages`), signed like the
autopilot link when a key is given.

It has the shape of :class:`~etmav.scheduler.plan_link.PlanLink` on the executor's side:
``send_report`` packs and sends at once, ``plans_for_executor`` takes what has arrived; it
never blocks (a planner that is gone costs the setpoint stream nothing: the executor holds with
its own LQR law, :mod:`etmav.companion.executor`). It accounts for every message with its exact
wire bytes, and counts what it refuses by reason.
"""

from __future__ import annotations

import logging
from collections import Counter

from etmav.control.controller import EventReport, Plan
from etmav.mav.transport import UdpTransport
from etmav.mav.url import parse_url
from etmav.scheduler.messages import (
    GainBook,
    PlanDecodeError,
    PlanLinkCodec,
    PlanMessage,
    ReportMessage,
)
from etmav.scheduler.plan_link import LinkAccount

log = logging.getLogger("etmav.scheduler.remote_link")

#: The plan link's own MAVLink ids: the executor speaks as its vehicle's system id with the
#: onboard computer's component (MAV_COMP_ID_ONBOARD_COMPUTER2), the planner as system 250.
EXECUTOR_COMPONENT_ID = 192
PLANNER_SYSTEM_ID = 250
PLANNER_COMPONENT_ID = 1


class RemotePlanLink:
    """``url``: the planner's address (``udpout:HOST:PORT``); ``vehicle``: this vehicle's
    system id, which keys its reports and plans at the planner."""

    def __init__(
        self,
        url: str,
        vehicle: int,
        gains: GainBook,
        *,
        signing: tuple[bytes, int, float] | None = None,
    ) -> None:
        ep = parse_url(url, "--planner")
        if ep.kind != "udpout":
            raise ValueError(f"--planner must be udpout:HOST:PORT (the planner's), got {url!r}")
        self.transport = UdpTransport(ep)
        key, link_id, now = signing if signing is not None else (None, 0, None)
        self.codec = PlanLinkCodec(
            gains, vehicle, EXECUTOR_COMPONENT_ID, key=key, link_id=link_id, now_unix_s=now
        )
        self.vehicle = vehicle
        self.plans = LinkAccount()
        self.reports = LinkAccount()
        self.rejected: Counter[str] = Counter()
        self.url = url

    def fileno(self) -> int:
        return self.transport.fileno()

    def send_report(self, axis: int, report: EventReport) -> None:
        frame = self.codec.pack(ReportMessage(self.vehicle, axis, report))
        if self.transport.write(frame):
            self.reports.add(len(frame))
        else:
            self.rejected["send_failed"] += 1

    def send_plan(self, axis: int, plan: Plan) -> None:
        raise TypeError("the executor's end of a plan link sends no plans")

    def reports_for_planner(self) -> list[tuple[int, EventReport]]:
        return []  # the planner is in another process

    def plans_for_executor(self) -> list[tuple[int, Plan]]:
        """Every plan for this vehicle that has arrived (non-blocking)."""
        out: list[tuple[int, Plan]] = []
        while (data := self.transport.read()) is not None:
            if self.transport.last_sender != self.transport.peer:
                self.rejected["foreign"] += 1
                continue
            try:
                msg = self.codec.unpack(data)
            except PlanDecodeError as exc:
                if not self.rejected[exc.reason]:
                    log.warning("plan link: refused a frame (%s): %s", exc.reason, exc)
                self.rejected[exc.reason] += 1
                continue
            if not isinstance(msg, PlanMessage) or msg.vehicle != self.vehicle:
                self.rejected["not_ours"] += 1
                continue
            self.plans.add(len(data))
            out.append((msg.axis, msg.plan))
        return out

    def close(self) -> None:
        self.transport.close()
