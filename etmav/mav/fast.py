"""A lean MAVLink 2 codec for the few hot messages of the control loop.

pymavlink's parser walks a datagram byte by byte in Python and builds a full message object,
and its encoder computes the X.25 checksum the same way: some 100 us per message, on the path
from telemetry in to setpoint out. Here a datagram is split into frames from their headers,
messages nobody reads are not decoded at all, the hot ones are unpacked with one ``struct``
call and the setpoint is packed the same way; the checksum is table-driven. Same wire format
as pymavlink (the unit tests compare byte for byte); signed frames, MAVLink 1 frames and
everything not listed here are left to pymavlink.
"""

from __future__ import annotations

import binascii
import struct
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

STX_V2 = 0xFD
STX_V1 = 0xFE
IFLAG_SIGNED = 0x01
SIGNATURE_LEN = 13
HEADER_V2 = struct.Struct("<BBBBBBBHB")  # stx, len, incompat, compat, seq, sys, comp, id lo, id hi
_CRC = struct.Struct("<H")


#: Bit-reversed bytes: MAVLink's CRC is the reflected form of CRC-CCITT, which binascii computes
#: (unreflected) in C: reflected CRC(data, init) = rev16(CRC(rev8(data), rev16(init))).
_REV8 = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))


def _rev16(x: int) -> int:
    return _REV8[x & 0xFF] << 8 | _REV8[x >> 8]


def x25_crc(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX (X.25 polynomial, reflected, init 0xFFFF), through binascii."""
    return _rev16(binascii.crc_hqx(bytes(data).translate(_REV8), _rev16(crc)))


class RawMessage:
    """A decoded hot message: the fields as attributes, pymavlink's accessors the daemon uses."""

    __slots__ = ("__dict__", "_buf", "_comp", "_id", "_sys", "_type")

    def __init__(self, kind: str, msg_id: int, sysid: int, compid: int, buf: bytes) -> None:
        self._type = kind
        self._id = msg_id
        self._sys = sysid
        self._comp = compid
        self._buf = buf

    def get_type(self) -> str:
        return self._type

    def get_msgId(self) -> int:
        return self._id

    def get_srcSystem(self) -> int:
        return self._sys

    def get_srcComponent(self) -> int:
        return self._comp

    def get_msgbuf(self) -> bytes:
        return self._buf


class _Decoder:
    """One message type: its unpacker over the full (zero-padded) payload and field layout."""

    def __init__(self, cls: Any) -> None:
        self.name: str = cls.msgname
        self.crc_extra: int = cls.crc_extra
        self.extra_byte = bytes((cls.crc_extra,))
        self.unpack = cls.unpacker.unpack
        self.size: int = cls.unpacker.size
        self.fields: list[tuple[str, int]] = list(
            zip(cls.ordered_fieldnames, cls.array_lengths, strict=True)
        )
        self.flat = all(n == 0 for _, n in self.fields)
        self.names = [f for f, _ in self.fields]

    def decode(
        self, payload: bytes, sysid: int, compid: int, msg_id: int, buf: bytes
    ) -> RawMessage:
        if len(payload) < self.size:
            payload = payload + bytes(self.size - len(payload))  # MAVLink 2 trims trailing zeros
        values = self.unpack(payload)
        m = RawMessage(self.name, msg_id, sysid, compid, buf)
        d = m.__dict__
        if self.flat:
            d.update(zip(self.names, values))
        else:
            k = 0
            for name, n in self.fields:
                if n:
                    d[name] = list(values[k : k + n])
                    k += n
                else:
                    d[name] = values[k]
                    k += 1
        return m


def decoders(msg_ids: set[int] | frozenset[int]) -> dict[int, _Decoder]:
    return {i: _Decoder(mavlink.mavlink_map[i]) for i in msg_ids}


def crc_extra(msg_id: int) -> int:
    return int(mavlink.mavlink_map[msg_id].crc_extra)


_SET_ATTITUDE_TARGET = struct.Struct("<I4fffffBBB")
_SAT_CRC_EXTRA = crc_extra(82)


def pack_v2(mav: Any, msg_id: int, extra: int, payload: bytes) -> bytes:
    """One unsigned MAVLink 2 frame from ``mav``'s ids and sequence (which it advances), as
    pymavlink's ``MAVLink.send`` would build it (trailing zero bytes of the payload trimmed)."""
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    head = HEADER_V2.pack(
        STX_V2, plen, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF, msg_id >> 16
    )
    body = head[1:] + payload[:plen]
    crc = x25_crc(body + bytes((extra,)))
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    frame = head[:1] + body + _CRC.pack(crc)
    mav.total_bytes_sent += len(frame)
    return frame


def set_attitude_target_frame(
    mav: Any,
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    type_mask: int,
    q: tuple[float, float, float, float] | list[float],
    roll_rate: float,
    pitch_rate: float,
    yaw_rate: float,
    thrust: float,
) -> bytes:
    """SET_ATTITUDE_TARGET (82) as pymavlink 2.4.50's common dialect packs it (no thrust_body)."""
    payload = _SET_ATTITUDE_TARGET.pack(
        time_boot_ms,
        q[0],
        q[1],
        q[2],
        q[3],
        roll_rate,
        pitch_rate,
        yaw_rate,
        thrust,
        target_system,
        target_component,
        type_mask,
    )
    return pack_v2(mav, 82, _SAT_CRC_EXTRA, payload)
