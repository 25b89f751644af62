"""MAVLink 2 signing on a simulated vehicle's links, as PX4's mavlink module does it.

What PX4 does (mavlink_sign_control.cpp and the MAVLink C library it uses, in the releases with
the MAV_SIGN_CFG parameter): with a key stored, every frame it sends on every link is signed,
each link (mavlink instance) with its own link id and timestamp; incoming frames are checked
against one table of streams shared by all its links (so that a frame heard on one link cannot
be replayed on another); a frame that is unsigned, wrongly signed, replayed (not newer than its
stream) or of a new stream more than a minute behind is dropped unless the accept-unsigned rule
takes it: MAV_SIGN_CFG 0 takes everything (signing is optional), 1 takes everything on USB
links, 2 nothing more; on every link and in every mode RADIO_STATUS, ADSB_VEHICLE and
COLLISION are taken (their senders, a radio or a traffic receiver, cannot sign).

The simulator has no USB link (its serial line is a UART), so modes 1 and 2 do the same here.
The key comes from a key file (``etmav keygen``: :func:`etmav.mav.signing.read_key`), not from
SETUP_SIGNING (which PX4 of that era takes on USB only). The signature check, the stream table
and the signer are :mod:`etmav.mav.signing`'s; what is here is PX4's policy around them, and a
frame that claims the vehicle's own ids is a replay of its own traffic (refused).

PX4 after MAV_SIGN_CFG (PR #26894, 2026) signs whenever a key is stored and takes HEARTBEAT and
RADIO_STATUS unsigned on every link, ADSB_VEHICLE and COLLISION on traffic links only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from etmav.mav import wire
from etmav.mav.signing import Signer, Verifier

#: MAV_SIGN_CFG's values (PX4's mavlink module parameters).
MODE_OPTIONAL = 0  # sign what is sent, accept everything
MODE_NON_USB = 1  # unsigned frames accepted on USB links only
MODE_ALWAYS = 2  # on every link
MODES = (MODE_OPTIONAL, MODE_NON_USB, MODE_ALWAYS)
#: Messages PX4 accepts unsigned on every link whatever the mode (mavlink_sign_control.cpp).
ACCEPT_UNSIGNED = frozenset(
    wire.spec(n).msg_id for n in ("RADIO_STATUS", "ADSB_VEHICLE", "COLLISION")
)
#: Each link's link id: PX4 SITL's mavlink instance numbers (px4-rc.mavlink starts the
#: ground-station link first, then the onboard one).
LINK_IDS = {"gcs": 0, "onboard": 1}

#: :meth:`VehicleSigning.verdict`'s answers: a frame accepted ...
SIGNED = "signed"  # ... signed with the key and newer than its stream
UNSIGNED_ACCEPTED = "unsigned_accepted"  # ... by the accept-unsigned rule
#: ... and refused: ``rx_unsigned``, ``rx_bad_signature``, ``rx_replayed`` in the counters.
REFUSALS = ("unsigned", "bad_signature", "replayed")


@dataclass(frozen=True)
class SigningConfig:
    """``network.signing`` (or ``--signing-key``): the key files, the keys they hold (never
    shown: not in a repr, a log or a summary), one for every vehicle or one per vehicle in
    system-id order (each PX4 keeps its own), and MAV_SIGN_CFG's mode."""

    key_files: tuple[str, ...]
    keys: tuple[bytes, ...] = field(repr=False)
    mode: int = MODE_NON_USB

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        if not self.keys or len(self.keys) != len(self.key_files):
            raise ValueError("one key for each key file, at least one")

    def key_for(self, index: int) -> bytes:
        """Vehicle ``index``'s key."""
        return self.keys[0] if len(self.keys) == 1 else self.keys[index]

    def summary(self) -> dict[str, Any]:
        return {"mode": self.mode, "keys": len(self.keys), "link_ids": dict(LINK_IDS)}


class SigningEncoder(wire.Encoder):
    """The wire module's encoder whose every frame leaves signed (:class:`Signer`)."""

    def __init__(self, system_id: int, signer: Signer) -> None:
        super().__init__(system_id, 1)
        self.signer = signer

    def frame(self, s: wire.MessageSpec, *values: Any) -> bytes:
        return self.signer.sign(super().frame(s, *values), s.crc_extra)


class VehicleSigning:
    """One vehicle's signing: an encoder per link and one verifier for all its links."""

    def __init__(
        self, config: SigningConfig, system_id: int, wall_time: Callable[[], float]
    ) -> None:
        self.mode = config.mode
        self._key = config.key_for(system_id - 1)
        self._wall_time = wall_time
        self._system_id = system_id
        self._verifier = Verifier(self._key, wall_time(), own=(system_id, 1))

    def __repr__(self) -> str:
        return f"VehicleSigning(mode={self.mode})"

    def encoder(self, link_name: str) -> SigningEncoder:
        """The encoder of the link named ``link_name`` (its link id from :data:`LINK_IDS`)."""
        return SigningEncoder(
            self._system_id, Signer(self._key, LINK_IDS[link_name], self._wall_time)
        )

    def verdict(self, frame: bytes) -> str:
        """:data:`SIGNED`, :data:`UNSIGNED_ACCEPTED` or one of :data:`REFUSALS` for a whole frame
        (its checksum is the decoder's business)."""
        if wire.is_signed(frame):
            reason = self._verifier.verdict(frame)
            if reason is None:
                return SIGNED
        else:
            reason = "unsigned"
        if self.mode == MODE_OPTIONAL or wire.message_id(frame) in ACCEPT_UNSIGNED:
            return UNSIGNED_ACCEPTED
        return reason
