"""The mission protocol, as PX4's ``MavlinkMissionManager`` speaks it, for missions, geofences and
rally points (the last two are stored and served back; nothing acts on them).

Upload: MISSION_COUNT -> the vehicle asks for each item with MISSION_REQUEST_INT -> MISSION_ITEM_INT
(or MISSION_ITEM) -> after the last one MISSION_ACK ACCEPTED, and the stored list is replaced.
Each item is checked as PX4 checks it (:func:`sim.mission.check_item`); a refusal ends the
transfer with that MISSION_ACK result. A count above what PX4 stores is NO_SPACE; a count of 0
clears the list. A repeated previous item is answered by asking again for the expected one; an
item out of order ends the transfer with INVALID_SEQUENCE; a transfer idle for
:data:`TRANSFER_TIMEOUT_S` is dropped (PX4's protocol time-out). MISSION_WRITE_PARTIAL_LIST
replaces the items ``start..end`` of the stored list the same way (MAVLink's partial upload).

Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT / MISSION_REQUEST n ->
MISSION_ITEM_INT / MISSION_ITEM n (a request beyond the list: MISSION_ACK INVALID_SEQUENCE).

MISSION_CLEAR_ALL -> MISSION_ACK ACCEPTED. MISSION_SET_CURRENT -> MISSION_CURRENT.

One transfer at a time per link (PX4 runs one mission manager per mavlink instance); another
sender's MISSION_COUNT during a transfer is DENIED.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from etmav.mav.wire import spec as codec
from sim.mav.link import Link
from sim.mav.protocol import Handler, ProtocolContext, ProtocolHandler, for_us
from sim.mission import (
    GLOBAL_FRAMES,
    MAV_MISSION_ACCEPTED,
    MAV_MISSION_DENIED,
    MAV_MISSION_ERROR,
    MAV_MISSION_INVALID_SEQUENCE,
    MAV_MISSION_NO_SPACE,
    MAV_MISSION_TYPE_MISSION,
    MAX_ITEMS,
    MISSION_TYPES,
    MissionItem,
    MissionStore,
    check_item,
    from_float_item,
)

log = logging.getLogger("sim.mavlink")

TRANSFER_TIMEOUT_S = 5.0  # PX4's MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT

C_MISSION_COUNT = codec("MISSION_COUNT")
C_MISSION_REQUEST_INT = codec("MISSION_REQUEST_INT")
C_MISSION_ITEM_INT = codec("MISSION_ITEM_INT")
C_MISSION_ITEM = codec("MISSION_ITEM")
C_MISSION_ACK = codec("MISSION_ACK")


@dataclass
class _Upload:
    partner: tuple[int, int]
    mission_type: int
    start: int  # 0, or a partial upload's first index
    end: int  # one past the last index
    last_s: float
    items: list[MissionItem] = field(default_factory=list)

    @property
    def expected(self) -> int:
        return self.start + len(self.items)


class MissionProtocol(ProtocolHandler):
    """Upload, download, clear and set-current of one link's mission manager."""

    def __init__(self, ctx: ProtocolContext, store: MissionStore) -> None:
        super().__init__(ctx)
        self.store = store
        self._uploads: dict[str, _Upload] = {}  # by link name
        self._last_done: dict[str, tuple[tuple[int, int], int, int]] = {}  # re-ack a lost ACK

    def handlers(self) -> dict[str, Handler]:
        return {
            "MISSION_REQUEST_LIST": self.on_request_list,
            "MISSION_REQUEST_INT": self.on_request,
            "MISSION_REQUEST": self.on_request,
            "MISSION_COUNT": self.on_count,
            "MISSION_WRITE_PARTIAL_LIST": self.on_partial,
            "MISSION_ITEM_INT": self.on_item,
            "MISSION_ITEM": self.on_item,
            "MISSION_CLEAR_ALL": self.on_clear,
            "MISSION_SET_CURRENT": self.on_set_current,
            "MISSION_ACK": self.on_ack,
        }

    # -- helpers -------------------------------------------------------------------------------
    def _for_us(self, msg: Any) -> bool:
        ok = for_us(msg.target_system, msg.target_component, self.system_id)
        if not ok:
            self.counters.add("rx_foreign")
        return ok

    @staticmethod
    def _sender(msg: Any) -> tuple[int, int]:
        return msg.get_srcSystem(), msg.get_srcComponent()

    @staticmethod
    def _type(msg: Any) -> int:
        return int(getattr(msg, "mission_type", MAV_MISSION_TYPE_MISSION))

    def _ack(
        self, link: Link, to: tuple[int, int], result: int, mission_type: int, now: float
    ) -> None:
        fields = {"target_system": to[0], "target_component": to[1], "type": result}
        self.send(link, C_MISSION_ACK, {**fields, "mission_type": mission_type}, now)

    def _request(self, link: Link, up: _Upload, now: float) -> None:
        fields = {"target_system": up.partner[0], "target_component": up.partner[1]}
        fields |= {"seq": up.expected, "mission_type": up.mission_type}
        self.send(link, C_MISSION_REQUEST_INT, fields, now)

    def expire(self, now_s: float) -> None:
        """Drop transfers idle for longer than PX4's protocol time-out."""
        for name, up in list(self._uploads.items()):
            if now_s - up.last_s > TRANSFER_TIMEOUT_S:
                log.info(
                    "%s: %s link: mission upload timed out at item %d", self.name, name, up.expected
                )
                self.counters.add("mission_upload_timeouts")
                del self._uploads[name]

    # -- download ------------------------------------------------------------------------------
    def on_request_list(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        t = self._type(msg)
        to = self._sender(msg)
        fields = {"target_system": to[0], "target_component": to[1], "mission_type": t}
        self.send(link, C_MISSION_COUNT, {**fields, "count": len(self.store.items(t))}, now_s)

    def on_request(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        t = self._type(msg)
        items = self.store.items(t)
        to = self._sender(msg)
        if not 0 <= msg.seq < len(items):
            self._ack(link, to, MAV_MISSION_INVALID_SEQUENCE, t, now_s)
            return
        it = items[msg.seq]
        current = 1 if t == MAV_MISSION_TYPE_MISSION and it.seq == self.store.current_seq else 0
        fields: dict[str, Any] = {
            "target_system": to[0],
            "target_component": to[1],
            "seq": it.seq,
            "frame": it.frame,
            "command": it.command,
            "current": current,
            "autocontinue": it.autocontinue,
            "param1": it.param1,
            "param2": it.param2,
            "param3": it.param3,
            "param4": it.param4,
            "x": it.x,
            "y": it.y,
            "z": it.z,
            "mission_type": t,
        }
        if msg.get_type() == "MISSION_REQUEST_INT":
            self.send(link, C_MISSION_ITEM_INT, fields, now_s)
        else:
            scale = 1e-7 if it.frame in GLOBAL_FRAMES else 1.0
            fields |= {"x": it.x * scale, "y": it.y * scale}
            self.send(link, C_MISSION_ITEM, fields, now_s)

    def on_ack(self, link: Link, msg: Any, now_s: float) -> None:
        """The end of a download (nothing to do) or a client cancelling an upload."""
        if self._for_us(msg) and msg.type != MAV_MISSION_ACCEPTED:
            self._uploads.pop(link.name, None)

    # -- upload --------------------------------------------------------------------------------
    def _begin(self, link: Link, msg: Any, start: int, end: int, now_s: float) -> None:
        t = self._type(msg)
        to = self._sender(msg)
        busy = self._uploads.get(link.name)
        if busy is not None and busy.partner != to and now_s - busy.last_s <= TRANSFER_TIMEOUT_S:
            self._ack(link, to, MAV_MISSION_DENIED, t, now_s)
            return
        up = _Upload(to, t, start, end, now_s)
        self._uploads[link.name] = up
        self._request(link, up, now_s)

    def on_count(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        t = self._type(msg)
        to = self._sender(msg)
        if t not in MISSION_TYPES:
            self._ack(link, to, MAV_MISSION_ERROR, t, now_s)
            return
        if msg.count > MAX_ITEMS[t]:
            self._ack(link, to, MAV_MISSION_NO_SPACE, t, now_s)
            return
        if msg.count == 0:
            self._uploads.pop(link.name, None)
            self.store.replace(t, ())
            self._ack(link, to, MAV_MISSION_ACCEPTED, t, now_s)
            return
        self._begin(link, msg, 0, msg.count, now_s)

    def on_partial(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        t = self._type(msg)
        n = len(self.store.items(t))
        end = n - 1 if msg.end_index == -1 else msg.end_index
        if t not in MISSION_TYPES or not 0 <= msg.start_index <= end < n:
            self._ack(link, self._sender(msg), MAV_MISSION_ERROR, t, now_s)
            return
        self._begin(link, msg, msg.start_index, end + 1, now_s)

    def on_item(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        up = self._uploads.get(link.name)
        to = self._sender(msg)
        t = self._type(msg)
        if up is None or up.partner != to or up.mission_type != t:
            done = self._last_done.get(link.name)
            if done is not None and done == (to, t, msg.seq):
                self._ack(link, to, MAV_MISSION_ACCEPTED, t, now_s)  # our ACK was lost
            else:
                self._ack(link, to, MAV_MISSION_ERROR, t, now_s)
            return
        if msg.seq != up.expected:
            if msg.seq == up.expected - 1:
                self._request(link, up, now_s)  # a repeat: ask again for the next one
            else:
                del self._uploads[link.name]
                self._ack(link, to, MAV_MISSION_INVALID_SEQUENCE, t, now_s)
            return
        item = self._item(msg, t)
        result = check_item(item)
        if result != MAV_MISSION_ACCEPTED:
            del self._uploads[link.name]
            self._ack(link, to, result, t, now_s)
            return
        up.items.append(item)
        up.last_s = now_s
        if up.expected < up.end:
            self._request(link, up, now_s)
            return
        del self._uploads[link.name]
        if up.start == 0 and up.end == len(up.items):
            self.store.replace(t, tuple(up.items))
        else:
            self.store.replace_range(t, up.start, tuple(up.items))
        self._last_done[link.name] = (to, t, msg.seq)
        log.info("%s: %d mission items of type %d stored", self.name, len(up.items), t)
        self._ack(link, to, MAV_MISSION_ACCEPTED, t, now_s)

    @staticmethod
    def _item(msg: Any, t: int) -> MissionItem:
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        if msg.get_type() == "MISSION_ITEM_INT":
            z = float(msg.z)
            return MissionItem(
                msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, *params,
                int(msg.x), int(msg.y), z, t,
            )  # fmt: skip
        xyz = (float(msg.x), float(msg.y), float(msg.z))
        return from_float_item(
            msg.seq, msg.frame, msg.command, msg.current, msg.autocontinue, params, xyz, t
        )

    # -- clear and current -----------------------------------------------------------------------
    def on_clear(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._for_us(msg):
            return
        t = self._type(msg)
        self._uploads.pop(link.name, None)
        self.store.clear(t)
        self._ack(link, self._sender(msg), MAV_MISSION_ACCEPTED, t, now_s)

    def on_set_current(self, link: Link, msg: Any, now_s: float) -> None:
        """The endpoint sends MISSION_CURRENT when the current item changes."""
        if self._for_us(msg) and not self.store.set_current(msg.seq):
            self.counters.add("rx_mission_bad_current")
            log.info("%s: MISSION_SET_CURRENT %d: no such item", self.name, msg.seq)
