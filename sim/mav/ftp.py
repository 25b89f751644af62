"""MAVLink FTP answered the way PX4's ``MavlinkFTP`` answers a vehicle without the files asked for,
so that no client waits for a time-out: MAVProxy's ``param fetch`` first asks for
``@PARAM/param.pck`` over FTP and falls back to the parameter protocol on the NAK.

The simulator has no file system to offer: every open, list or CRC request is NAK'd with PX4's
``kErrFailErrno`` and ENOENT (the file does not exist), writes with EROFS, reads of a session
that was never opened with ``kErrInvalidSession``; ``ResetSessions`` and ``None`` are ACK'd;
unknown opcodes get ``kErrUnknownCommand``. The reply carries the request's sequence number + 1,
its session and its opcode (``req_opcode``), addressed to the sender (FILE_TRANSFER_PROTOCOL's
payload header: seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8,
padding u8, offset u32, then data).
"""

from __future__ import annotations

import errno
import struct
from typing import Any

from etmav.mav.wire import spec as codec
from sim.mav.link import Link
from sim.mav.protocol import MAV_COMP_ID_ALL, MAV_COMP_ID_AUTOPILOT1, Handler, ProtocolHandler

C_FTP = codec("FILE_TRANSFER_PROTOCOL")
PAYLOAD_LEN = 251
_HEADER = struct.Struct("<HBBBBBBI")

# opcodes (PX4 MavlinkFTP::Opcode)
OP_NONE = 0
OP_TERMINATE_SESSION = 1
OP_RESET_SESSIONS = 2
OP_LIST_DIRECTORY = 3
OP_OPEN_FILE_RO = 4
OP_READ_FILE = 5
OP_CREATE_FILE = 6
OP_WRITE_FILE = 7
OP_REMOVE_FILE = 8
OP_CREATE_DIRECTORY = 9
OP_REMOVE_DIRECTORY = 10
OP_OPEN_FILE_WO = 11
OP_TRUNCATE_FILE = 12
OP_RENAME = 13
OP_CALC_FILE_CRC32 = 14
OP_BURST_READ_FILE = 15
RSP_ACK = 128
RSP_NAK = 129

# error codes (PX4 MavlinkFTP::ErrorCode)
ERR_FAIL_ERRNO = 2
ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7

_NOT_FOUND = (OP_LIST_DIRECTORY, OP_OPEN_FILE_RO, OP_CALC_FILE_CRC32)
_READ_ONLY = (
    OP_CREATE_FILE,
    OP_OPEN_FILE_WO,
    OP_REMOVE_FILE,
    OP_CREATE_DIRECTORY,
    OP_REMOVE_DIRECTORY,
    OP_RENAME,
    OP_TRUNCATE_FILE,
)
_NEEDS_SESSION = (OP_TERMINATE_SESSION, OP_READ_FILE, OP_WRITE_FILE, OP_BURST_READ_FILE)


def reply_data(opcode: int) -> tuple[int, bytes]:
    """(response opcode, data) for a request ``opcode``."""
    if opcode in (OP_NONE, OP_RESET_SESSIONS):
        return RSP_ACK, b""
    if opcode in _NOT_FOUND:
        return RSP_NAK, bytes((ERR_FAIL_ERRNO, errno.ENOENT))
    if opcode in _READ_ONLY:
        return RSP_NAK, bytes((ERR_FAIL_ERRNO, errno.EROFS))
    if opcode in _NEEDS_SESSION:
        return RSP_NAK, bytes((ERR_INVALID_SESSION,))
    return RSP_NAK, bytes((ERR_UNKNOWN_COMMAND,))


class FtpServer(ProtocolHandler):
    """FILE_TRANSFER_PROTOCOL requests for the autopilot component."""

    def handlers(self) -> dict[str, Handler]:
        return {"FILE_TRANSFER_PROTOCOL": self.on_request}

    def on_request(self, link: Link, msg: Any, now_s: float) -> None:
        if msg.target_system != self.system_id or msg.target_component not in (
            MAV_COMP_ID_ALL,
            MAV_COMP_ID_AUTOPILOT1,
        ):
            self.counters.add("rx_foreign")
            return
        payload = bytes(msg.payload)
        if len(payload) < _HEADER.size:
            self.counters.add("rx_ftp_malformed")
            return
        seq, session, opcode, *_rest = _HEADER.unpack_from(payload)
        response, data = reply_data(opcode)
        self.counters.add("rx_ftp_requests")
        head = _HEADER.pack((seq + 1) & 0xFFFF, session, response, len(data), opcode, 0, 0, 0)
        body = (head + data).ljust(PAYLOAD_LEN, b"\0")
        fields = {
            "target_network": 0,
            "target_system": msg.get_srcSystem(),
            "target_component": msg.get_srcComponent(),
            "payload": body,
        }
        self.send(link, C_FTP, fields, now_s)
