"""The vehicle's MAVLink protocols as PX4 answers them, through the real endpoint on memory
transports (no socket, no process): parameters (``_HASH_CHECK``, PARAM_ERROR), FTP NAKs, the
mission protocol (upload, download, clear, partial, sequence errors, PX4's result codes,
fence and rally lists), command addressing, SET_MODE, REQUEST_PROTOCOL_VERSION, and who a link
answers (its partner is learned from a valid frame only, and never redirected)."""

from __future__ import annotations

import math
import struct
from typing import Any

import pytest
from conftest import GCS_COMPID, GCS_SYSID, pack
from pymavlink.dialects.v20 import common as mavlink2

from etmav.mav.wire import frame_payload, message_id, split_datagram
from sim.config import SimConfig
from sim.mav.extra_messages import PROTOCOL_VERSION
from sim.mav.link import MemoryTransport
from sim.mav.param_protocol import param_hash
from sim.px4_params import PX4_PARAMS
from sim.runtime import VehicleRuntime

NAN = math.nan
PEER = ("127.0.0.1", 14540)


class Vehicle:
    def __init__(self) -> None:
        self.transports: list[MemoryTransport] = []

        def make(lc: object, index: int) -> MemoryTransport:
            self.transports.append(MemoryTransport())
            return self.transports[-1]

        self.rt = VehicleRuntime(SimConfig(), 0, boot_unix_s=0.0, transport_for=make)
        self.link = self.rt.links[0]
        self.mav = mavlink2.MAVLink(None)

    def send(self, msg: Any, addr: tuple[str, int] = PEER, **kw: Any) -> list[Any]:
        """Handle one message; every message the vehicle answered on this link (decoded)."""
        self.transports[0].sent.clear()
        self.rt.endpoint.handle_datagram(self.link, pack(msg, **kw), addr, self.rt.time_s)
        return self.replies()

    def raw_replies(self) -> list[bytes]:
        frames: list[bytes] = []
        for data, _addr in self.transports[0].sent:
            frames.extend(split_datagram(data)[0])
        return frames

    def replies(self) -> list[Any]:
        out: list[Any] = []
        for frame in self.raw_replies():
            out.extend(self.mav.parse_buffer(frame) or [])
        return out


@pytest.fixture
def v() -> Vehicle:
    return Vehicle()


def _of(msgs: list[Any], kind: str) -> list[Any]:
    return [m for m in msgs if m.get_type() == kind]


# -- parameters -----------------------------------------------------------------------------------


def test_param_list_ends_with_px4s_hash_check(v: Vehicle) -> None:
    values = _of(v.send(mavlink2.MAVLink_param_request_list_message(1, 1)), "PARAM_VALUE")
    assert [m.param_id for m in values[:-1]] == sorted(p.name for p in PX4_PARAMS)
    hc = values[-1]
    assert (hc.param_id, hc.param_index, hc.param_type) == ("_HASH_CHECK", 65535, 5)
    assert struct.unpack("<I", struct.pack("<f", hc.param_value))[0] == param_hash(v.rt.params)
    again = v.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"_HASH_CHECK", -1))
    assert _of(again, "PARAM_VALUE")[0].param_value == pytest.approx(hc.param_value, nan_ok=True)
    before = param_hash(v.rt.params)
    v.send(mavlink2.MAVLink_param_set_message(1, 1, b"RTL_RETURN_ALT", 45.0, 9))
    assert param_hash(v.rt.params) != before  # a cache of the old values is stale


def test_unknown_and_refused_parameters_get_param_error(v: Vehicle) -> None:
    out = v.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1))
    (err,) = _of(out, "PARAM_ERROR")
    assert (err.param_id, err.param_index, err.error) == ("NO_SUCH_PARAM", -1, 1)
    assert (err.target_system, err.target_component) == (GCS_SYSID, GCS_COMPID)
    out = v.send(mavlink2.MAVLink_param_request_read_message(1, 1, b"", 999))
    assert _of(out, "PARAM_ERROR")[0].error == 1
    out = v.send(mavlink2.MAVLink_param_set_message(1, 1, b"NOPE", 1.0, 9))
    assert _of(out, "PARAM_ERROR")[0].error == 1 and not _of(out, "PARAM_VALUE")
    out = v.send(mavlink2.MAVLink_param_set_message(1, 1, b"MPC_TILTMAX_AIR", 120.0, 9))
    assert _of(out, "PARAM_ERROR")[0].error == 2  # out of range: refused ...
    assert _of(out, "PARAM_VALUE")[0].param_value == 45.0  # ... and the value in force sent


# -- FTP -------------------------------------------------------------------------------------------


def _ftp(v: Vehicle, opcode: int, seq: int = 7, target: int = 1) -> list[tuple[int, ...]]:
    header = struct.pack("<HBBBBBBI", seq, 3, opcode, 0, 0, 0, 0, 0)
    payload = list((header + b"@PARAM/param.pck").ljust(251, b"\0"))
    msg = mavlink2.MAVLink_file_transfer_protocol_message(0, target, 1, payload)
    out = []
    for m in _of(v.send(msg), "FILE_TRANSFER_PROTOCOL"):
        assert (m.target_system, m.target_component) == (GCS_SYSID, GCS_COMPID)
        out.append(struct.unpack_from("<HBBBBBBI", bytes(m.payload)) + tuple(m.payload[12:14]))
    return out


def test_ftp_is_answered_with_px4s_naks(v: Vehicle) -> None:
    # seq + 1, the session, NAK (129) or ACK (128), size, the request's opcode, then the data
    assert _ftp(v, 4) == [(8, 3, 129, 2, 4, 0, 0, 0, 2, 2)]  # OpenFileRO: FailErrno, ENOENT
    assert _ftp(v, 3)[0][2:5] == (129, 2, 3)  # ListDirectory: no such directory
    assert _ftp(v, 6)[0][8:] == (2, 30)  # CreateFile: EROFS
    assert _ftp(v, 15)[0][2:5] + _ftp(v, 15)[0][8:9] == (129, 1, 15, 4)  # no session
    assert _ftp(v, 2)[0][2:4] == (128, 0)  # ResetSessions: ACK
    assert _ftp(v, 99)[0][2:5] + _ftp(v, 99)[0][8:9] == (129, 1, 99, 7)  # unknown opcode
    assert _ftp(v, 4, seq=65535)[0][0] == 0  # the sequence wraps
    assert _ftp(v, 4, target=9) == []  # for another system


# -- missions ------------------------------------------------------------------------------------


def _item(seq: int, command: int = 16, frame: int = 6, z: float = 10.0, t: int = 0) -> Any:
    return mavlink2.MAVLink_mission_item_int_message(
        1, 1, seq, frame, command, 0, 1, 0.0, 0.0, 0.0, NAN, 473977420 + seq * 1000, 85455940, z, t
    )


def _upload(v: Vehicle, items: list[Any], t: int = 0) -> list[Any]:
    out = v.send(mavlink2.MAVLink_mission_count_message(1, 1, len(items), t))
    for it in items:
        (req,) = _of(out, "MISSION_REQUEST_INT")
        assert (req.seq, req.mission_type, req.target_system) == (it.seq, t, GCS_SYSID)
        out = v.send(it)
    return out


def test_mission_upload_download_clear(v: Vehicle) -> None:
    items = [_item(0, 22), _item(1), _item(2, 178, frame=2, z=0.0), _item(3, 21)]
    (ack,) = _of(_upload(v, items), "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (0, 0) and len(v.rt.mission.mission) == 4
    (count,) = _of(v.send(mavlink2.MAVLink_mission_request_list_message(1, 1, 0)), "MISSION_COUNT")
    assert count.count == 4
    for it in items:
        (back,) = _of(
            v.send(mavlink2.MAVLink_mission_request_int_message(1, 1, it.seq, 0)),
            "MISSION_ITEM_INT",
        )
        assert (back.command, back.frame, back.x, back.y, back.z) == (
            it.command, it.frame, it.x, it.y, it.z,
        )  # fmt: skip
    (flt,) = _of(v.send(mavlink2.MAVLink_mission_request_message(1, 1, 1, 0)), "MISSION_ITEM")
    assert flt.x == pytest.approx(47.397843, abs=1e-6)  # degrees in the float message
    (bad,) = _of(v.send(mavlink2.MAVLink_mission_request_int_message(1, 1, 9, 0)), "MISSION_ACK")
    assert bad.type == 13  # INVALID_SEQUENCE
    (ack,) = _of(v.send(mavlink2.MAVLink_mission_clear_all_message(1, 1, 0)), "MISSION_ACK")
    assert ack.type == 0 and v.rt.mission.mission == ()


def test_mission_upload_refusals_use_px4s_result_codes(v: Vehicle) -> None:
    out = v.send(mavlink2.MAVLink_mission_count_message(1, 1, 501, 0))
    assert _of(out, "MISSION_ACK")[0].type == 4  # NO_SPACE
    assert _of(_upload(v, [_item(0, frame=1)]), "MISSION_ACK")[0].type == 2  # UNSUPPORTED_FRAME
    assert _of(_upload(v, [_item(0, command=31000)]), "MISSION_ACK")[0].type == 3  # UNSUPPORTED
    assert _of(_upload(v, [_item(0, z=NAN)]), "MISSION_ACK")[0].type == 5  # INVALID
    # a repeated item is answered by asking again; an item out of order ends the transfer
    v.send(mavlink2.MAVLink_mission_count_message(1, 1, 3, 0))
    v.send(_item(0))
    assert _of(v.send(_item(0)), "MISSION_REQUEST_INT")[0].seq == 1
    assert _of(v.send(_item(2)), "MISSION_ACK")[0].type == 13
    assert v.rt.mission.mission == ()  # nothing of the failed transfers was stored
    # an ACK lost on the way is repeated when the last item comes again
    _upload(v, [_item(0), _item(1)])
    assert _of(v.send(_item(1)), "MISSION_ACK")[0].type == 0
    out = v.send(mavlink2.MAVLink_mission_count_message(1, 1, 0, 0))  # 0: clear
    assert _of(out, "MISSION_ACK")[0].type == 0 and v.rt.mission.mission == ()


def test_partial_upload_replaces_a_range(v: Vehicle) -> None:
    _upload(v, [_item(0), _item(1), _item(2)])
    out = v.send(mavlink2.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, 0))
    assert _of(out, "MISSION_REQUEST_INT")[0].seq == 1
    (ack,) = _of(v.send(_item(1, z=42.0)), "MISSION_ACK")
    assert ack.type == 0
    assert [it.z for it in v.rt.mission.mission] == [10.0, 42.0, 10.0]
    out = v.send(mavlink2.MAVLink_mission_write_partial_list_message(1, 1, 2, 7, 0))
    assert _of(out, "MISSION_ACK")[0].type == 1  # beyond the list: ERROR


def test_fence_and_rally_lists_are_answered(v: Vehicle) -> None:
    for t in (1, 2):
        (c,) = _of(v.send(mavlink2.MAVLink_mission_request_list_message(1, 1, t)), "MISSION_COUNT")
        assert (c.count, c.mission_type) == (0, t)
    fence = _item(0, command=5003, frame=0, t=1)  # NAV_FENCE_CIRCLE_INCLUSION
    assert _of(_upload(v, [fence], t=1), "MISSION_ACK")[0].type == 0
    assert len(v.rt.mission.items(1)) == 1 and v.rt.mission.mission == ()
    assert _of(_upload(v, [_item(0, t=2)], t=2), "MISSION_ACK")[0].type == 3  # not a rally point


def test_set_current_is_answered_with_mission_current(v: Vehicle) -> None:
    _upload(v, [_item(0), _item(1), _item(2)])
    out = v.send(mavlink2.MAVLink_mission_set_current_message(1, 1, 2))
    (cur,) = _of(out, "MISSION_CURRENT")
    assert (cur.seq, cur.total) == (2, 3)
    assert v.rt.mission.current_seq == 2


# -- commands --------------------------------------------------------------------------------------


def _command(v: Vehicle, command: int, *p: float, target: tuple[int, int] = (1, 1)) -> list[Any]:
    params = list(p) + [0.0] * (7 - len(p))
    return v.send(mavlink2.MAVLink_command_long_message(*target, command, 0, *params))


def test_commands_for_others_are_answered_failed_as_px4_does(v: Vehicle) -> None:
    for target in ((1, 5), (2, 1), (0, 1)):  # another component, system; PX4 wants its own id
        (ack,) = _of(_command(v, 400, 1.0, target=target), "COMMAND_ACK")
        assert (ack.command, ack.result) == (400, 4)
    assert not v.rt.commander.armed
    # capabilities and protocol version: any component of ours, or a broadcast
    msgs = _command(v, 520, 1.0, target=(0, 0))
    assert _of(msgs, "AUTOPILOT_VERSION") and _of(msgs, "COMMAND_ACK")[0].result == 0
    _command(v, 519, target=(1, 77))
    frames = v.raw_replies()
    (pv,) = [f for f in frames if message_id(f) == PROTOCOL_VERSION.msg_id]
    version, lo, hi = PROTOCOL_VERSION.packer.unpack(frame_payload(pv, PROTOCOL_VERSION.size))[:3]
    assert (version, lo, hi) == (200, 100, 200)
    assert _of(v.replies(), "COMMAND_ACK")[0].result == 0
    # PX4 ignores a command from its own system and component
    own = mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    assert v.send(own, sysid=1, compid=1) == [] and not v.rt.commander.armed


def test_set_mode_message_becomes_do_set_mode(v: Vehicle) -> None:
    rtl = (4 << 16) | (5 << 24)
    (ack,) = _of(v.send(mavlink2.MAVLink_set_mode_message(1, 1, rtl)), "COMMAND_ACK")
    assert (ack.command, ack.result) == (176, 0) and v.rt.commander.mode.name == "RETURN"
    assert _of(v.send(mavlink2.MAVLink_set_mode_message(2, 1, rtl)), "COMMAND_ACK") == []


# -- the link's partner --------------------------------------------------------------------------


def test_the_partner_is_learned_from_a_valid_frame_and_never_redirected(v: Vehicle) -> None:
    link, ep = v.link, v.rt.endpoint
    assert not link.peer_heard and link.peer == ("127.0.0.1", 14540)  # PX4's -o port until then
    ep.handle_datagram(link, b"\xfd\x09garbage", ("127.0.0.1", 6666), 0.0)
    bad = bytearray(pack(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))
    bad[-1] ^= 0xFF  # a frame with a wrong checksum
    ep.handle_datagram(link, bytes(bad), ("127.0.0.1", 6667), 0.0)
    assert not link.peer_heard  # garbage captured nothing
    hb = pack(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))
    ep.handle_datagram(link, hb, ("127.0.0.1", 40000), 0.0)
    assert link.peer == ("127.0.0.1", 40000)
    v.transports[0].sent.clear()
    out = v.send(
        mavlink2.MAVLink_param_request_read_message(1, 1, b"MAV_SYS_ID", -1),
        addr=("127.0.0.1", 50000),
    )
    assert _of(out, "PARAM_VALUE")  # handled, as PX4 handles anyone's frames ...
    assert {addr for _d, addr in v.transports[0].sent} == {("127.0.0.1", 40000)}  # ... not answered
    assert link.peer == ("127.0.0.1", 40000) and link.counters["rx_other_sender"] == 1
