"""MAVLink 2 framing: a fast encoder for the simulator's telemetry and a strict per-datagram splitter.

pymavlink's ``pack()`` costs ~4 us a message (object construction, generic field handling); the
simulator sends ~20,000 messages per wall second per vehicle at 50x, so hot messages are packed here
with one precompiled ``struct.Struct`` each and a CRC computed by the C ``binascii.crc_hqx``.
pymavlink stays in charge of parsing and of the message definitions: formats, field order and
CRC_EXTRA are read from its generated classes, so the two cannot drift apart (a test compares them
byte for byte).

The MAVLink checksum is CRC-16/MCRF4XX: polynomial 0x1021 reflected, init 0xFFFF. ``crc_hqx`` is the
non-reflected CRC-CCITT; feeding it bit-reversed bytes and bit-reversing its result gives the
reflected one (init 0xFFFF is its own reversal).
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

MAVLINK2_STX = 0xFD
MAVLINK1_STX = 0xFE
MAVLINK2_HEADER_LEN = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid[3]
MAVLINK1_HEADER_LEN = 6
MAVLINK_SIGNATURE_LEN = 13
MAVLINK_IFLAG_SIGNED = 0x01

_BITREV = bytes(int(f"{i:08b}"[::-1], 2) for i in range(256))
_HEADER = struct.Struct("<BBBBBBBHB")  # msgid as 16 + 8 bits


def x25_crc(data: bytes | bytearray, crc_extra: int | None = None) -> int:
    """CRC-16/MCRF4XX of ``data`` (then of ``crc_extra`` if given), as MAVLink's checksum."""
    if crc_extra is not None:
        data = bytes(data) + bytes((crc_extra,))
    r = binascii.crc_hqx(bytes(data).translate(_BITREV), 0xFFFF)
    return (_BITREV[r & 0xFF] << 8) | _BITREV[r >> 8]


@dataclass(frozen=True)
class MessageCodec:
    """Everything needed to frame one message type: id, CRC_EXTRA, wire format, wire field order."""

    msg_id: int
    name: str
    crc_extra: int
    packer: struct.Struct
    fields: tuple[str, ...]  # wire order (pymavlink's ordered_fieldnames)
    array_lengths: tuple[int, ...]  # 0 for scalars and char arrays
    is_char: tuple[bool, ...]

    @classmethod
    def of(cls, msg_class: Any) -> MessageCodec:
        fmt = msg_class.unpacker.format
        names = tuple(msg_class.ordered_fieldnames)
        # array_lengths is in wire order; fieldtypes in declaration order (fieldnames)
        lengths = tuple(msg_class.array_lengths)
        types = dict(zip(msg_class.fieldnames, msg_class.fieldtypes))
        chars = tuple(types[n] == "char" for n in names)
        return cls(
            msg_id=msg_class.id,
            name=msg_class.msgname,
            crc_extra=msg_class.crc_extra,
            packer=struct.Struct(fmt),
            fields=names,
            array_lengths=tuple(0 if c else n for n, c in zip(lengths, chars)),
            is_char=chars,
        )

    def values(self, fields: dict[str, Any]) -> list[Any]:
        """Flatten a field mapping into the packer's argument list (wire order)."""
        out: list[Any] = []
        for name, n, char in zip(self.fields, self.array_lengths, self.is_char):
            v = fields[name]
            if char:
                out.append(v.encode("utf-8") if isinstance(v, str) else bytes(v))
            elif n:
                seq = list(v)
                if len(seq) != n:
                    raise ValueError(f"{self.name}.{name} needs {n} values, got {len(seq)}")
                out.extend(seq)
            else:
                out.append(v)
        return out


class Encoder:
    """Frames messages as MAVLink 2 for one link (own sequence counter) and one sender identity."""

    def __init__(self, system_id: int, component_id: int = 1) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.seq = 0

    def frame(self, codec: MessageCodec, *args: Any) -> bytes:
        """Pack positional values in wire order (arrays flattened) into one MAVLink 2 frame."""
        payload = codec.packer.pack(*args)
        # MAVLink 2 truncates trailing zero bytes of the payload, keeping at least one.
        n = len(payload)
        while n > 1 and payload[n - 1] == 0:
            n -= 1
        if n != len(payload):
            payload = payload[:n]
        seq = self.seq
        self.seq = (seq + 1) & 0xFF
        msg_id = codec.msg_id
        header = _HEADER.pack(
            MAVLINK2_STX,
            n,
            0,
            0,
            seq,
            self.system_id,
            self.component_id,
            msg_id & 0xFFFF,
            msg_id >> 16,
        )
        body = header[1:] + payload + bytes((codec.crc_extra,))
        r = binascii.crc_hqx(body.translate(_BITREV), 0xFFFF)
        return header + payload + bytes((_BITREV[r >> 8], _BITREV[r & 0xFF]))

    def frame_fields(self, codec: MessageCodec, **fields: Any) -> bytes:
        return self.frame(codec, *codec.values(fields))


CODECS: dict[str, MessageCodec] = {}


def codec(name: str) -> MessageCodec:
    """The codec of a common-dialect message by its upper-case name (``"ATTITUDE"``)."""
    c = CODECS.get(name)
    if c is None:
        cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message")
        c = CODECS[name] = MessageCodec.of(cls)
    return c


# ---------------------------------------------------------------------------------------------
# Receiving: split a datagram into whole frames, reject what does not verify.


class FrameError(ValueError):
    """A frame that cannot be decoded; ``reason`` is a counter name."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


def split_frames(data: bytes) -> tuple[list[bytes], list[str]]:
    """Cut one UDP datagram into complete MAVLink 1/2 frames.

    Returns ``(frames, problems)``: a frame cut short by the datagram's end, or junk between
    frames, is reported (``"truncated"``, ``"junk"``) and skipped; frames never span datagrams.
    """
    frames: list[bytes] = []
    problems: list[str] = []
    i, n = 0, len(data)
    junk = False
    while i < n:
        stx = data[i]
        if stx == MAVLINK2_STX:
            if i + 2 > n:
                problems.append("truncated")
                break
            length = MAVLINK2_HEADER_LEN + data[i + 1] + 2
            if i + 3 <= n and data[i + 2] & MAVLINK_IFLAG_SIGNED:
                length += MAVLINK_SIGNATURE_LEN
        elif stx == MAVLINK1_STX:
            if i + 2 > n:
                problems.append("truncated")
                break
            length = MAVLINK1_HEADER_LEN + data[i + 1] + 2
        else:
            junk = True
            i += 1
            continue
        if junk:
            problems.append("junk")
            junk = False
        if i + length > n:
            problems.append("truncated")
            break
        frames.append(data[i : i + length])
        i += length
    if junk:
        problems.append("junk")
    return frames, problems


class Decoder:
    """Decodes whole frames with pymavlink (CRC, length and field checks included)."""

    def __init__(self) -> None:
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True

    def decode(self, frame: bytes) -> Any:
        try:
            return self._mav.decode(bytearray(frame))
        except mavlink2.MAVError as exc:
            text = str(exc)
            if "CRC" in text or "crc" in text:
                raise FrameError("bad_crc", text) from exc
            if "unknown MAVLink message" in text or "Unknown" in text:
                raise FrameError("unknown_message", text) from exc
            raise FrameError("malformed", text) from exc
        except Exception as exc:
            raise FrameError("malformed", f"{type(exc).__name__}: {exc}") from exc


def frame_payload(frame: bytes, length: int) -> bytes:
    """A whole frame's payload bytes, zero-padded back to ``length`` (MAVLink 2 trims zeros)."""
    header = MAVLINK2_HEADER_LEN if frame[0] == MAVLINK2_STX else MAVLINK1_HEADER_LEN
    payload = bytes(frame[header : header + frame[1]])
    return payload + bytes(max(0, length - len(payload)))
