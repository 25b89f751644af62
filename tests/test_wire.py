"""The one MAVLink wire module against pymavlink: checksums, frames byte for byte for every message
the simulator and the daemon pack, the lean sample decode field for field, the datagram splitter
and the byte-stream framer (split reads, noise, resynchronisation), errors as counter names."""

from __future__ import annotations

import random
import struct
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

from etmav.mav import wire


def _random_fields(cls: Any, rng: random.Random) -> dict[str, Any]:
    """Valid random values for every field of a pymavlink message class."""
    out: dict[str, Any] = {}
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes, strict=True):
        n = lengths[name]
        if ftype == "char":
            out[name] = bytes(rng.randrange(32, 127) for _ in range(rng.randint(0, n or 1)))
            continue

        def one(ftype: str = ftype) -> Any:
            if ftype in ("float", "double"):
                return rng.uniform(-1e3, 1e3) if rng.random() < 0.8 else 0.0
            bits = int("".join(c for c in ftype if c.isdigit()) or 8)
            if ftype.startswith("u"):
                return rng.randrange(0, 2**bits)
            return rng.randrange(-(2 ** (bits - 1)), 2 ** (bits - 1))

        out[name] = [one() for _ in range(n)] if n else one()
    return out


def _pymavlink_frame(msg: Any, seq: int, sysid: int, compid: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))


def test_checksum_is_mcrf4xx_as_pymavlink_computes_it() -> None:
    rng = random.Random(1)
    for _ in range(500):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
        extra = rng.randrange(256)
        assert wire.x25_crc(data) == x25crc(data).crc
        assert wire.checksum(data, extra) == x25crc(data + bytes((extra,))).crc


MESSAGES = sorted(mavlink2.mavlink_map)


@pytest.mark.parametrize("msg_id", MESSAGES[:: max(1, len(MESSAGES) // 60)] + [31, 32, 82, 105])
def test_encoder_is_pymavlink_byte_for_byte(msg_id: int) -> None:
    cls = mavlink2.mavlink_map[msg_id]
    s = wire.spec(msg_id)
    assert (s.msg_id, s.name, s.crc_extra) == (cls.id, cls.msgname, cls.crc_extra)
    assert wire.spec(cls.msgname) is s
    rng = random.Random(msg_id)
    for k in range(20):
        fields = _random_fields(cls, rng)
        enc = wire.Encoder(rng.randint(1, 250), rng.randint(0, 255))
        enc.seq = k * 37 % 256
        want = _pymavlink_frame(cls(**fields), enc.seq, enc.system_id, enc.component_id)
        assert enc.frame_fields(s, **fields) == want
        assert enc.seq == (k * 37 + 1) % 256


@pytest.mark.parametrize("msg_id", sorted(wire.LEAN_IDS))
def test_lean_decode_equals_pymavlink_field_for_field(msg_id: int) -> None:
    cls = mavlink2.mavlink_map[msg_id]
    rng = random.Random(msg_id)
    rx = mavlink2.MAVLink(None)
    for k in range(200):
        fields = _random_fields(cls, rng)
        if k % 5 == 0:  # trailing zero fields: MAVLink 2 trims them from the payload
            fields = {n: ([0] * len(v) if isinstance(v, list) else 0) for n, v in fields.items()}
            fields[cls.fieldnames[0]] = k
        frame = _pymavlink_frame(cls(**fields), k % 256, 1 + k % 200, k % 7)
        ours = wire.decode_lean(frame)
        ref = rx.decode(bytearray(frame))
        assert ours is not None
        assert (ours.system_id, ours.component_id) == (ref.get_srcSystem(), ref.get_srcComponent())
        for name in type(ours)._fields[2:]:
            assert getattr(ours, name) == getattr(ref, name), name
        bad = bytearray(frame)
        bad[-1] ^= 0x5A
        with pytest.raises(wire.FrameError) as err:
            wire.decode_lean(bytes(bad))
        assert err.value.reason == "bad_crc"


def test_lean_decode_leaves_other_and_signed_frames_to_pymavlink() -> None:
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    assert wire.decode_lean(bytes(ap.heartbeat_encode(2, 12, 29, 0, 3).pack(ap))) is None
    ap.signing.secret_key = bytes(32)
    ap.signing.sign_outgoing = True
    ap.signing.link_id = 1
    signed = bytes(ap.local_position_ned_encode(1, 0, 0, 0, 0, 0, 0).pack(ap))
    assert wire.is_signed(signed) and wire.decode_lean(signed) is None


def _frames(n: int, rng: random.Random) -> list[bytes]:
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        ap.seq = k % 256
        m = rng.choice(
            [
                ap.heartbeat_encode(2, 12, 29, k, 3),
                ap.attitude_encode(k, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0),
                ap.local_position_ned_encode(k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3),
                ap.statustext_encode(6, b"hello " + bytes(str(k), "ascii")),
            ]
        )
        out.append(bytes(m.pack(ap)))
    return out


def test_datagram_splitter_reports_junk_and_a_cut_off_tail() -> None:
    a, b = _frames(2, random.Random(2))
    frames, problems = wire.split_datagram(b"\x00junk" + a + b + a[:7])
    assert frames == [a, b] and problems == ["junk", "truncated"]
    assert wire.split_datagram(b"") == ([], [])
    assert wire.split_datagram(b"\xfd") == ([], ["truncated"])


def test_stream_framer_survives_split_reads_noise_and_false_starts() -> None:
    rng = random.Random(3)
    frames = _frames(400, rng)
    stream = bytearray()
    for f in frames:
        if rng.random() < 0.3:  # noise between frames, with false STX bytes in it
            stream += bytes(rng.choice([0xFD, 0xFE, rng.randrange(256)]) for _ in range(7))
        stream += f
    framer = wire.StreamFramer()
    got: list[bytes] = []
    i = 0
    while i < len(stream):
        k = rng.randint(1, 64)
        got += framer.feed(bytes(stream[i : i + k]))
        i += k
        assert framer.pending < wire.HEADER_LEN_V2 + 255 + 15  # memory stays bounded
    got += framer.flush()
    assert got == frames
    assert framer.junk_bytes > 0 and framer.pending == 0


def test_decoder_errors_become_counter_names() -> None:
    ap = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(ap.heartbeat_encode(2, 12, 29, 0, 3).pack(ap))
    dec = wire.Decoder()
    assert dec.decode(good).get_type() == "HEARTBEAT"
    counters = wire.WireCounters()
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 1
    unknown = bytearray(good)
    unknown[7:10] = struct.pack("<I", 60000)[:3]
    for frame, reason in ((bad_crc, "bad_crc"), (unknown, "unknown_message")):
        with pytest.raises(wire.FrameError) as err:
            dec.decode(bytes(frame))
        assert err.value.reason == reason
        counters.count(err.value.reason)
    assert counters.bad_crc == 1 and counters.unknown_message == 1 and counters.rejected == 2
