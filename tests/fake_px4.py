"""A scripted PX4 and an in-memory link for the daemon shell's tests: no socket, no process, a
manual clock, so that a whole flight runs in milliseconds and deterministically.

:class:`FakePx4` holds a vehicle that stays where it is (the shell's decisions are under test,
not the physics): heartbeats at 1 Hz (and one more when asked by MAV_CMD_REQUEST_MESSAGE),
the three samples at 50 Hz on its own clock, COMMAND_ACK for every command (modes and arming
change as PX4 changes them), EXTENDED_SYS_STATE at 5 Hz, PARAM_VALUE for the parameters the
daemon reads (PX4's defaults, INT32 byte-wise as PX4 packs them), TIMESYNC answers on its own
clock. :class:`FakeLink` is what the shell needs of :class:`etmav.mav.link.Link`; its ``wait``
moves the manual clock to the next thing the autopilot sends (or the timeout).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from etmav.core.clock import ManualClock
from etmav.mav import wire
from etmav.mav.counters import LinkCounters
from etmav.mav.session import PX4_MODES, custom_mode_of

SAMPLE_PERIOD_S = 0.02
STATE_PERIOD_S = 0.2  # EXTENDED_SYS_STATE
#: name: (value, MAV_PARAM_TYPE): REAL32 9, INT32 6
PARAMS = {"MPC_THR_HOVER": (0.5, 9), "COM_OF_LOSS_T": (1.0, 9), "COM_OBL_RC_ACT": (0, 6)}


@dataclass
class FakePx4:
    clock: ManualClock
    position_ned_m: tuple[float, float, float] = (0.0, 0.0, -3.0)
    mode: str = "HOLD"
    armed: bool = True
    heartbeats: bool = True
    samples: bool = True
    refuse: set[int] = field(default_factory=set)  # command ids answered DENIED
    boot_offset_s: float = -100.0  # vehicle time = local time + this
    received: list[Any] = field(default_factory=list)
    params: dict[str, tuple[float, int]] = field(default_factory=lambda: dict(PARAMS))

    def __post_init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self._rx = mavlink.MAVLink(None)
        self._next_hb = self.clock.now()
        self._next_sample = self.clock.now()
        self._next_state = self.clock.now()
        self.outbox: list[Any] = []

    # -- what the autopilot sends ---------------------------------------------------------------
    def next_event_s(self) -> float:
        t = math.inf
        if self.heartbeats:
            t = min(t, self._next_hb)
        if self.samples:
            t = min(t, self._next_sample)
        return t

    def _frame(self, msg: Any) -> Any:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return self._rx.decode(bytearray(buf))

    def emit_due(self) -> None:
        now = self.clock.now()
        if self.heartbeats and now >= self._next_hb:
            self._next_hb += 1.0
            self._heartbeat()
        if self.samples and now >= self._next_sample:
            if now >= self._next_state:  # in the air
                self._next_state += STATE_PERIOD_S
                self.outbox.append(self._frame(self.mav.extended_sys_state_encode(0, 2)))
                flags = 1 | 2 | 4 | 8 | 16 | 32  # attitude, velocity, position valid
                us = max(0, int((now + self.boot_offset_s) * 1e6))
                status = self.mav.estimator_status_encode(
                    us, flags, 0.1, 0.1, 0.1, 0.1, 0.1, 0.0, 0.002, 0.002
                )
                self.outbox.append(self._frame(status))
            self._next_sample += SAMPLE_PERIOD_S
            ms = int((now + self.boot_offset_s) * 1000)
            n, e, d = self.position_ned_m
            self.outbox.append(wire.LocalPositionNed(1, 1, ms, n, e, d, 0.0, 0.0, 0.0))
            self.outbox.append(wire.AttitudeQuaternion(1, 1, ms, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            self.outbox.append(wire.HighresImu(1, 1, ms * 1000, 0.0, 0.0, -9.80665, 0, 0, 0))

    # -- what the autopilot hears ---------------------------------------------------------------
    def hear(self, frame: bytes) -> None:
        msg = self._rx.decode(bytearray(frame))
        self.received.append(msg)
        kind = msg.get_type()
        if kind == "COMMAND_LONG":
            self._command(msg)
        elif kind == "PARAM_REQUEST_READ":
            name = msg.param_id
            if name in self.params:
                value, kind_id = self.params[name]
                raw = (
                    struct.unpack("<f", struct.pack("<i", int(value)))[0] if kind_id == 6 else value
                )
                self.outbox.append(
                    self._frame(self.mav.param_value_encode(name.encode(), raw, kind_id, 3, 0))
                )
        elif kind == "TIMESYNC" and msg.tc1 == 0 and (self.heartbeats or self.samples):
            ns = int((self.clock.now() + self.boot_offset_s) * 1e9)
            self.outbox.append(self._frame(self.mav.timesync_encode(ns, msg.ts1)))

    def _heartbeat(self) -> None:
        base = 29 | (128 if self.armed else 0)
        self.outbox.append(
            self._frame(self.mav.heartbeat_encode(2, 12, base, custom_mode_of(self.mode), 4))
        )

    def _command(self, msg: Any) -> None:
        cmd = int(msg.command)
        result = 2 if cmd in self.refuse else 0
        if result == 0 and cmd == 176:
            main, sub = int(msg.param2), int(msg.param3)
            self.mode = next(k for k, v in PX4_MODES.items() if v == (main, sub))
        elif result == 0 and cmd == 400:
            self.armed = msg.param1 == 1
        self.outbox.append(self._frame(self.mav.command_ack_encode(cmd, result)))
        if result == 0 and cmd == 512 and int(msg.param1) == 0 and self.heartbeats:
            self._heartbeat()  # MAV_CMD_REQUEST_MESSAGE of HEARTBEAT: PX4 sends one at once

    def setpoints(self) -> list[Any]:
        return [m for m in self.received if m.get_type() == "SET_ATTITUDE_TARGET"]

    def mode_commands(self) -> list[str]:
        out = []
        for m in self.received:
            if m.get_type() == "COMMAND_LONG" and int(m.command) == 176:
                main, sub = int(m.param2), int(m.param3)
                out.append(next(k for k, v in PX4_MODES.items() if v == (main, sub)))
        return out


class FakeLink:
    """The shell's link to a :class:`FakePx4`, in memory."""

    url = "fake:"
    rx_stamp_s = None
    tlog = None
    signed = False
    signing_timestamp = None  # unsigned: nothing to keep across restarts

    def __init__(self, px4: FakePx4) -> None:
        self.px4 = px4
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
        self.counters = LinkCounters()
        self.last_sender: tuple[str, int] | None = ("127.0.0.1", 14580)
        self.pinned: tuple[str, int] | None = None
        self.released = False

    def release(self) -> None:
        self.released = True

    def pin_peer(self, address: tuple[str, int]) -> None:
        self.pinned = address

    def send(self, msg: Any) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.px4.hear(bytes(buf))

    def send_values(self, spec: wire.MessageSpec, values: tuple[Any, ...]) -> None:
        frame = wire.encode_v2(spec, values, self.mav.seq, 245, 191)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.px4.hear(frame)

    def wait(self, timeout_s: float) -> bool:
        px4 = self.px4
        if not px4.outbox:
            clock = px4.clock
            clock.set(min(clock.now() + max(timeout_s, 0.0), max(px4.next_event_s(), clock.now())))
            px4.emit_due()
        return bool(px4.outbox)

    def recv_one(self) -> list[Any] | None:
        out = self.px4.outbox
        if not out:
            return None
        self.px4.outbox = []
        return out
