"""The planner as a server: one UDP socket, any number of vehicles' executors (keyed by their
system id and axis), every message across the shared channel model (:mod:`etmav.scheduler.channel`)
and into the accounting.

A vehicle's address is learned from its first valid report and kept: a report of that vehicle
from elsewhere is refused (counted). Reports cross the channel to the planner, plans cross it
back; with no channel model (``ideal``) both go at once. Nothing here blocks on a vehicle.

Signed, every vehicle's plan link has its own key (``etmav keygen --plan``): a frame is checked
with the key of the system id its header names, and its report must be that vehicle's own; each
vehicle's plans are signed with its key. A companion holding its own plan key therefore cannot
report for another vehicle, and a plan meant for one vehicle fails its signature at another.
"""

from __future__ import annotations

import csv
import json
import logging
import resource
import select
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from etmav.companion.planner import AxisPlanner
from etmav.core.clock import Clock
from etmav.core.daemon_config import DaemonConfig
from etmav.core.files import write_text_atomic
from etmav.mav.transport import UdpTransport
from etmav.mav.url import parse_url
from etmav.scheduler.channel import PLAN, REPORT, Channel, ChannelConfig, Message
from etmav.scheduler.messages import (
    GainBook,
    PlanDecodeError,
    PlanLinkCodec,
    PlanMessage,
    ReportMessage,
)
from etmav.scheduler.remote_link import PLANNER_COMPONENT_ID, PLANNER_SYSTEM_ID

log = logging.getLogger("etmav.planner")

MESSAGE_COLUMNS = (
    "kind",
    "link",
    "direction",
    "vehicle",
    "axis",
    "enqueued_s",
    "sent_s",
    "delivered_s",
    "queue_delay_s",
    "fate",
    "wire_bytes",
)
FLUSH_S = 1.0


@dataclass
class Totals:
    messages: int = 0
    bytes: int = 0
    lost: int = 0
    dropped: int = 0
    max_queue_delay_s: float = 0.0


@dataclass
class _Vehicle:
    planner: AxisPlanner
    address: tuple[str, int]
    totals: dict[str, Totals] = field(default_factory=lambda: {PLAN: Totals(), REPORT: Totals()})


class PlannerServer:
    """``names``: vehicle system id -> name, for the per-vehicle message files."""

    def __init__(
        self,
        cfg: DaemonConfig,
        listen: str,
        clock: Clock,
        out_dir: Path,
        *,
        channel: ChannelConfig | None = None,
        signing: dict[int, tuple[bytes, int, float]] | None = None,
        names: dict[int, str] | None = None,
    ) -> None:
        """``signing``: per vehicle system id, its plan link's key, this end's link id and the
        signing clock's start (Unix s); a vehicle not in it is refused. None: unsigned."""
        ep = parse_url(listen, "--listen")
        if ep.kind != "udpin":
            raise ValueError(f"--listen must be udpin:HOST:PORT, got {listen!r}")
        self.cfg, self.clock, self.out = cfg, clock, out_dir
        self.transport = UdpTransport(ep)
        gains = GainBook.for_controller(cfg.controller)
        self._codecs: dict[int, PlanLinkCodec] = {}
        self._unsigned: PlanLinkCodec | None = None
        if signing is None:
            self._unsigned = PlanLinkCodec(gains, PLANNER_SYSTEM_ID, PLANNER_COMPONENT_ID)
        else:
            for vehicle, (key, link_id, now) in signing.items():
                self._codecs[vehicle] = PlanLinkCodec(
                    gains,
                    PLANNER_SYSTEM_ID,
                    PLANNER_COMPONENT_ID,
                    key=key,
                    link_id=link_id,
                    now_unix_s=now,
                )
        self.channel = Channel(channel) if channel is not None else None
        self.ideal = Channel(ChannelConfig(capacity_bytes_s=1e12, latency_s=0.0))
        self.vehicles: dict[int, _Vehicle] = {}
        self.rejected: Counter[str] = Counter()
        self.names = names or {}
        out_dir.mkdir(parents=True, exist_ok=True)
        self._files: dict[str, tuple[TextIO, Any]] = {}
        self._next_flush = 0.0
        self.stop = False

    @property
    def port(self) -> int:
        return self.transport.local_port

    # -- the loop -------------------------------------------------------------------------------
    def run(self) -> None:
        try:
            while not self.stop:
                self.step()
        finally:
            self.close()

    def step(self) -> None:
        now = self.clock.now()
        ch = self.channel or self.ideal
        wait = min(max(ch.next_event_s() - now, 0.0), 0.05)
        readable, _, _ = select.select([self.transport], [], [], wait)
        if readable:
            while (data := self.transport.read()) is not None:
                self._datagram(data, self.clock.now())
        now = self.clock.now()
        for msg in ch.deliver(now):
            self._delivered(msg, now)
        self._account(ch.finished())
        if now >= self._next_flush:
            self._next_flush = now + FLUSH_S
            self._flush()

    def codec(self, vehicle: int) -> PlanLinkCodec | None:
        """The codec of ``vehicle``'s plan link (None: a signed planner has no key for it)."""
        return self._unsigned if self._unsigned is not None else self._codecs.get(vehicle)

    def _datagram(self, data: bytes, now: float) -> None:
        sender = self.transport.last_sender
        claimed = sender_system(data)
        codec = self._unsigned or (None if claimed is None else self._codecs.get(claimed))
        if codec is None:
            self._refuse("unknown_vehicle", sender, f"no plan-link key for system {claimed}")
            return
        try:
            msg = codec.unpack(data)
        except PlanDecodeError as exc:
            self._refuse(exc.reason, sender, str(exc))
            return
        if not isinstance(msg, ReportMessage) or sender is None:
            self.rejected["not_a_report"] += 1
            return
        if msg.vehicle != claimed:  # a report for another vehicle than the sender's own
            self.rejected["not_its_own"] += 1
            return
        v = self.vehicles.get(msg.vehicle)
        if v is None:
            v = self.vehicles[msg.vehicle] = _Vehicle(AxisPlanner(self.cfg), sender)
            log.info("vehicle %d at %s:%d", msg.vehicle, *sender)
        elif v.address != sender:
            self.rejected["foreign"] += 1  # another address claims the vehicle: not believed
            return
        ch = self.channel or self.ideal
        ch.submit(Message(REPORT, msg.vehicle, msg.axis, len(data), msg.report, now))

    def _refuse(self, reason: str, sender: tuple[str, int] | None, detail: str) -> None:
        if not self.rejected[reason]:
            log.warning("refused a frame from %s (%s): %s", sender, reason, detail)
        self.rejected[reason] += 1

    def _delivered(self, msg: Message, now: float) -> None:
        v = self.vehicles[msg.vehicle]
        if msg.kind == REPORT:
            report = msg.payload
            plan = v.planner.plan(msg.axis, report.t, np.asarray(report.x), report.reason)
            codec = self.codec(msg.vehicle)
            assert codec is not None  # its report was accepted with it
            frame = codec.pack(PlanMessage(msg.vehicle, msg.axis, plan))
            reply = Message(PLAN, msg.vehicle, msg.axis, len(frame), frame, now)
            (self.channel or self.ideal).submit(reply)
        elif not self.transport.write_to(msg.payload, v.address):
            self.rejected["send_failed"] += 1

    # -- the accounting -------------------------------------------------------------------------
    def _account(self, done: list[Message]) -> None:
        for m in done:
            v = self.vehicles[m.vehicle]
            t = v.totals[m.kind]
            t.messages += 1
            t.bytes += m.wire_bytes
            t.lost += m.fate == "lost"
            t.dropped += m.fate == "dropped"
            delay = m.queue_delay_s
            if delay is not None:
                t.max_queue_delay_s = max(t.max_queue_delay_s, delay)
            row = _row(m)
            name = self.names.get(m.vehicle, f"vehicle{m.vehicle}")
            for file in ("messages", f"{name}_messages"):
                self._writer(file).writerow(row)

    def _writer(self, name: str) -> Any:
        if name not in self._files:
            f = open(self.out / f"{name}.csv", "w", newline="")  # noqa: SIM115 - closed in close()
            w = csv.writer(f)
            w.writerow(MESSAGE_COLUMNS)
            self._files[name] = (f, w)
        return self._files[name][1]

    def summary(self) -> dict[str, Any]:
        per = {
            self.names.get(k, f"vehicle{k}"): {kind: asdict(t) for kind, t in v.totals.items()}
            for k, v in sorted(self.vehicles.items())
        }
        return {
            "channel": asdict(self.channel.cfg) if self.channel is not None else "ideal",
            "vehicles": per,
            "rejected": dict(self.rejected),
            # this process's own CPU time so far (user + system: the solves, the channel, the
            # accounting), for the cost of a controller beside its messages
            "cpu_s": _cpu_s(),
        }

    def _flush(self) -> None:
        for f, _ in self._files.values():
            f.flush()
        write_text_atomic(self.out / "planner.json", json.dumps(self.summary(), indent=1) + "\n")

    def close(self) -> None:
        ch = self.channel or self.ideal
        self._account(ch.finished())
        self._flush()
        for f, _ in self._files.values():
            f.close()
        self.transport.close()


#: MAVLink 2's start-of-frame byte, and where its header holds the sender's system id.
MAVLINK2_MAGIC = 0xFD
SYSTEM_ID_OFFSET = 5


def sender_system(frame: bytes) -> int | None:
    """The system id a MAVLink 2 frame's header names (unverified: the key it selects does the
    verifying), None if it is no MAVLink 2 frame."""
    if len(frame) <= SYSTEM_ID_OFFSET or frame[0] != MAVLINK2_MAGIC:
        return None
    return frame[SYSTEM_ID_OFFSET]


def _cpu_s() -> float:
    """User and system CPU seconds of this process (its own resource usage)."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return float(ru.ru_utime + ru.ru_stime)


def _row(m: Message) -> list[Any]:
    direction = "down" if m.kind == PLAN else "up"
    delay = m.queue_delay_s
    return [
        m.kind,
        "plan",
        direction,
        m.vehicle,
        m.axis,
        f"{m.enqueued_s:.6f}",
        "" if m.sent_s is None else f"{m.sent_s:.6f}",
        "" if m.delivered_s is None else f"{m.delivered_s:.6f}",
        "" if delay is None else f"{delay:.6f}",
        m.fate,
        m.wire_bytes,
    ]
