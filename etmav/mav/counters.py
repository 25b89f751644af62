"""A link's counters: plain values, readable by the pure parts (the preflight checklist)
without importing the link and its socket."""

from __future__ import annotations

from dataclasses import dataclass, field

from etmav.mav import wire


@dataclass
class LinkCounters:
    reads_in: int = 0  # datagrams (or serial reads)
    bytes_in: int = 0
    frames_in: int = 0  # accepted and handed on
    skipped_in: int = 0  # well-formed frames of messages nobody reads: logged, not decoded
    foreign_in: int = 0  # datagrams from another address than the pinned peer
    packets_out: int = 0
    bytes_out: int = 0
    dropped_out: int = 0  # nobody to send to yet, or the send failed
    wire: wire.WireCounters = field(default_factory=wire.WireCounters)
    #: a byte stream's bytes that were no frame (noise, the rest of a corrupted frame); its
    #: candidates whose checksum failed count as ``wire.bad_crc``
    junk_bytes_in: int = 0
    #: frames missing from the senders' sequence numbers (lost or corrupted on the way)
    lost_in: int = 0
    signed_in: int = 0  # accepted frames that carried a signature
    #: whether this link signs and verifies (a key was given)
    signing: bool = False
    #: the system id of the newest frame refused for its signature (None: none was)
    bad_signature_from: int | None = None
