"""The MAVLink face of one simulated vehicle: its links, what goes out on them when, and which
handler each incoming message reaches - the way PX4's mavlink module does it.

Every link has its own stream table (SET_MESSAGE_INTERVAL applies per link) and HEARTBEAT goes
out at 1 Hz on every link whatever the settings (:mod:`sim.mav.telemetry` builds the messages).
Incoming datagrams are split into frames and decoded by pymavlink; malformed, truncated, unknown
or foreign-addressed frames are counted in :attr:`VehicleEndpoint.counters` and dropped, and no
input may stop the simulation. The protocols live in their own modules: commands
(:mod:`~sim.mav.command_handlers`), parameters (:mod:`~sim.mav.param_protocol`), missions
(:mod:`~sim.mav.mission_protocol`), FTP (:mod:`~sim.mav.ftp`); the offboard setpoints, SET_MODE,
TIMESYNC and PING are handled here. What the commander says (STATUSTEXT) and the mission's
progress (MISSION_ITEM_REACHED, MISSION_CURRENT on change) go out on every link.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping, Sequence
from typing import Any

from etmav.mav.wire import Decoder, FrameError, MessageSpec, split_datagram
from etmav.mav.wire import spec as codec
from sim.commander import Commander
from sim.counts import Counts
from sim.estimator_status import ACCURACY_FLOOR_M
from sim.geo import GeoReference
from sim.mav.command_handlers import CommandHandler
from sim.mav.ftp import FtpServer
from sim.mav.link import Address, Link
from sim.mav.link_signing import REFUSALS, SIGNED, VehicleSigning
from sim.mav.mission_protocol import MissionProtocol
from sim.mav.param_protocol import ParamProtocol
from sim.mav.protocol import Handler, ProtocolContext, for_us
from sim.mav.telemetry import C_MISSION_CURRENT, Telemetry
from sim.mission import MissionStore
from sim.modes import MAV_CMD_DO_SET_MODE
from sim.params import ParamStore
from sim.rotation import yaw_from_quat
from sim.setpoints import (
    MAV_FRAME_LOCAL_NED,
    PX4_TEXTS,
    Pose,
    position_target_global,
    position_target_local,
    validate_attitude_target,
)
from sim.sim_time import is_due
from sim.vehicle import SimVehicle, VehicleState

log = logging.getLogger("sim.mavlink")

STATUSTEXT_CHUNK = 50  # bytes of text per STATUSTEXT
SETPOINT_TEXT_INTERVAL_S = 1.0  # PX4 says why it drops a setpoint; here at most once a second
C_STATUSTEXT = codec("STATUSTEXT")
C_MISSION_ITEM_REACHED = codec("MISSION_ITEM_REACHED")
C_TIMESYNC = codec("TIMESYNC")
C_PING = codec("PING")
MAV_SEVERITY_CRITICAL = 2


class VehicleEndpoint:
    """All links of one vehicle: streams out, commands / setpoints / parameters / missions in."""

    def __init__(  # noqa: PLR0913 - keyword-only wiring of one vehicle's parts
        self,
        *,
        vehicle: SimVehicle,
        commander: Commander,
        params: ParamStore,
        links: Sequence[Link],
        system_id: int,
        geo: GeoReference,
        local_origin_ned_m: Sequence[float],
        home_ned_m: Sequence[float],
        boot_unix_s: float,
        name: str,
        mission: MissionStore | None = None,
        signing: VehicleSigning | None = None,
        uid: int | None = None,
        estimator_accuracy_m: tuple[float, float] = (ACCURACY_FLOOR_M, ACCURACY_FLOOR_M),
        local_yaw_deg: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.commander = commander
        self.params = params
        self.links = list(links)
        self.system_id = system_id
        self.name = name
        self.counters = Counts()
        self.signing = signing
        self.telemetry = Telemetry(
            vehicle=vehicle,
            commander=commander,
            system_id=system_id,
            geo=geo,
            local_origin_ned_m=local_origin_ned_m,
            home_ned_m=home_ned_m,
            boot_unix_s=boot_unix_s,
            uid=uid,
            estimator_accuracy_m=estimator_accuracy_m,
            local_yaw_deg=local_yaw_deg,
        )
        self.origin = self.telemetry.origin
        self._decoder = Decoder()
        self._state: VehicleState | None = None
        self._state_time = -1.0
        self._frame = b""
        self._statustext_ids: dict[str, int] = {}
        self._mission_current: tuple[Any, ...] | None = None
        self._mission_key: tuple[int, int, bool, bool] | None = None
        self._mission_mode: object = None
        self._setpoint_text_at: dict[str, float] = {}
        self._handlers = self._protocols(mission if mission is not None else commander.mission)

    def _protocols(self, store: MissionStore) -> dict[str, Handler]:
        """The protocol handlers, and which message reaches which."""
        ctx = ProtocolContext(self.system_id, self.name, self.send, self.counters)
        self.commands = CommandHandler(
            ctx,
            commander=self.commander,
            telemetry=self.telemetry,
            state=self.state,
            send_built=self.send_built,
        )
        self.param_protocol = ParamProtocol(ctx, self.params, lambda: self._frame)
        self.mission_protocol = MissionProtocol(ctx, store)
        self.ftp = FtpServer(ctx)
        return {
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_position_target_global,
            "SET_MODE": self._on_set_mode,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "HEARTBEAT": self._on_heartbeat,
            **self.commands.handlers(),
            **self.param_protocol.handlers(),
            **self.mission_protocol.handlers(),
            **self.ftp.handlers(),
        }

    def state(self) -> VehicleState:
        t = self.vehicle.time_s
        if t != self._state_time or self._state is None:
            self._state = self.vehicle.state
            self._state_time = t
        return self._state

    def send(self, link: Link, spec: MessageSpec, fields: Mapping[str, Any], now_s: float) -> None:
        """A message given by field name (the protocols' replies)."""
        link.send(link.encoder.frame(spec, *spec.values(dict(fields))), now_s)

    def send_built(self, link: Link, spec: MessageSpec, args: Sequence[Any], now_s: float) -> None:
        """A message given as values in wire order (the telemetry builders' output)."""
        link.send(link.encoder.frame(spec, *args), now_s)

    def _broadcast(self, spec: MessageSpec, args: Sequence[Any], now_s: float) -> None:
        for link in self.links:
            self.send_built(link, spec, args, now_s)

    # -- scheduling -----------------------------------------------------------------------------
    def next_event_s(self) -> float:
        t = math.inf
        for link in self.links:
            t = min(t, link.streams.next_due_s(), link.next_release_s())
        return t

    def emit_due(self, now_s: float) -> None:
        """Every stream message due at ``now_s`` out on every link; delayed traffic released."""
        builders = self.telemetry.builders
        for link in self.links:
            due = link.streams.pop_due(now_s)
            if due:
                st = self.state()
                enc = link.encoder
                for msg_id in due:
                    c, args = builders[msg_id](st, now_s)
                    link.send(enc.frame(c, *args), now_s)
            if is_due(link.next_release_s(), now_s):
                for data, addr in link.release_due(now_s):
                    self.handle_datagram(link, data, addr, now_s)

    def tick(self, now_s: float) -> None:
        """After the commander's tick: what it said and the mission's progress go out."""
        self.flush_statustexts(now_s)
        self._flush_mission(now_s)
        self.mission_protocol.expire(now_s)

    def flush_statustexts(self, now_s: float) -> None:
        out = self.commander.outbox
        if not out:
            return
        for st in out:
            text = st.text.encode("utf-8")
            for link in self.links:
                # PX4's STATUSTEXT stream: a new id per text and link, 50-byte chunks numbered
                # from 0 (a chunk shorter than 50 bytes, NUL-padded, ends the text)
                sid = self._statustext_ids.get(link.name, 0) % 65535 + 1
                self._statustext_ids[link.name] = sid
                rest, seq = text, 0
                while True:
                    chunk = rest[:STATUSTEXT_CHUNK]
                    link.send(link.encoder.frame(C_STATUSTEXT, st.severity, chunk, sid, seq), now_s)
                    rest = rest[STATUSTEXT_CHUNK:]
                    seq += 1
                    if not rest or seq > 255:
                        break
        out.clear()

    def _flush_mission(self, now_s: float) -> None:
        reached = self.commander.navigator.mission.reached
        for seq in reached:
            self._broadcast(C_MISSION_ITEM_REACHED, (seq,), now_s)
        reached.clear()
        runner, store = self.commander.navigator.mission, self.commander.mission
        key = (store.generation, store.current_seq, runner.finished, runner.active)
        if key == self._mission_key and self.commander.mode is self._mission_mode:
            return  # nothing MISSION_CURRENT shows has changed (checked at 100 Hz: keep it cheap)
        self._mission_key, self._mission_mode = key, self.commander.mode
        spec, args = self.telemetry.builders[C_MISSION_CURRENT.msg_id](self.state(), now_s)
        if args != self._mission_current:
            if self._mission_current is not None:
                self._broadcast(spec, args, now_s)
            self._mission_current = args

    # -- receiving ----------------------------------------------------------------------------
    def handle_datagram(self, link: Link, data: bytes, addr: Address, now_s: float) -> None:
        """Decode and act on one datagram; never raises for bad input (it is counted). The first
        datagram with a valid frame makes its sender the link's partner (:mod:`sim.mav.link`);
        with signing on, valid is signed with the key, and every other frame is refused and
        counted (``rx_unsigned``, ``rx_bad_signature``, ``rx_replayed``) unless PX4's
        accept-unsigned rule takes it (``rx_unsigned_accepted``: :mod:`sim.mav.link_signing`)."""
        frames, problems = split_datagram(data)
        for p in problems:
            self.counters.add(f"rx_{p}")
        valid = False
        signing = self.signing
        for frame in frames:
            verdict = SIGNED if signing is None else signing.verdict(frame)
            if verdict in REFUSALS:
                self.counters.add(f"rx_{verdict}")
                continue
            try:
                msg = self._decoder.decode(frame)
            except FrameError as exc:
                self.counters.add(f"rx_{exc.reason}")
                continue
            if signing is not None:
                self.counters.add(f"rx_{verdict}")
            if not valid and verdict == SIGNED:
                valid = True
                link.heard_valid_frame(addr)
            self.counters.add("rx_messages")
            self._frame = frame
            self._dispatch(link, msg, now_s)
        self.tick(now_s)

    def _dispatch(self, link: Link, msg: Any, now_s: float) -> None:
        name = msg.get_type()
        handler = self._handlers.get(name)
        if handler is None:
            self.counters.add("rx_ignored")
            return
        try:
            handler(link, msg, now_s)
        except Exception as exc:  # noqa: BLE001
            # Defence in depth: no input may stop the simulation; count it and say so.
            self.counters.add("rx_handler_errors")
            log.warning("%s: dropped %s: %s: %s", self.name, name, type(exc).__name__, exc)

    def _addressed_to_us(self, target_system: int, target_component: int) -> bool:
        ok = for_us(target_system, target_component, self.system_id)
        if not ok:
            self.counters.add("rx_foreign")
        return ok

    def _on_heartbeat(self, link: Link, msg: Any, now_s: float) -> None:
        self.counters.add("rx_heartbeats")

    def _on_set_mode(self, link: Link, msg: Any, now_s: float) -> None:
        """PX4 turns SET_MODE into DO_SET_MODE (base mode, main, sub) and the commander's ACK of
        that command goes back to the sender."""
        if msg.target_system != self.system_id:
            self.counters.add("rx_foreign")
            return
        custom = msg.custom_mode
        mode = (float(msg.base_mode), float((custom >> 16) & 0xFF), float((custom >> 24) & 0xFF))
        p = (*mode, *(math.nan,) * 4)
        outcome = self.commander.handle_command(MAV_CMD_DO_SET_MODE, p, now_s, self.state())
        self.commands.ack(link, msg, MAV_CMD_DO_SET_MODE, outcome.result, now_s)

    # -- offboard setpoints ----------------------------------------------------------------------
    def _on_set_attitude_target(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        sp = validate_attitude_target(
            now_s,
            msg.type_mask,
            msg.q,
            (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate),
            msg.thrust,
        )
        if isinstance(sp, str):
            self.counters.add(f"rx_setpoint_{sp}")
            return
        if sp.quat_wxyz is not None:  # an attitude in the local frame: the commander's is world
            sp = dataclasses.replace(sp, quat_wxyz=self.telemetry.frame.quat_out(sp.quat_wxyz))
        self.counters.add("rx_setpoints")
        self.commander.on_setpoint(sp, self.state())

    def _pose(self) -> Pose:
        st = self.state()
        return Pose(st.pos_ned_m, yaw_from_quat(st.quat_wxyz))

    def _on_position_target_local(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        fields = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw]
        frame = self.telemetry.frame
        if msg.coordinate_frame == MAV_FRAME_LOCAL_NED and frame.yaw_deg != 0.0:
            for k in (0, 3, 6):  # the local frame's axes turned into the world's
                fields[k : k + 3] = frame.vector_out(fields[k : k + 3])
            fields[9] += math.radians(frame.yaw_deg)
        o = self.origin
        sp = position_target_local(
            now_s,
            msg.coordinate_frame,
            msg.type_mask,
            (*fields, msg.yaw_rate),
            origin_ned_m=(o[0], o[1], o[2]),
            pose=self._pose(),
        )
        self._position_target(sp, msg.coordinate_frame, now_s)

    def _on_position_target_global(self, link: Link, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        fields = (msg.alt, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)
        sp = position_target_global(
            now_s,
            msg.coordinate_frame,
            msg.type_mask,
            (msg.lat_int, msg.lon_int),
            fields,
            to_ned=self.telemetry.geo.to_ned_e7,
            home_alt_amsl_m=self.commander.home.alt_amsl_m,
        )
        self._position_target(sp, msg.coordinate_frame, now_s)

    def _position_target(self, sp: Any, frame: int, now_s: float) -> None:
        if isinstance(sp, str):
            self.counters.add(f"rx_setpoint_{sp}")
            text = PX4_TEXTS.get(sp)
            last = self._setpoint_text_at.get(sp, -math.inf)
            if text is not None and now_s - last >= SETPOINT_TEXT_INTERVAL_S:
                self._setpoint_text_at[sp] = now_s
                self.commander.say(MAV_SEVERITY_CRITICAL, text.format(frame=frame))
            return
        self.counters.add("rx_setpoints")
        self.commander.on_setpoint(sp, self.state())

    # -- small protocols ----------------------------------------------------------------------
    def _on_timesync(self, link: Link, msg: Any, now_s: float) -> None:
        if msg.tc1 != 0:
            return  # an answer to our own request
        self.send(link, C_TIMESYNC, {"tc1": int(now_s * 1e9), "ts1": msg.ts1}, now_s)

    def _on_ping(self, link: Link, msg: Any, now_s: float) -> None:
        if msg.target_system != 0 or msg.target_component != 0:
            return  # a reply to someone's ping, or addressed elsewhere
        fields = {"time_usec": msg.time_usec, "seq": msg.seq}
        fields |= {"target_system": msg.get_srcSystem(), "target_component": msg.get_srcComponent()}
        self.send(link, C_PING, fields, now_s)
