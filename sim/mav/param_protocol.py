"""The parameter protocol as PX4's ``MavlinkParametersManager`` answers it.

* PARAM_REQUEST_LIST: every parameter as PARAM_VALUE (index order = sorted names, as PX4), then
  ``_HASH_CHECK``: a PARAM_VALUE of type UINT32 and index -1 whose value is a CRC-32 over every
  name and value, which ground stations (QGC) use to validate a cached copy;
* PARAM_REQUEST_READ by index or by name (``_HASH_CHECK`` too);
* PARAM_SET: the value set and echoed; a value the simulator refuses (out of its range, not an
  integer for an INT32) is answered with PARAM_ERROR VALUE_OUT_OF_RANGE and the value in force;
* an unknown name or index: PARAM_ERROR DOES_NOT_EXIST (PX4's newer parameter manager; before it
  PX4 stayed silent and clients waited for their time-out).

INT32 values travel byte-wise in the float field (PX4's encoding), so raw bytes are packed.
"""

from __future__ import annotations

import dataclasses
import logging
import struct
import zlib
from collections.abc import Callable
from typing import Any

from etmav.mav.wire import frame_payload
from etmav.mav.wire import spec as codec
from sim.mav.link import Link
from sim.mav.protocol import Handler, ProtocolContext, ProtocolHandler, for_us
from sim.params import (
    ParamError,
    ParamStore,
    decode_param_id,
    encode_param_id,
    from_wire,
    wire_value,
)

log = logging.getLogger("sim.mavlink")

HASH_PARAM = "_HASH_CHECK"
MAV_PARAM_TYPE_UINT32 = 5
MAV_PARAM_ERROR_DOES_NOT_EXIST = 1
MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE = 2
HASH_INDEX = 0xFFFF  # -1 as PARAM_VALUE's uint16 param_index

# PARAM_VALUE with the value as raw bytes (PX4's byte-wise INT32 encoding survives untouched)
PARAM_VALUE_RAW = dataclasses.replace(codec("PARAM_VALUE"), packer=struct.Struct("<4sHH16sB"))
C_PARAM_ERROR = codec("PARAM_ERROR")
_PARAM_SET_LEN = codec("PARAM_SET").packer.size


def param_hash(params: ParamStore) -> int:
    """CRC-32 over every parameter's name and wire value, in index order."""
    crc = 0
    for name in params.names:
        crc = zlib.crc32(name.encode("ascii") + wire_value(params, name), crc)
    return crc


class ParamProtocol(ProtocolHandler):
    """PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET of one vehicle."""

    def __init__(
        self, ctx: ProtocolContext, params: ParamStore, current_frame: Callable[[], bytes]
    ) -> None:
        super().__init__(ctx)
        self.params = params
        self.current_frame = current_frame

    def handlers(self) -> dict[str, Handler]:
        return {
            "PARAM_REQUEST_LIST": self.on_request_list,
            "PARAM_REQUEST_READ": self.on_request_read,
            "PARAM_SET": self.on_set,
        }

    def _value(self, link: Link, name: str, now_s: float) -> None:
        ps = self.params
        fields = {
            "param_value": wire_value(ps, name),
            "param_count": len(ps),
            "param_index": ps.index(name),
            "param_id": encode_param_id(name),
            "param_type": ps.spec(name).mav_type,
        }
        self.send(link, PARAM_VALUE_RAW, fields, now_s)

    def _hash(self, link: Link, now_s: float) -> None:
        fields = {
            "param_value": struct.pack("<I", param_hash(self.params)),
            "param_count": len(self.params),
            "param_index": HASH_INDEX,
            "param_id": encode_param_id(HASH_PARAM),
            "param_type": MAV_PARAM_TYPE_UINT32,
        }
        self.send(link, PARAM_VALUE_RAW, fields, now_s)

    def _error(
        self, link: Link, msg: Any, param_id: str, index: int, error: int, now_s: float
    ) -> None:
        fields = {
            "target_system": msg.get_srcSystem(),
            "target_component": msg.get_srcComponent(),
            "param_id": encode_param_id(param_id),
            "param_index": index,
            "error": error,
        }
        self.send(link, C_PARAM_ERROR, fields, now_s)

    def on_request_list(self, link: Link, msg: Any, now_s: float) -> None:
        if not for_us(msg.target_system, msg.target_component, self.system_id):
            self.counters.add("rx_foreign")
            return
        for name in self.params.names:
            self._value(link, name, now_s)
        self._hash(link, now_s)

    def on_request_read(self, link: Link, msg: Any, now_s: float) -> None:
        if not for_us(msg.target_system, msg.target_component, self.system_id):
            self.counters.add("rx_foreign")
            return
        index = msg.param_index
        requested = decode_param_id(msg.param_id)
        if index < 0 and requested == HASH_PARAM:
            self._hash(link, now_s)
            return
        name = self.params.name_at(index) if index >= 0 else requested
        if name is None or name not in self.params:
            self.counters.add("rx_param_unknown")
            self._error(link, msg, requested, index, MAV_PARAM_ERROR_DOES_NOT_EXIST, now_s)
            return
        self._value(link, name, now_s)

    def on_set(self, link: Link, msg: Any, now_s: float) -> None:
        if not for_us(msg.target_system, msg.target_component, self.system_id):
            self.counters.add("rx_foreign")
            return
        name = decode_param_id(msg.param_id)
        if name not in self.params:
            self.counters.add("rx_param_unknown")
            self._error(link, msg, name, -1, MAV_PARAM_ERROR_DOES_NOT_EXIST, now_s)
            return
        raw = frame_payload(self.current_frame(), _PARAM_SET_LEN)[:4]
        try:
            value = from_wire(raw, msg.param_type)
            old = self.params[name]
            new = self.params.set(name, value)
        except ParamError as exc:
            self.counters.add("rx_param_rejected")
            log.info("%s: PARAM_SET refused: %s", self.name, exc)
            index = self.params.index(name)
            self._error(link, msg, name, index, MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, now_s)
        else:
            if new != old:
                log.info("%s: parameter %s = %g (was %g)", self.name, name, new, old)
        self._value(link, name, now_s)  # the value in force, changed or not
