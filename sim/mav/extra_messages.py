"""MAVLink messages PX4 sends that pymavlink's common dialect (2.4.50) does not define.

PROTOCOL_VERSION (300) answers MAV_CMD_REQUEST_PROTOCOL_VERSION; pymavlink's XML files do not have
it, so its :class:`~etmav.mav.wire.MessageSpec` is built here from MAVLink's definition (the field
list of minimal.xml), with the CRC_EXTRA computed by pymavlink's own generator
(``mavparse.message_checksum``), not typed by hand. The fields are already in wire order (sorted
by type size, as MAVLink orders them).
"""

from __future__ import annotations

import struct
from types import SimpleNamespace

from pymavlink.generator import mavparse

from etmav.mav.wire import MessageSpec

_TYPE_FORMAT = {"uint8_t": "B", "uint16_t": "H", "uint32_t": "I", "float": "f"}


def _spec(msg_id: int, name: str, fields: list[tuple[str, str, int]]) -> MessageSpec:
    """``fields``: (type, name, array length or 0) in wire order."""
    definition = SimpleNamespace(
        name=name,
        ordered_fields=[SimpleNamespace(type=t, name=n, array_length=k) for t, n, k in fields],
        base_fields=lambda: len(fields),
    )
    fmt = "<" + "".join(f"{k or ''}{_TYPE_FORMAT[t]}" for t, _n, k in fields)
    return MessageSpec(
        msg_id=msg_id,
        name=name,
        crc_extra=mavparse.message_checksum(definition),
        packer=struct.Struct(fmt),
        fields=tuple(n for _t, n, _k in fields),
        array_lengths=tuple(k for _t, _n, k in fields),
        is_char=tuple(False for _ in fields),
        message_class=None,
    )


PROTOCOL_VERSION = _spec(
    300,
    "PROTOCOL_VERSION",
    [
        ("uint16_t", "version", 0),
        ("uint16_t", "min_version", 0),
        ("uint16_t", "max_version", 0),
        ("uint8_t", "spec_version_hash", 8),
        ("uint8_t", "library_version_hash", 8),
    ],
)
