"""The PX4 session: who the autopilot is, which mode it is in, and commands with retries.

A state holder with time passed in: :meth:`Px4Session.on_message` takes every received message,
:meth:`Px4Session.poll` resends commands that have not been acknowledged. It sends through a
callable, so tests can run it without sockets. The rules it follows are PX4's (its commander and
MAVSDK's client): COMMAND_ACK per command id, MAVSDK's 0.5 s x 4 retry schedule, custom_mode =
main << 16 | sub << 24, STATUSTEXT for every refusal.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from etmav.mav.ignored import IgnoredTraffic

log = logging.getLogger("etmav.session")

#: MAV_COMP_ID_AUTOPILOT1: the only component whose heartbeat is the vehicle's
AUTOPILOT_COMPONENT_ID = 1
#: MAV_AUTOPILOT_PX4
AUTOPILOT_PX4 = 12
#: MAV_TYPE_ONBOARD_CONTROLLER: what our own heartbeat says we are.
TYPE_ONBOARD_CONTROLLER = 18
#: MAV_AUTOPILOT_INVALID: a component that is not an autopilot.
AUTOPILOT_INVALID = 8
#: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and MAV_MODE_FLAG_SAFETY_ARMED
MODE_FLAG_CUSTOM = 1
MODE_FLAG_ARMED = 128
#: MAV_TYPE values that are ground stations or companions, never the vehicle.
_NOT_A_VEHICLE = {6, 18, 26, 27}

#: PX4 main/sub modes (px4_custom_mode.h): name -> (main, sub)
PX4_MODES: dict[str, tuple[int, int]] = {
    "MANUAL": (1, 0),
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "TAKEOFF": (4, 2),
    "HOLD": (4, 3),
    "MISSION": (4, 4),
    "RETURN": (4, 5),
    "LAND": (4, 6),
    "ACRO": (5, 0),
    "OFFBOARD": (6, 0),
    "STABILIZED": (7, 0),
}
_MODE_NAMES = {v: k for k, v in PX4_MODES.items()}

#: MAVSDK's command schedule: a retry after 0.5 s, 4 tries in all.
COMMAND_RETRY_S = 0.5
COMMAND_TRIES = 4

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}


#: MAV_PARAM_TYPE_UINT8 .. INT32: PX4 sends these byte-wise in PARAM_VALUE's float field
#: (mavlink_parameters.cpp), not converted to a float.
_BYTEWISE_TYPES = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def param_value(raw: float, param_type: int) -> float:
    """A PARAM_VALUE's value: an integer type's bytes read back as that integer (PX4 packs
    INT32 byte-wise: COM_OBL_RC_ACT = 5 arrives as the float 7e-45), a REAL32 as it is."""
    fmt = _BYTEWISE_TYPES.get(param_type)
    if fmt is None:
        return float(raw)
    data = struct.pack("<f", raw)
    return float(struct.unpack_from(fmt, data)[0])


def mode_name(custom_mode: int) -> str:
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    name = _MODE_NAMES.get((main, sub)) or _MODE_NAMES.get((main, 0))
    if main == 4 and sub not in (2, 3, 4, 5, 6):
        name = None
    return name or f"UNKNOWN({main}.{sub})"


def custom_mode_of(name: str) -> int:
    main, sub = PX4_MODES[name]
    return main << 16 | sub << 24


@dataclass
class Command:
    """One command in flight. ``result`` is None while pending, a MAV_RESULT or ``'TIMEOUT'``."""

    command: int
    params: tuple[float, ...]
    sent_t: float
    tries: int = 1
    result: int | str | None = None
    done_t: float | None = None
    statustext: list[str] = field(default_factory=list)

    @property
    def pending(self) -> bool:
        return self.result is None

    @property
    def accepted(self) -> bool:
        return self.result == MAV_RESULT_ACCEPTED

    def describe(self) -> str:
        res = self.result
        name = MAV_RESULT_NAMES.get(res, str(res)) if isinstance(res, int) else str(res)
        text = f": {'; '.join(self.statustext)}" if self.statustext else ""
        return f"command {self.command} -> {name}{text}"


#: STATUSTEXT carries 50 bytes of text; a longer one comes in chunks of one ``id``
#: (MAVLink 2 extension fields ``id`` and ``chunk_seq``), the last one shorter than 50.
STATUSTEXT_CHUNK = 50
#: The texts kept for the result (the newest ones).
MAX_TEXTS = 200


class TextAssembler:
    """STATUSTEXT chunks into whole texts: a text with ``id`` 0 stands alone; chunks of one id
    are joined in ``chunk_seq`` order until a chunk shorter than 50 bytes ends it (or a chunk
    of another id arrives: the text so far is given as it is)."""

    def __init__(self) -> None:
        self._id = 0
        self._parts: dict[int, str] = {}

    def add(self, msg: Any) -> str | None:
        """The whole text this chunk completes, if it does (else None)."""
        raw = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
        text = raw.split("\x00", 1)[0]
        tid, seq = int(getattr(msg, "id", 0) or 0), int(getattr(msg, "chunk_seq", 0) or 0)
        if tid == 0:
            return text
        done: str | None = None
        if tid != self._id and self._parts:
            done = self._flush()
        self._id = tid
        self._parts[seq] = text
        if len(text.encode("utf-8")) < STATUSTEXT_CHUNK:
            whole = self._flush()
            return whole if done is None else f"{done} | {whole}"
        return done

    def _flush(self) -> str:
        out = "".join(self._parts[k] for k in sorted(self._parts))
        self._parts.clear()
        return out


@dataclass
class VehicleState:
    """What the newest heartbeat said."""

    system_id: int
    component_id: int
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    heartbeat_t: float = -math.inf
    heartbeats: int = 0
    #: local time of the newest valid frame of the autopilot (of any message)
    frame_t: float = -math.inf

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MODE_FLAG_ARMED)

    @property
    def mode(self) -> str:
        return mode_name(self.custom_mode)


class Px4Session:
    """Heartbeat tracking, mode and arming state, commands with ACK, retries and STATUSTEXT.

    ``target_system``: the vehicle to talk to (None: the first PX4 autopilot heard);
    ``target_component``: the autopilot's component id (heartbeats of other components of the
    same system, a camera or a second flight stack, are ignored).
    ``send``: a callable taking a pymavlink message (normally ``Link.send``).
    """

    def __init__(
        self,
        mav: Any,
        send: Callable[[Any], None],
        *,
        target_system: int | None = None,
        target_component: int = AUTOPILOT_COMPONENT_ID,
        retry_s: float = COMMAND_RETRY_S,
        tries: int = COMMAND_TRIES,
        on_mode_change: Callable[[float, str, str], None] | None = None,
    ) -> None:
        self.mav = mav
        self._send = send
        self.target_system = target_system
        self.target_component = target_component
        self.retry_s = retry_s
        self.tries = tries
        self.vehicle: VehicleState | None = None
        self.commands: dict[int, Command] = {}
        self._queued: dict[int, deque[Command]] = {}
        self.statustexts: list[tuple[float, int, str]] = []
        self._texts = TextAssembler()
        self.on_mode_change = on_mode_change
        self.params: dict[str, float] = {}
        #: AUTOPILOT_VERSION's uid, once the autopilot sent one (None: not yet)
        self.autopilot_uid: int | None = None
        self._last_heartbeat_sent = -math.inf
        #: what was heard and not acted on (behind a router: everyone else's traffic)
        self.ignored = IgnoredTraffic(log)

    # -- incoming ------------------------------------------------------------------------------
    def _from_vehicle(self, msg: Any) -> bool:
        v = self.vehicle
        return v is not None and (msg.get_srcSystem(), msg.get_srcComponent()) == (
            v.system_id,
            v.component_id,
        )

    def _for_us(self, msg: Any) -> bool:
        """A COMMAND_ACK addressed to someone else (MAVLink 2's target fields) is not ours: a
        ground station behind the same router sends commands of its own."""
        target = int(getattr(msg, "target_system", 0) or 0)
        comp = int(getattr(msg, "target_component", 0) or 0)
        return target in (0, self.mav.srcSystem) and comp in (0, self.mav.srcComponent)

    def on_message(self, msg: Any, now: float) -> None:
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, now)
        elif not self._from_vehicle(msg):
            if self.vehicle is not None:
                self._ignore(msg, "not the autopilot")
            return
        elif kind == "COMMAND_ACK":
            if not self._for_us(msg):
                self._ignore(msg, f"addressed to {msg.target_system}/{msg.target_component}")
                return
            cmd = self.commands.get(int(msg.command))
            if cmd is not None and cmd.pending and int(msg.result) != MAV_RESULT_IN_PROGRESS:
                cmd.result = int(msg.result)
                cmd.done_t = now
                if not cmd.accepted:
                    log.warning("%s", cmd.describe())
                self._next_queued(cmd.command, now)
        elif kind == "STATUSTEXT":
            text = self._texts.add(msg)
            if text is not None:
                self._on_text(now, int(msg.severity), text)
        elif kind == "AUTOPILOT_VERSION":
            self.autopilot_uid = int(msg.uid)
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else bytes(msg.param_id).decode()
            self.params[name.rstrip("\x00")] = param_value(msg.param_value, int(msg.param_type))

    def _on_text(self, now: float, severity: int, text: str) -> None:
        self.statustexts.append((now, severity, text))
        if len(self.statustexts) > MAX_TEXTS:  # a chatty autopilot must not grow memory
            del self.statustexts[: len(self.statustexts) - MAX_TEXTS]
        log.info("autopilot says: %s", text)
        for cmd in self.commands.values():
            if cmd.pending or (cmd.done_t is not None and now - cmd.done_t < 0.2):
                cmd.statustext.append(text)

    def _ignore(self, msg: Any, why: str) -> None:
        self.ignored.note(msg.get_type(), (msg.get_srcSystem(), msg.get_srcComponent()), why)

    def _on_heartbeat(self, msg: Any, now: float) -> None:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if msg.type in _NOT_A_VEHICLE or msg.autopilot == AUTOPILOT_INVALID:
            self._ignore(msg, f"MAV_TYPE {msg.type}: not a vehicle")
            return
        if compid != self.target_component:  # the autopilot is component 1; others can mislead
            self._ignore(msg, f"component {compid} is not the autopilot")
            return
        if self.vehicle is None:
            if self.target_system is not None and sysid != self.target_system:
                self._ignore(msg, f"system {sysid}, not the autopilot's {self.target_system}")
                return
            if msg.autopilot != AUTOPILOT_PX4:
                log.warning(
                    "system %d is autopilot type %d, not PX4: thrust semantics may differ "
                    "(ArduPilot reads SET_ATTITUDE_TARGET thrust as a climb rate)",
                    sysid,
                    msg.autopilot,
                )
            self.vehicle = VehicleState(sysid, compid)
            self.target_system = sysid
            log.info("autopilot found: system %d component %d", sysid, compid)
        elif sysid != self.vehicle.system_id:
            self._ignore(msg, f"system {sysid}, not the autopilot's {self.vehicle.system_id}")
            return
        v = self.vehicle
        old = v.mode if v.heartbeats else None
        v.custom_mode, v.base_mode, v.system_status = (
            int(msg.custom_mode),
            int(msg.base_mode),
            int(msg.system_status),
        )
        v.heartbeat_t = now
        v.frame_t = max(v.frame_t, now)
        v.heartbeats += 1
        if old is not None and old != v.mode:
            log.info("mode %s -> %s", old, v.mode)
            if self.on_mode_change is not None:
                self.on_mode_change(now, old, v.mode)

    # -- outgoing ------------------------------------------------------------------------------
    def _target(self) -> tuple[int, int]:
        if self.vehicle is None:
            raise RuntimeError("no autopilot yet: wait for its heartbeat first")
        return self.vehicle.system_id, self.vehicle.component_id

    def _send_command(self, cmd: Command) -> None:
        sysid, compid = self._target()
        p = list(cmd.params) + [0.0] * (7 - len(cmd.params))
        confirmation = min(cmd.tries - 1, 255)
        self._send(self.mav.command_long_encode(sysid, compid, cmd.command, confirmation, *p))

    def command(
        self, now: float, command: int, *params: float, queue: bool = False, first: bool = False
    ) -> Command:
        """Send COMMAND_LONG now, replacing any pending command with the same id; with ``queue``
        it waits until that one is answered instead (a COMMAND_ACK names only the command id, so
        two of the same id in flight could not be told apart), at the queue's head if ``first``.
        """
        cmd = Command(int(command), tuple(float(v) for v in params), now)
        busy = self.commands.get(cmd.command)
        if queue and busy is not None and busy.pending:
            q = self._queued.setdefault(cmd.command, deque())
            if first:
                q.appendleft(cmd)
            else:
                q.append(cmd)
            return cmd
        self.commands[cmd.command] = cmd
        self._send_command(cmd)
        return cmd

    def _next_queued(self, command: int, now: float) -> None:
        q = self._queued.get(command)
        if q:
            cmd = q.popleft()
            cmd.sent_t = now
            self.commands[command] = cmd
            self._send_command(cmd)

    def poll(self, now: float) -> None:
        """Retry pending commands every ``retry_s``; after ``tries`` they time out."""
        for cmd in list(self.commands.values()):
            if not cmd.pending or now - cmd.sent_t < self.retry_s:
                continue
            if cmd.tries >= self.tries:
                cmd.result = "TIMEOUT"
                cmd.done_t = now
                log.warning("%s", cmd.describe())
                self._next_queued(cmd.command, now)
                continue
            cmd.tries += 1
            cmd.sent_t = now
            self._send_command(cmd)

    def set_mode(self, now: float, name: str) -> Command:
        main, sub = PX4_MODES[name]
        return self.command(now, mavlink.MAV_CMD_DO_SET_MODE, MODE_FLAG_CUSTOM, main, sub)

    def request_autopilot_version(self, now: float) -> Command:
        """AUTOPILOT_VERSION now (MAV_CMD_REQUEST_MESSAGE): its uid tells which autopilot this
        is (``autopilot_uid`` once it came)."""
        return self.command(
            now,
            mavlink.MAV_CMD_REQUEST_MESSAGE,
            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            queue=True,
        )

    def request_heartbeat(self, now: float) -> Command:
        """A heartbeat now, beside the 1 Hz ones (MAV_CMD_REQUEST_MESSAGE)."""
        return self.command(now, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HEARTBEAT)

    def arm(self, now: float) -> Command:
        return self.command(now, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0)

    def set_message_interval(
        self, now: float, msg_id: int, rate_hz: float, *, first: bool = False
    ) -> Command:
        """Ask for ``msg_id`` at ``rate_hz`` (0: off), after the requests before it (``first``:
        before them); a request of the same message still waiting its turn is dropped, the
        newest rate wins."""
        interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz  # -1: stop the stream
        q = self._queued.get(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL)
        if q:
            for old in [c for c in q if c.params[0] == float(msg_id)]:
                q.remove(old)
                old.result, old.done_t = "SUPERSEDED", now
        return self.command(
            now,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
            float(msg_id),
            interval_us,
            queue=True,
            first=first,
        )

    def request_param(self, name: str) -> None:
        sysid, compid = self._target()
        self._send(self.mav.param_request_read_encode(sysid, compid, name.encode(), -1))

    def heartbeat(self, now: float, period_s: float = 1.0) -> None:
        """Our own 1 Hz heartbeat (a companion that goes quiet is a lost companion)."""
        if now - self._last_heartbeat_sent >= period_s:
            self._last_heartbeat_sent = now
            self._send(
                self.mav.heartbeat_encode(TYPE_ONBOARD_CONTROLLER, AUTOPILOT_INVALID, 0, 0, 4)
            )

    def heartbeat_age(self, now: float) -> float:
        return math.inf if self.vehicle is None else now - self.vehicle.heartbeat_t

    def frame_age(self, now: float) -> float:
        """Since the newest valid frame of the autopilot, of any message."""
        return math.inf if self.vehicle is None else now - self.vehicle.frame_t
