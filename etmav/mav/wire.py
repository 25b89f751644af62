"""The MAVLink wire format, once, for the companion daemon and the simulator.

Everything about a message comes from pymavlink's generated classes: the ``struct`` format and
field order on the wire, the array lengths, CRC_EXTRA (:class:`MessageSpec`); nothing is typed by
hand. What is written here is only what pymavlink does slowly in Python on a hot path:

- :func:`split_datagram`: one UDP datagram into whole MAVLink 1/2 frames from their headers (a
  datagram carries whole frames; junk and a cut-off tail are reported, never raised);
- :class:`StreamFramer`: the same for a byte stream (a serial port, a tlog), where frames are
  split across reads, noise sits between frames and a false start must be resynchronised;
- :func:`encode_v2`: one unsigned MAVLink 2 frame from values in wire order (one ``struct.pack``,
  the checksum from ``fastcrc``), byte for byte what pymavlink's ``MAVLink.send`` writes;
- :func:`decode_lean`: the three telemetry samples behind every setpoint (LOCAL_POSITION_NED,
  ATTITUDE_QUATERNION, HIGHRES_IMU) into small frozen values after a checksum test.

Everything else, MAVLink 1 included, is decoded by pymavlink (:class:`Decoder`), whose
exceptions are mapped onto the counter names of :class:`WireCounters` here and nowhere else.

Measured by ``python bench/wire.py`` (2-core VM, 2026-12-23, pymavlink 2.4.50, which already uses
fastcrc): encoding 1.5-3.4 us a message against pymavlink's 4.4-6.6 us (2.0-3.1x); the lean decode
2.4-2.7 us against pymavlink's ``decode`` 6.4-9.5 us (2.7-3.7x) and its ``parse_buffer``
9.0-12.4 us (3.8-4.9x); stream framing 2.6 us a frame against ``parse_buffer``'s 11.3 us.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from fastcrc import crc16
from pymavlink.dialects.v20 import common as mavlink2

STX_V2 = 0xFD
STX_V1 = 0xFE
HEADER_LEN_V2 = 10  # STX, len, incompat, compat, seq, sysid, compid, msgid (3 bytes)
HEADER_LEN_V1 = 6  # STX, len, seq, sysid, compid, msgid
CHECKSUM_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01
MAX_PAYLOAD_LEN = 255
_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # the 24-bit message id as 16 + 8 bits
_CHECKSUM = struct.Struct("<H")

#: MAVLink's checksum: CRC-16/MCRF4XX (X.25 polynomial 0x1021 reflected, init 0xFFFF), in C.
x25_crc: Callable[..., int] = crc16.mcrf4xx


def checksum(body: bytes | bytearray | memoryview, crc_extra: int) -> int:
    """The checksum of ``body`` (a frame's length byte to its payload's end), then CRC_EXTRA."""
    return x25_crc(bytes((crc_extra,)), x25_crc(body))


# ---------------------------------------------------------------------------------------------
# message definitions, from pymavlink


@dataclass(frozen=True)
class MessageSpec:
    """How one message type is laid out on the wire, read from pymavlink's generated class."""

    msg_id: int
    name: str
    crc_extra: int
    packer: struct.Struct
    fields: tuple[str, ...]  # wire order (pymavlink's ordered_fieldnames)
    array_lengths: tuple[int, ...]  # wire order; 0 for scalars and char arrays
    is_char: tuple[bool, ...]
    message_class: Any = field(repr=False, compare=False)

    @classmethod
    def of(cls, msg_class: Any) -> MessageSpec:
        names = tuple(msg_class.ordered_fieldnames)
        types = dict(zip(msg_class.fieldnames, msg_class.fieldtypes, strict=True))
        chars = tuple(types[n] == "char" for n in names)
        lengths = tuple(msg_class.array_lengths)  # wire order, as ordered_fieldnames
        return cls(
            msg_id=int(msg_class.id),
            name=str(msg_class.msgname),
            crc_extra=int(msg_class.crc_extra),
            packer=struct.Struct(msg_class.unpacker.format),
            fields=names,
            array_lengths=tuple(0 if c else n for n, c in zip(lengths, chars, strict=True)),
            is_char=chars,
            message_class=msg_class,
        )

    @property
    def size(self) -> int:  # the full (untrimmed) payload, in bytes
        return self.packer.size

    def by_name(self, values: tuple[Any, ...] | list[Any]) -> dict[str, Any]:
        """The packer's arguments (wire order, arrays flattened) as a mapping by field name."""
        out: dict[str, Any] = {}
        k = 0
        for name, n in zip(self.fields, self.array_lengths, strict=True):
            out[name] = list(values[k : k + n]) if n else values[k]
            k += n or 1
        return out

    def values(self, by_name: dict[str, Any]) -> list[Any]:
        """Field values by name as the packer's arguments (wire order, arrays flattened)."""
        out: list[Any] = []
        for name, n, char in zip(self.fields, self.array_lengths, self.is_char, strict=True):
            v = by_name[name]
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


_SPECS: dict[int, MessageSpec] = {}


def spec(message: str | int) -> MessageSpec:
    """The spec of a common-dialect message by upper-case name (``"ATTITUDE"``) or id."""
    msg_id = message if isinstance(message, int) else _ID_OF_NAME.get(message)
    if msg_id is None or msg_id not in mavlink2.mavlink_map:
        raise KeyError(f"no MAVLink message {message!r} in the common dialect")
    s = _SPECS.get(msg_id)
    if s is None:
        s = _SPECS[msg_id] = MessageSpec.of(mavlink2.mavlink_map[msg_id])
    return s


_ID_OF_NAME = {cls.msgname: i for i, cls in mavlink2.mavlink_map.items()}


# ---------------------------------------------------------------------------------------------
# framing


def frame_length(buf: bytes | bytearray | memoryview, i: int = 0) -> int | None:
    """The length of the frame whose STX is at ``buf[i]``, None if there is none (yet)."""
    n = len(buf)
    if i + 3 > n:
        return None
    stx = buf[i]
    if stx == STX_V2:
        length = HEADER_LEN_V2 + buf[i + 1] + CHECKSUM_LEN
        return length + SIGNATURE_LEN if buf[i + 2] & IFLAG_SIGNED else length
    if stx == STX_V1:
        return HEADER_LEN_V1 + buf[i + 1] + CHECKSUM_LEN
    return None


def split_datagram(data: bytes) -> tuple[list[bytes], list[str]]:
    """Cut one UDP datagram into complete MAVLink 1/2 frames.

    Returns ``(frames, problems)``: bytes that start no frame (``"junk"``, once per run) and a
    frame cut off by the datagram's end (``"truncated"``) are reported and skipped; frames never
    span datagrams. The checksum is not looked at here (:func:`decode_lean`, :class:`Decoder`).
    """
    if (n := len(data)) and frame_length(data) == n:  # the usual datagram: one whole frame
        return [data], []
    frames: list[bytes] = []
    problems: list[str] = []
    i = 0
    junk = False
    while i < n:
        stx = data[i]
        if stx != STX_V2 and stx != STX_V1:  # noqa: PLR1714 - two byte compares beat a set here
            junk = True
            i += 1
            continue
        if junk:
            problems.append("junk")
            junk = False
        length = frame_length(data, i)
        if length is None or i + length > n:
            problems.append("truncated")
            return frames, problems
        frames.append(data[i : i + length])
        i += length
    if junk:
        problems.append("junk")
    return frames, problems


class StreamFramer:
    """Whole frames out of a byte stream (a serial line, a tlog's frames without their stamps),
    fed in any pieces. A candidate is accepted only if its checksum verifies with the CRC_EXTRA
    of its id (``crc_extra``; default the common dialect's), so that an STX inside noise cannot
    swallow the frames behind it: on a bad one the framer skips a byte and searches again. An
    id it does not know is skipped like noise unless ``accept_unknown``."""

    def __init__(
        self,
        crc_extra: Callable[[int], int | None] | None = None,
        *,
        accept_unknown: bool = False,
    ) -> None:
        self._buf = bytearray()
        self._crc_extra = crc_extra or _common_crc_extra
        self._accept_unknown = accept_unknown
        self.junk_bytes = 0
        self.bad_frames = 0

    def feed(self, data: bytes) -> list[bytes]:
        """The frames that ``data`` completes, in order."""
        self._buf += data
        return self._scan(final=False)

    def flush(self) -> list[bytes]:
        """At the end: the frames held behind a false start (a candidate longer than what is
        left is noise); the rest is junk."""
        out = self._scan(final=True)
        self.junk_bytes += len(self._buf)
        self._buf.clear()
        return out

    def _scan(self, *, final: bool) -> list[bytes]:
        buf = self._buf
        out: list[bytes] = []
        i = 0
        while True:
            start = _next_stx(buf, i)
            self.junk_bytes += start - i
            i = start
            if i >= len(buf):
                break
            length = frame_length(buf, i)
            if length is None or i + length > len(buf):
                if not final:
                    break
                self.junk_bytes += 1
                i += 1
                continue
            frame = bytes(buf[i : i + length])
            if self._verifies(frame):
                out.append(frame)
                i += length
            else:
                self.bad_frames += 1
                self.junk_bytes += 1
                i += 1
        del buf[:i]
        return out

    @property
    def pending(self) -> int:  # bytes held back, waiting for the rest of a frame
        return len(self._buf)

    def _verifies(self, frame: bytes) -> bool:
        msg_id = message_id(frame)
        extra = self._crc_extra(msg_id)
        if extra is None:
            return self._accept_unknown
        end = frame_payload_end(frame)
        return bool(checksum(frame[1:end], extra) == _CHECKSUM.unpack_from(frame, end)[0])


def _next_stx(buf: bytearray, i: int) -> int:
    a = buf.find(STX_V2, i)
    b = buf.find(STX_V1, i)
    if a < 0:
        return len(buf) if b < 0 else b
    return a if b < 0 else min(a, b)


def _common_crc_extra(msg_id: int) -> int | None:
    cls = mavlink2.mavlink_map.get(msg_id)
    return None if cls is None else int(cls.crc_extra)


def message_id(frame: bytes | bytearray) -> int:
    """The message id in a whole frame's header."""
    if frame[0] == STX_V2:
        return frame[7] | frame[8] << 8 | frame[9] << 16
    return frame[5]


def frame_payload_end(frame: bytes | bytearray) -> int:
    """Index of the first checksum byte of a whole frame."""
    header = HEADER_LEN_V2 if frame[0] == STX_V2 else HEADER_LEN_V1
    return header + frame[1]


def frame_payload(frame: bytes, size: int) -> bytes:
    """A whole frame's payload, zero-padded back to ``size`` bytes (MAVLink 2 trims zeros)."""
    header = HEADER_LEN_V2 if frame[0] == STX_V2 else HEADER_LEN_V1
    payload = bytes(frame[header : header + frame[1]])
    return payload + bytes(max(0, size - len(payload)))


def is_signed(frame: bytes | bytearray) -> bool:
    return frame[0] == STX_V2 and bool(frame[2] & IFLAG_SIGNED)


# ---------------------------------------------------------------------------------------------
# encoding


def encode_v2(
    s: MessageSpec, values: tuple[Any, ...] | list[Any], seq: int, system_id: int, component_id: int
) -> bytes:
    """One unsigned MAVLink 2 frame of ``values`` (wire order, arrays flattened), as pymavlink's
    ``MAVLink.send`` writes it: trailing zero bytes of the payload trimmed (one kept)."""
    payload = s.packer.pack(*values)
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    msg_id = s.msg_id
    head = _HEADER_V2.pack(
        STX_V2, n, 0, 0, seq & 0xFF, system_id, component_id, msg_id & 0xFFFF, msg_id >> 16
    )
    body = head[1:] + payload[:n]
    return head[:1] + body + _CHECKSUM.pack(checksum(body, s.crc_extra))


class Encoder:
    """Frames for one link and one sender: the sender's ids and the link's sequence number."""

    def __init__(self, system_id: int, component_id: int = 1) -> None:
        self.system_id = system_id
        self.component_id = component_id
        self.seq = 0

    def frame(self, s: MessageSpec, *values: Any) -> bytes:
        """Values in wire order (arrays flattened) into the next MAVLink 2 frame."""
        out = encode_v2(s, values, self.seq, self.system_id, self.component_id)
        self.seq = (self.seq + 1) & 0xFF
        return out

    def frame_fields(self, s: MessageSpec, **by_name: Any) -> bytes:
        return self.frame(s, *s.values(by_name))


# ---------------------------------------------------------------------------------------------
# lean decoding of the hot telemetry samples


class LocalPositionNed(NamedTuple):
    """LOCAL_POSITION_NED (32): position (m) and velocity (m/s), NED, at ``time_boot_ms``."""

    system_id: int
    component_id: int
    time_boot_ms: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float


class AttitudeQuaternion(NamedTuple):
    """ATTITUDE_QUATERNION (31): q1..q4 = (w, x, y, z), body FRD to NED, and body rates (rad/s)."""

    system_id: int
    component_id: int
    time_boot_ms: int
    q1: float
    q2: float
    q3: float
    q4: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float


class HighresImu(NamedTuple):
    """HIGHRES_IMU (105): specific force (m/s^2) and body rates (rad/s), FRD, at ``time_usec``."""

    system_id: int
    component_id: int
    time_usec: int
    xacc: float
    yacc: float
    zacc: float
    xgyro: float
    ygyro: float
    zgyro: float


Sample = LocalPositionNed | AttitudeQuaternion | HighresImu


class _LeanDecoder(NamedTuple):
    """One sample type: pymavlink's unpacker and our fields' places in its output, flat."""

    spec: MessageSpec
    make: Callable[..., Any]
    pick: Callable[[tuple[Any, ...]], tuple[Any, ...]]  # our fields out of the unpacked tuple
    unpack: Callable[[bytes], tuple[Any, ...]]
    crc_extra: int
    size: int  # the payload's, untrimmed

    @classmethod
    def of(cls, value_type: type[Any], msg_id: int) -> _LeanDecoder:
        s = spec(msg_id)
        flat = [n for n, k in zip(s.fields, s.array_lengths, strict=True) for _ in range(k or 1)]
        ours = value_type._fields[2:]
        if missing := [f for f in ours if f not in flat]:  # renamed: fail at import, not in flight
            raise ImportError(f"{s.name} has no fields {missing} in this pymavlink")
        pick = operator.itemgetter(*(flat.index(f) for f in ours))
        return cls(s, value_type, pick, s.packer.unpack, s.crc_extra, s.size)


_SAMPLE_TYPES = ((32, LocalPositionNed), (31, AttitudeQuaternion), (105, HighresImu))
_LEAN = {i: _LeanDecoder.of(t, i) for i, t in _SAMPLE_TYPES}
#: Message ids :func:`decode_lean` decodes.
LEAN_IDS = frozenset(_LEAN)


def decode_lean(frame: bytes, *, signed: bool = False) -> Sample | None:
    """A whole MAVLink 2 frame of a lean sample type into its value, None if it is not one;
    raises :class:`FrameError` ``bad_crc`` when the checksum fails. A signed frame is decoded
    only with ``signed`` (its signature verified by the caller)."""
    if frame[0] != STX_V2 or (frame[2] & IFLAG_SIGNED and not signed):
        return None
    dec = _LEAN.get(frame[7] | frame[8] << 8 | frame[9] << 16)
    if dec is None:
        return None
    plen = frame[1]
    end = HEADER_LEN_V2 + plen
    if checksum(frame[1:end], dec.crc_extra) != frame[end] | frame[end + 1] << 8:
        raise FrameError("bad_crc", dec.spec.name)
    payload = frame[HEADER_LEN_V2:end]
    size = dec.size
    if plen < size:
        payload += bytes(size - plen)  # MAVLink 2 trims trailing zero bytes
    elif plen > size:
        payload = payload[:size]  # a newer dialect's extensions
    return dec.make(frame[5], frame[6], *dec.pick(dec.unpack(payload)))  # type: ignore[no-any-return]


# ---------------------------------------------------------------------------------------------
# pymavlink for everything else, and the one place its errors become counters


#: The reasons a frame is not accepted: :class:`WireCounters`' rejection counters.
REJECTIONS: tuple[str, ...] = ("junk", "truncated", "bad_crc", "unsigned", "bad_signature")
REJECTIONS += ("unknown_message", "malformed", "replayed", "other_link")
_REASON_WORDS = (("crc", "bad_crc"), ("signature", "bad_signature"), ("unknown", "unknown_message"))


@dataclass
class WireCounters:
    """What came in: frames accepted (``lean``: by the lean decoder) and every rejection under
    one of :data:`REJECTIONS` (a :class:`FrameError`'s reason)."""

    frames: int = 0
    lean: int = 0
    rejections: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REJECTIONS, 0))

    def count(self, reason: str) -> None:
        self.rejections[reason] += 1

    def __getattr__(self, reason: str) -> int:  # ``counters.bad_crc``
        if reason not in REJECTIONS:
            raise AttributeError(reason)
        return self.rejections[reason]

    @property
    def rejected(self) -> int:
        return sum(self.rejections.values())


class FrameError(ValueError):
    """A frame that is not accepted; ``reason`` is a :class:`WireCounters` field name."""

    def __init__(self, reason: str, detail: str = "") -> None:
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


class Decoder:
    """pymavlink's ``MAVLink.decode`` of ``dialect`` (default common; signatures are
    :mod:`etmav.mav.signing`'s) on whole frames, its exceptions turned into :class:`FrameError`."""

    def __init__(self, dialect: Any = mavlink2) -> None:
        self._dialect = dialect
        self.mav = dialect.MAVLink(None)
        self.mav.robust_parsing = True

    def decode(self, frame: bytes) -> Any:
        try:
            msg = self.mav.decode(bytearray(frame))
        except self._dialect.MAVError as exc:
            raise FrameError(_reason(str(exc)), str(exc)) from exc
        except (struct.error, ValueError, TypeError, IndexError, UnicodeError) as exc:
            raise FrameError("malformed", f"{type(exc).__name__}: {exc}") from exc
        if msg.get_type() == "UNKNOWN" or isinstance(msg, self._dialect.MAVLink_unknown):
            raise FrameError("unknown_message", f"message id {message_id(frame)}")
        return msg


def _reason(text: str) -> str:
    low = text.lower()
    return next((reason for word, reason in _REASON_WORDS if word in low), "malformed")
