"""MAVLink 2 signing: the key file, the signature check, and pymavlink's signer set up for a link.

A signed frame carries 13 bytes after its checksum: the link id, a 48-bit timestamp (10 µs units
since 2015-01-01 00:00:00 UTC) and the first 6 bytes of SHA-256(key + the frame up to the
timestamp). A receiver keeps the newest timestamp per stream (link id, system, component) and
accepts a frame only if its signature verifies and its timestamp is newer (a replay is not); a
stream it has not seen must not be older than a minute behind its own clock.

Outgoing frames are signed by pymavlink (``MAVLink.signing``, :func:`sign_with`; the timestamp
kept up with the clock by :func:`follow_clock`, as the spec asks) where a link sends pymavlink
messages, and by :class:`Signer` where frames come from the wire module's lean
encoder (the simulator): byte for byte what pymavlink writes for the same timestamp. Incoming
ones are checked here, by :class:`Verifier`, because pymavlink's ``check_signature`` records a
stream's timestamp before it has verified the signature: one forged frame with a far-future
timestamp would make it refuse every genuine frame of that stream from then on. This one
verifies first and only then moves the stream on. A receiver that names its own ids refuses a
genuine frame that claims them: only a replay of its own traffic can (the MAVLink C library
would take it as a new stream).

The key is 32 bytes, kept in a file as 64 hex digits (:func:`write_key`, mode 0600; PX4 keeps
it in its own file the same way); it never goes into a log, a tlog or a result.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import struct
from collections.abc import Callable
from pathlib import Path
from typing import Any

from etmav.core.errors import ConfigError
from etmav.mav import wire

KEY_BYTES = 32
SIGNATURE_LEN = 13
#: 2015-01-01 00:00:00 UTC in Unix seconds: MAVLink's signing epoch.
EPOCH_UNIX_S = 1420070400
#: A new stream may start at most this far behind the receiver's clock (10 µs units: 1 min).
NEW_STREAM_BEHIND = 6_000_000
_STAMP = struct.Struct("<IH")
_CHECKSUM = struct.Struct("<H")
#: :meth:`Verifier.verdict`'s reasons for a frame it refuses.
BAD_SIGNATURE = "bad_signature"
REPLAYED = "replayed"


def timestamp(unix_s: float) -> int:
    """MAVLink's signing timestamp of a Unix time: 10 µs units since 2015."""
    return int((unix_s - EPOCH_UNIX_S) * 100_000)


def write_key(path: str | Path, key: bytes | None = None) -> bytes:
    """Write a key (a new random one by default) to ``path``, readable by its owner only."""
    key = secrets.token_bytes(KEY_BYTES) if key is None else key
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key has {KEY_BYTES} bytes, got {len(key)}")
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key.hex() + "\n")
    os.chmod(p, 0o600)  # also when the file was there before
    return key


#: What :func:`derive_key` mixes into a key besides the secret and the name, per role: the
#: vehicle's autopilot link (its PX4 and its companion) and its plan link (its companion and the
#: planner). Two roles, two keys: the planner holds the plan keys only, and cannot speak on any
#: autopilot link.
DERIVATION_LABELS = {
    "vehicle": b"etmav vehicle signing key v1\x00",
    "plan": b"etmav plan link signing key v1\x00",
}


def derive_key(secret: bytes, vehicle: str, *, role: str = "vehicle") -> bytes:
    """The signing key of one vehicle's link, derived from a shared secret and the vehicle's
    name: HMAC-SHA256(secret, label + name), the label the ``role``'s (``vehicle``: the
    autopilot link; ``plan``: the plan link to the planner). Every vehicle's autopilot and
    companion share their own key, so that one vehicle's genuine frames fail their signature at
    any other (one key for all would make them one stream, where one companion's frames replayed
    into the other vehicle are accepted and lock its own companion out as a replayer); likewise
    every vehicle's plan link has its own, so that one companion cannot speak for another at the
    planner, nor a plan meant for one vehicle be taken by another."""
    if len(secret) != KEY_BYTES:
        raise ValueError(f"a signing secret has {KEY_BYTES} bytes, got {len(secret)}")
    if not vehicle:
        raise ValueError("a vehicle name to derive a key for must not be empty")
    label = DERIVATION_LABELS.get(role)
    if label is None:
        raise ValueError(
            f"a key's role must be one of {', '.join(DERIVATION_LABELS)}, got {role!r}"
        )
    return hmac.new(secret, label + vehicle.encode(), hashlib.sha256).digest()


def read_key(path: str | Path, option: str) -> bytes:
    """The key in ``path`` (64 hex digits); errors name ``option``, never the key."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii").strip()
    except (OSError, UnicodeError) as exc:
        raise ConfigError(option, f"cannot read the signing key file {p}: {exc}") from exc
    try:
        key = bytes.fromhex(text)
    except ValueError:
        key = b""
    if len(key) != KEY_BYTES:
        raise ConfigError(
            option, f"{p} must hold {KEY_BYTES} bytes as {2 * KEY_BYTES} hex digits (etmav keygen)"
        )
    if p.stat().st_mode & 0o077:
        raise ConfigError(option, f"{p} is readable by others: chmod 600 it")
    return key


class Verifier:
    """Checks signed frames of every stream against one key; counts what it rejects.

    ``own``: this receiver's (system, component); a genuine frame that claims them is a replay
    of what it sent itself (:data:`REPLAYED`), never a new stream."""

    def __init__(self, key: bytes, now_unix_s: float, own: tuple[int, int] | None = None) -> None:
        self._key = key
        self._own = own
        self._streams: dict[tuple[int, int, int], int] = {}
        self._clock = timestamp(now_unix_s)
        self.replayed = 0
        self.bad = 0

    def __repr__(self) -> str:  # no key in a log or a traceback
        return f"Verifier(streams={len(self._streams)})"

    def check(self, frame: bytes) -> bool:
        """Whether a whole signed MAVLink 2 frame verifies and is newer than its stream."""
        return self.verdict(frame) is None

    def verdict(self, frame: bytes) -> str | None:
        """None when a whole signed MAVLink 2 frame verifies and is newer than its stream (which
        then moves on); else why not: :data:`BAD_SIGNATURE` or :data:`REPLAYED`."""
        if len(frame) < 12 + SIGNATURE_LEN:
            self.bad += 1
            return BAD_SIGNATURE
        link_id = frame[-13]
        lo, hi = _STAMP.unpack_from(frame, len(frame) - 12)
        stamp = lo | hi << 32
        expected = hashlib.sha256(self._key + frame[:-6]).digest()[:6]
        if not hmac.compare_digest(expected, frame[-6:]):
            self.bad += 1
            return BAD_SIGNATURE
        key = (link_id, frame[5], frame[6])  # link id, system, component
        last = self._streams.get(key)
        if (
            (last is not None and stamp <= last)
            or (last is None and stamp + NEW_STREAM_BEHIND < self._clock)
            or (frame[5], frame[6]) == self._own
        ):
            self.replayed += 1
            return REPLAYED
        self._streams[key] = stamp
        self._clock = max(self._clock, stamp)
        return None


class Signer:
    """Signs the unsigned MAVLink 2 frames of :func:`etmav.mav.wire.encode_v2` for one link: the
    signed flag set, the checksum made again over the new header, the link id, a timestamp and
    the first 6 bytes of SHA-256(key + all of it). The timestamp is the wall clock's
    (``wall_time``, Unix seconds), and at least one more than the last one sent (the MAVLink C
    library adds one a frame), so that it grows with every frame and a link started again with
    the same key is newer than before its restart."""

    def __init__(self, key: bytes, link_id: int, wall_time: Callable[[], float]) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"a signing key has {KEY_BYTES} bytes, got {len(key)}")
        if not 0 <= link_id <= 255:
            raise ValueError(f"a link id is in 0..255, got {link_id}")
        self._key = key
        self.link_id = link_id
        self._wall_time = wall_time
        self.stamp = 0

    def __repr__(self) -> str:  # no key in a log or a traceback
        return f"Signer(link_id={self.link_id})"

    def sign(self, frame: bytes, crc_extra: int) -> bytes:
        """The signed form of a whole unsigned MAVLink 2 frame of a message with ``crc_extra``."""
        if frame[0] != wire.STX_V2 or frame[2] & wire.IFLAG_SIGNED:
            raise ValueError("only an unsigned MAVLink 2 frame can be signed")
        head = bytearray(frame[:-2])
        head[2] |= wire.IFLAG_SIGNED
        self.stamp = max(self.stamp + 1, timestamp(self._wall_time()))
        head += _CHECKSUM.pack(wire.checksum(head[1:], crc_extra))
        head.append(self.link_id)
        head += _STAMP.pack(self.stamp & 0xFFFFFFFF, self.stamp >> 32)
        return bytes(head) + hashlib.sha256(self._key + head).digest()[:6]


def follow_clock(mav: Any, now_unix_s: float) -> None:
    """Move pymavlink's signing timestamp up to the clock (never back): pymavlink only adds one
    a frame, so without this a link's stamps fall behind the clock by a minute after a minute
    of quiet or slow traffic, and an autopilot started again then refuses the link as a
    replayer (a new stream may be at most a minute behind its receiver's clock)."""
    stamp = timestamp(now_unix_s)
    mav.signing.timestamp = max(mav.signing.timestamp, stamp)


def sign_with(mav: Any, key: bytes, link_id: int, now_unix_s: float) -> None:
    """Make pymavlink's ``mav`` sign what it sends (and reject nothing itself: :class:`Verifier`
    checks what comes in)."""
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp(now_unix_s)
    mav.signing.sign_outgoing = True
