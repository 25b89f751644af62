"""Reading a .tlog fast: records (8-byte big-endian microsecond stamp, then one raw MAVLink 1 or 2
frame) into numpy arrays, a few megabytes at a time, so that memory stays flat in the file's size.

How the records are framed, and why this way. The format has no record length: a record ends
where its frame ends, and the frame's length is in its header. Following the stamps, i.e. reading
a stamp, then a header, then jumping by the frame's length, is unambiguous; searching the bytes
for STX instead (:class:`etmav.mav.wire.StreamFramer`, right for a serial line) is not, because a
stamp or a payload may hold 0xFD or 0xFE, and it costs a checksum per candidate to resynchronise.
Following the stamps one record at a time in Python would be most of the run time, so the common
case is done in numpy: the *candidate* record starts are the positions with an STX byte 8 bytes on
whose first 3 bytes equal those of the chunk's first stamp (stamps of one file share their top 24
bits for 12.7 days); each candidate's successor is candidate + 8 + the frame length its header
gives; and where the candidates link up, each one's successor being the next, they *are* the
records a sequential reader would find. Only where the links break (a payload that happens to
look like a record start, a stamp from another day, damage) does a plain Python loop take over,
record by record, until it lands on a candidate again (after a few dozen records it looks for
candidates anew with the stamps it has reached). The framing is thus exactly the sequential one,
at numpy's speed: ``python bench/rates.py`` measured 200 MB of a daemon's tlog (3.6 million
records) read, framed, checked and counted in 3.4-4.8 s, 22.6-25.3 times faster than
``mavlogdump.py`` reading it, with a peak of 134-135 MB (two runs on 2 shared cores, load 2-4).

Whether a record holds a message is decided as pymavlink decides it (``MAVLink.decode`` in the
generated dialects): a known message id whose checksum (with its CRC_EXTRA) verifies and whose
MAVLink 2 incompatibility flags hold only the signing bit is a message; an unknown id is counted
as pymavlink's ``UNKNOWN_<id>`` (its checksum cannot be checked); everything else is pymavlink's
``BAD_DATA``. Signatures are not verified (pymavlink does not without a key). The checksums are
fastcrc's (C) over each frame, the CRC_EXTRA byte folded in by numpy.

Damage stops the reading: a record whose frame does not start with STX after its stamp (the
framing is lost), or a file that ends inside a record (truncated). Everything before it is kept,
and :attr:`TlogScanner.damage` says where, by byte offset.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from fastcrc import crc16

from etmav.mav.wire import CHECKSUM_LEN, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2

STAMP_LEN = 8
#: Bytes of a record from its stamp up to the length byte (stamp, STX, length) and up to the
#: incompatibility flags (MAVLink 2): what the framing needs to read.
_HEAD = STAMP_LEN + 3
#: Record length = stamp + header + payload + checksum (+ signature).
_FIXED_V2 = STAMP_LEN + 10 + CHECKSUM_LEN
_FIXED_V1 = STAMP_LEN + 6 + CHECKSUM_LEN
#: Stamp bytes a candidate record start must share with the chunk's first stamp.
_PREFIX = 3
#: Records read one by one before the candidates are found again from there (their stamps no
#: longer share the prefix: a new day of 2^40 us, or stamps out of line).
_REBUILD_AFTER = 32
#: What pymavlink makes of a record.
MESSAGE, UNKNOWN, BAD = 0, 1, 2
CHUNK_BYTES = 4 << 20


def _crc_table() -> np.ndarray:
    """CRC-16/MCRF4XX (MAVLink's X.25) byte table: polynomial 0x1021 reflected."""
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x8408 if c & 1 else c >> 1
        table.append(c)
    return np.array(table, dtype=np.uint16)


_CRC_TABLE = _crc_table()
_x25: Callable[..., int] = crc16.mcrf4xx


@dataclass(frozen=True)
class Definitions:
    """Message names and CRC_EXTRA by id, from pymavlink-generated dialect modules (later
    modules add to earlier ones)."""

    ids: np.ndarray  # sorted message ids
    crc_extra: np.ndarray  # CRC_EXTRA of ids[k]
    names: dict[int, str]

    @classmethod
    def of(cls, *modules: Any) -> Definitions:
        names: dict[int, str] = {}
        extras: dict[int, int] = {}
        for module in modules:
            for msg_id, msg_class in module.mavlink_map.items():
                names[int(msg_id)] = str(msg_class.msgname)
                extras[int(msg_id)] = int(msg_class.crc_extra)
        ids = np.array(sorted(extras), dtype=np.int64)
        return cls(ids, np.array([extras[i] for i in ids.tolist()], dtype=np.uint16), names)

    def name(self, msg_id: int) -> str:
        """The message's name, pymavlink's ``UNKNOWN_<id>`` for an id no dialect defines."""
        return self.names.get(msg_id, f"UNKNOWN_{msg_id}")


@dataclass(frozen=True)
class Records:
    """The records of one chunk, in file order. ``offset``: byte offset of each record's stamp
    in the file; ``frame_bytes``: the frame's length on the wire (header, payload, checksum,
    signature); ``status``: :data:`MESSAGE`, :data:`UNKNOWN` or :data:`BAD`."""

    offset: np.ndarray
    stamp_us: np.ndarray
    msg_id: np.ndarray
    system: np.ndarray
    component: np.ndarray
    seq: np.ndarray
    frame_bytes: np.ndarray
    status: np.ndarray

    def __len__(self) -> int:
        return len(self.offset)

    def select(self, mask: np.ndarray) -> Records:
        return Records(*(getattr(self, f)[mask] for f in self.__dataclass_fields__))


@dataclass(frozen=True)
class Damage:
    """Where reading stopped before the end of the file, and why."""

    offset: int
    kind: str  # "truncated" | "framing"
    detail: str

    def message(self, path: str | Path) -> str:
        return f"{path}: {self.kind} at byte offset {self.offset}: {self.detail}"


# ---------------------------------------------------------------------------------------------
# framing


def _record_lengths(d: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Record lengths from the headers of records starting at ``starts`` (STX verified)."""
    stx = d[starts + STAMP_LEN]
    plen = d[starts + STAMP_LEN + 1].astype(np.int64)
    signed = (d[starts + STAMP_LEN + 2] & IFLAG_SIGNED).astype(np.int64) * SIGNATURE_LEN
    return np.asarray(np.where(stx == STX_V2, _FIXED_V2 + plen + signed, _FIXED_V1 + plen))


class _Candidates:
    """The candidate record starts of one buffer and how they link (see the module docstring)."""

    def __init__(self, d: np.ndarray, origin: int = 0) -> None:
        """Candidates at positions >= ``origin`` (a record start, whose stamp gives the prefix)."""
        n = len(d)
        if n - origin < _HEAD:
            self.starts = np.zeros(0, dtype=np.int64)
        else:
            stx = d[origin + STAMP_LEN : n - 2]  # positions p with p + _HEAD <= n
            c = np.flatnonzero((stx == STX_V2) | (stx == STX_V1)) + origin
            ok = np.ones(len(c), dtype=bool)
            for k in range(_PREFIX):
                ok &= d[c + k] == d[origin + k]
            self.starts = c[ok]
        self.next = self.starts + _record_lengths(d, self.starts)
        succ = np.searchsorted(self.starts, self.next)
        linked = succ < len(self.starts)
        linked[linked] = self.starts[succ[linked]] == self.next[linked]
        self.succ = np.where(linked, succ, -1)
        #: indices k whose record is whole and whose successor is candidate k + 1
        run = (self.succ == np.arange(1, len(self.starts) + 1)) & (self.next <= n)
        self.breaks = np.flatnonzero(~run)

    def index(self, pos: int) -> int:
        """The candidate index at buffer position ``pos``, -1 if ``pos`` is no candidate."""
        k = int(np.searchsorted(self.starts, pos))
        return k if k < len(self.starts) and self.starts[k] == pos else -1


def frame_buffer(buf: bytes, *, at_end: bool) -> tuple[np.ndarray, int, Damage | None]:
    """The record starts in ``buf`` (which starts at a record), where the unread rest begins,
    and the damage that stopped the framing (offsets relative to ``buf``). Without ``at_end`` a
    record cut off by the buffer's end is left for the next buffer, with it, it is damage."""
    d = np.frombuffer(buf, dtype=np.uint8)
    cand = _Candidates(d)
    pieces: list[np.ndarray] = []
    pos, n, slow = 0, len(buf), 0
    while pos < n:
        k = cand.index(pos)
        if k < 0 and slow >= _REBUILD_AFTER:  # the stamps moved on: new candidates from here
            cand, slow = _Candidates(d, pos), 0
            k = cand.index(pos)
        if k >= 0:  # a run of linked candidates from k
            slow = 0
            j = int(cand.breaks[np.searchsorted(cand.breaks, k)])
            if cand.next[j] <= n:
                pieces.append(cand.starts[k : j + 1])
                pos = int(cand.next[j])
            elif j > k:
                pieces.append(cand.starts[k:j])
                pos = int(cand.starts[j])
            if cand.next[j] <= n or j > k:
                continue
        step = _one_record(buf, pos, at_end=at_end)
        if isinstance(step, Damage):
            return _join(pieces), pos, step
        if step == 0:  # the record continues in the next buffer
            break
        pieces.append(np.array([pos], dtype=np.int64))
        pos += step
        slow += 1
    return _join(pieces), pos, None


def _join(pieces: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(pieces) if pieces else np.zeros(0, dtype=np.int64)


def _one_record(buf: bytes, pos: int, *, at_end: bool) -> int | Damage:
    """The length of the record at ``pos``, 0 if it is cut off by the buffer (not at the end),
    or the damage found there."""
    left = len(buf) - pos
    if left >= STAMP_LEN + 1 and buf[pos + STAMP_LEN] not in (STX_V2, STX_V1):
        found = buf[pos + STAMP_LEN]
        detail = f"no MAVLink frame after the record's timestamp (byte 0x{found:02x}, not STX)"
        return Damage(pos, "framing", detail)
    if left >= _HEAD:
        stx, plen, flags = buf[pos + STAMP_LEN], buf[pos + STAMP_LEN + 1], buf[pos + _HEAD - 1]
        if stx == STX_V2:
            length = _FIXED_V2 + plen + (SIGNATURE_LEN if flags & IFLAG_SIGNED else 0)
        else:
            length = _FIXED_V1 + plen
        if length <= left:
            return length
        need = f"the record needs {length} bytes, {left} are left"
    else:
        need = f"{left} bytes are left, not even a record's header"
    if not at_end:
        return 0
    return Damage(pos, "truncated", f"the file ends inside a record ({need})")


# ---------------------------------------------------------------------------------------------
# decoding the headers and checking the checksums


def _gather(d: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return np.asarray(d[np.minimum(idx, len(d) - 1)], dtype=np.int64)


def decode_records(buf: bytes, starts: np.ndarray, base: int, defs: Definitions) -> Records:
    """The records at ``starts`` of ``buf`` (which begins at file offset ``base``)."""
    d = np.frombuffer(buf, dtype=np.uint8)
    stamp = np.zeros(len(starts), dtype=np.uint64)
    for k in range(STAMP_LEN):
        stamp = (stamp << np.uint64(8)) | d[starts + k].astype(np.uint64)
    h = starts + STAMP_LEN
    v2 = d[h] == STX_V2
    plen = d[h + 1].astype(np.int64)
    flags = np.where(v2, _gather(d, h + 2), 0)
    seq = np.where(v2, _gather(d, h + 4), _gather(d, h + 2))
    system = np.where(v2, _gather(d, h + 5), _gather(d, h + 3))
    component = np.where(v2, _gather(d, h + 6), _gather(d, h + 4))
    msg_v2 = _gather(d, h + 7) | _gather(d, h + 8) << 8 | _gather(d, h + 9) << 16
    msg_id = np.where(v2, msg_v2, _gather(d, h + 5))
    payload_end = h + np.where(v2, 10, 6) + plen
    signed = (flags & IFLAG_SIGNED).astype(bool)
    frame_bytes = payload_end - h + CHECKSUM_LEN + np.where(signed, SIGNATURE_LEN, 0)
    status = _status(buf, d, h, payload_end, msg_id, flags, defs)
    return Records(
        base + starts,
        stamp.astype(np.int64),
        msg_id,
        system.astype(np.uint8),
        component.astype(np.uint8),
        seq.astype(np.uint8),
        frame_bytes,
        status,
    )


def _status(
    buf: bytes,
    d: np.ndarray,
    h: np.ndarray,
    payload_end: np.ndarray,
    msg_id: np.ndarray,
    flags: np.ndarray,
    defs: Definitions,
) -> np.ndarray:
    k = np.minimum(np.searchsorted(defs.ids, msg_id), len(defs.ids) - 1)
    known = defs.ids[k] == msg_id
    status = np.where(known, MESSAGE, UNKNOWN).astype(np.int8)
    status[(flags & ~IFLAG_SIGNED) != 0] = BAD  # pymavlink: invalid incompat_flags
    check = np.flatnonzero(status == MESSAGE)
    if len(check):
        # map() all the way down: slices, views and checksums without a Python frame per frame
        regions = map(
            memoryview(buf).__getitem__,
            map(slice, (h[check] + 1).tolist(), payload_end[check].tolist()),
        )
        crc = np.fromiter(map(_x25, regions), dtype=np.uint16, count=len(check))
        extra = defs.crc_extra[k[check]]
        crc = (crc >> np.uint16(8)) ^ _CRC_TABLE[(crc ^ extra) & 0xFF]
        ends = payload_end[check]
        stored = d[ends].astype(np.uint16) | d[ends + 1].astype(np.uint16) << np.uint16(8)
        status[check[crc != stored]] = BAD
    return status


# ---------------------------------------------------------------------------------------------
# the file


class TlogScanner:
    """Iterates a tlog's records chunk by chunk (:class:`Records`); after the iteration,
    :attr:`damage` says where and why reading stopped early (None: it read to the end), and
    :attr:`bytes_read` how far it got. ``progress`` is called with the bytes of each chunk."""

    def __init__(
        self,
        path: str | Path,
        defs: Definitions,
        *,
        chunk_bytes: int = CHUNK_BYTES,
        progress: Callable[[int], None] | None = None,
    ) -> None:
        self.path = Path(path)
        self.defs = defs
        self.chunk_bytes = chunk_bytes
        self.progress = progress
        self.damage: Damage | None = None
        self.bytes_read = 0

    def __iter__(self) -> Iterator[Records]:
        self.damage = None
        with open(self.path, "rb") as f:
            carry, base = b"", 0
            while True:
                data = f.read(self.chunk_bytes)
                if self.progress is not None and data:
                    self.progress(len(data))
                buf = carry + data
                starts, stop, damage = frame_buffer(buf, at_end=not data)
                if len(starts):
                    yield decode_records(buf, starts, base, self.defs)
                self.bytes_read = base + stop
                if damage is not None:
                    self.damage = Damage(base + damage.offset, damage.kind, damage.detail)
                    return
                if not data:
                    return
                carry, base = buf[stop:], base + stop
