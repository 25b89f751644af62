"""The MAVLink face of one simulated vehicle, answering the way PX4's mavlink module does.

Telemetry is computed from the vehicle's true state (HIGHRES_IMU from the IMU model: specific force
and body rates with the configured noise), stamped with the vehicle's simulated time. Every link has
its own stream table (SET_MESSAGE_INTERVAL applies per link) and HEARTBEAT goes out at 1 Hz on every
link whatever the settings. Incoming datagrams are split into frames and decoded by pymavlink;
malformed, truncated, unknown or foreign-addressed frames are counted in :attr:`counters` and dropped.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from sim.commander import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    Commander,
    Mode,
    validate_attitude_target,
)
from etmav.mav.wire import Decoder, FrameError, frame_payload, split_datagram
from etmav.mav.wire import spec as codec
from sim.mav.link import UdpLink
from sim.params import (
    ParamError,
    ParamStore,
    decode_param_id,
    encode_param_id,
    from_wire,
    wire_value,
)

log = logging.getLogger("sim.mavlink")

# MAVLink constants (common.xml / minimal.xml)
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAVLINK_VERSION = 3
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_VTOL_STATE_UNDEFINED = 0
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MAV_CMD_GET_HOME_POSITION = 410
MAV_CMD_GET_MESSAGE_INTERVAL = 510
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512

# MAV_SYS_STATUS_SENSOR bits PX4 reports for a healthy multicopter
SENSOR_3D_GYRO = 1
SENSOR_3D_ACCEL = 2
SENSOR_3D_MAG = 4
SENSOR_ABSOLUTE_PRESSURE = 8
SENSOR_GPS = 32
SENSOR_ANGULAR_RATE_CONTROL = 1024
SENSOR_ATTITUDE_STABILIZATION = 2048
SENSOR_YAW_POSITION = 4096
SENSOR_Z_ALTITUDE_CONTROL = 8192
SENSOR_XY_POSITION_CONTROL = 16384
SENSOR_MOTOR_OUTPUTS = 32768
SENSOR_AHRS = 2097152
SENSOR_BATTERY = 33554432
SENSOR_PREARM_CHECK = 268435456
SENSORS_PRESENT = (
    SENSOR_3D_GYRO
    | SENSOR_3D_ACCEL
    | SENSOR_3D_MAG
    | SENSOR_ABSOLUTE_PRESSURE
    | SENSOR_GPS
    | SENSOR_ANGULAR_RATE_CONTROL
    | SENSOR_ATTITUDE_STABILIZATION
    | SENSOR_YAW_POSITION
    | SENSOR_Z_ALTITUDE_CONTROL
    | SENSOR_XY_POSITION_CONTROL
    | SENSOR_MOTOR_OUTPUTS
    | SENSOR_AHRS
    | SENSOR_BATTERY
    | SENSOR_PREARM_CHECK
)

# MAV_PROTOCOL_CAPABILITY: MISSION_FLOAT, PARAM_FLOAT, MISSION_INT, COMMAND_INT,
# PARAM_ENCODE_BYTEWISE, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, MAVLINK2
CAPABILITIES = 1 | 2 | 4 | 8 | 16 | 64 | 128 | 8192
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "v1.15.0", official release

EARTH_RADIUS_M = 6371000.0
EARTH_MAG_NED_GAUSS = (0.21, 0.01, 0.43)  # roughly Zurich, PX4 SITL's default home

STATUSTEXT_CHUNK = 50  # bytes of text per STATUSTEXT
UINT16_MAX = 65535
INT16_MAX = 32767


@dataclass(frozen=True)
class GeoReference:
    """Latitude, longitude and AMSL altitude of the world NED origin (the ground at (0, 0))."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0

    def to_global(self, pos_ned_m: Sequence[float]) -> tuple[float, float, float]:
        """Flat-earth projection (good to cm over a few km): (lat deg, lon deg, alt AMSL m)."""
        lat0 = math.radians(self.lat_deg)
        lat = self.lat_deg + math.degrees(pos_ned_m[0] / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(pos_ned_m[1] / (EARTH_RADIUS_M * math.cos(lat0)))
        return lat, lon, self.alt_amsl_m - pos_ned_m[2]


def euler_of(q: Sequence[float]) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    pitch = math.asin(1.0 if s > 1.0 else max(s, -1.0))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def ned_to_body(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    """R(q)^T v for q rotating body FRD into NED."""
    w, x, y, z = q
    vx, vy, vz = v
    r00 = 1 - 2 * (y * y + z * z)
    r01 = 2 * (x * y - w * z)
    r02 = 2 * (x * z + w * y)
    r10 = 2 * (x * y + w * z)
    r11 = 1 - 2 * (x * x + z * z)
    r12 = 2 * (y * z - w * x)
    r20 = 2 * (x * z - w * y)
    r21 = 2 * (y * z + w * x)
    r22 = 1 - 2 * (x * x + y * y)
    return (
        r00 * vx + r10 * vy + r20 * vz,
        r01 * vx + r11 * vy + r21 * vz,
        r02 * vx + r12 * vy + r22 * vz,
    )


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


# PARAM_VALUE with the value as raw bytes (PX4's byte-wise INT32 encoding survives untouched)
_PARAM_VALUE_RAW = dataclasses.replace(codec("PARAM_VALUE"), packer=struct.Struct("<4sHH16sB"))
_PARAM_SET_LEN = codec("PARAM_SET").packer.size

C_HEARTBEAT = codec("HEARTBEAT")
C_SYS_STATUS = codec("SYS_STATUS")
C_SYSTEM_TIME = codec("SYSTEM_TIME")
C_ATTITUDE = codec("ATTITUDE")
C_ATTITUDE_QUATERNION = codec("ATTITUDE_QUATERNION")
C_HIGHRES_IMU = codec("HIGHRES_IMU")
C_GLOBAL_POSITION_INT = codec("GLOBAL_POSITION_INT")
C_LOCAL_POSITION_NED = codec("LOCAL_POSITION_NED")
C_ODOMETRY = codec("ODOMETRY")
C_ALTITUDE = codec("ALTITUDE")
C_ATTITUDE_TARGET = codec("ATTITUDE_TARGET")
C_VFR_HUD = codec("VFR_HUD")
C_TIMESYNC = codec("TIMESYNC")
C_EXTENDED_SYS_STATE = codec("EXTENDED_SYS_STATE")
C_HOME_POSITION = codec("HOME_POSITION")
C_BATTERY_STATUS = codec("BATTERY_STATUS")
C_GPS_RAW_INT = codec("GPS_RAW_INT")
C_COMMAND_ACK = codec("COMMAND_ACK")
C_STATUSTEXT = codec("STATUSTEXT")
C_AUTOPILOT_VERSION = codec("AUTOPILOT_VERSION")
C_MESSAGE_INTERVAL = codec("MESSAGE_INTERVAL")
C_PING = codec("PING")
C_MISSION_COUNT = codec("MISSION_COUNT")

HEARTBEAT_ID = C_HEARTBEAT.msg_id
_NAN_COV = (math.nan,) + (0.0,) * 20


class VehicleEndpoint:
    """All links of one vehicle: streams out, commands / setpoints / parameters in."""

    def __init__(
        self,
        *,
        vehicle: Any,
        commander: Commander,
        params: ParamStore,
        links: Sequence[UdpLink],
        system_id: int,
        geo: GeoReference,
        local_origin_ned_m: Sequence[float],
        home_ned_m: Sequence[float],
        boot_unix_s: float,
        name: str,
    ) -> None:
        self.vehicle = vehicle
        self.commander = commander
        self.params = params
        self.links = list(links)
        self.system_id = system_id
        self.geo = geo
        self.origin = tuple(float(v) for v in local_origin_ned_m)
        self.home_world = tuple(float(v) for v in home_ned_m)
        self.home_global = geo.to_global(self.home_world)
        self.boot_unix_s = boot_unix_s
        self.name = name
        self.counters: dict[str, int] = {}
        self._decoder = Decoder()
        self._state: Any = None
        self._state_time = -1.0
        self._frame = b""
        self._statustext_ids: dict[str, int] = {}
        self._builders: dict[int, Callable[[Any, float], tuple[Any, tuple[Any, ...]]]] = {
            C_HEARTBEAT.msg_id: self._heartbeat,
            C_SYS_STATUS.msg_id: self._sys_status,
            C_SYSTEM_TIME.msg_id: self._system_time,
            C_ATTITUDE.msg_id: self._attitude,
            C_ATTITUDE_QUATERNION.msg_id: self._attitude_quaternion,
            C_HIGHRES_IMU.msg_id: self._highres_imu,
            C_GLOBAL_POSITION_INT.msg_id: self._global_position_int,
            C_LOCAL_POSITION_NED.msg_id: self._local_position_ned,
            C_ODOMETRY.msg_id: self._odometry,
            C_ALTITUDE.msg_id: self._altitude,
            C_ATTITUDE_TARGET.msg_id: self._attitude_target,
            C_VFR_HUD.msg_id: self._vfr_hud,
            C_TIMESYNC.msg_id: self._timesync_request,
            C_EXTENDED_SYS_STATE.msg_id: self._extended_sys_state,
            C_HOME_POSITION.msg_id: self._home_position,
            C_BATTERY_STATUS.msg_id: self._battery_status,
            C_GPS_RAW_INT.msg_id: self._gps_raw_int,
            C_AUTOPILOT_VERSION.msg_id: self._autopilot_version,
        }
        self._handlers: dict[str, Callable[[UdpLink, Any, float], None]] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "TIMESYNC": self._on_timesync,
            "PING": self._on_ping,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "HEARTBEAT": self._on_heartbeat,
        }

    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def state(self) -> Any:
        t = self.vehicle.time_s
        if t != self._state_time:
            self._state = self.vehicle.state
            self._state_time = t
        return self._state

    # -- scheduling -----------------------------------------------------------------------------
    def next_event_s(self) -> float:
        t = math.inf
        for link in self.links:
            d = link.streams.next_due_s()
            t = min(t, d)
            r = link.next_release_s()
            t = min(t, r)
        return t

    def emit_due(self, now_s: float) -> None:
        """Send every stream message due at ``now_s`` on every link, and released delayed traffic."""
        for link in self.links:
            due = link.streams.pop_due(now_s)
            if due:
                st = self.state()
                enc = link.encoder
                for msg_id in due:
                    c, args = self._builders[msg_id](st, now_s)
                    link.send(enc.frame(c, *args), now_s)
            if link.next_release_s() <= now_s:
                for data, addr in link.release_due(now_s):
                    self.handle_datagram(link, data, addr, now_s)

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

    def _send(self, link: UdpLink, c: Any, args: Sequence[Any], now_s: float) -> None:
        link.send(link.encoder.frame(c, *args), now_s)

    # -- telemetry builders: (codec, positional args in wire order) ---------------------------
    def _heartbeat(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        cm = self.commander
        return C_HEARTBEAT, (
            cm.custom_mode,
            MAV_TYPE_QUADROTOR,
            MAV_AUTOPILOT_PX4,
            cm.base_mode,
            cm.system_status,
            MAVLINK_VERSION,
        )

    def _sys_status(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        health = SENSORS_PRESENT
        if self.commander.prearm_failure(t) is not None:
            health &= ~SENSOR_PREARM_CHECK
        return C_SYS_STATUS, (
            SENSORS_PRESENT,
            SENSORS_PRESENT,
            health,
            250,
            16200,
            500,
            0,
            0,
            0,
            0,
            0,
            0,
            100,
            0,
            0,
            0,
        )

    def _system_time(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        return C_SYSTEM_TIME, (int((self.boot_unix_s + t) * 1e6), int(t * 1000) & 0xFFFFFFFF)

    def _attitude(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        r, p, y = euler_of(st.quat_wxyz)
        w = st.rates_frd_rad_s
        return C_ATTITUDE, (int(t * 1000) & 0xFFFFFFFF, r, p, y, w[0], w[1], w[2])

    def _attitude_quaternion(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        q = st.quat_wxyz
        w = st.rates_frd_rad_s
        return C_ATTITUDE_QUATERNION, (
            int(t * 1000) & 0xFFFFFFFF,
            q[0],
            q[1],
            q[2],
            q[3],
            w[0],
            w[1],
            w[2],
            0.0,
            0.0,
            0.0,
            0.0,
        )

    def _highres_imu(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        sf, gyro = self.vehicle.imu_sample()
        m = ned_to_body(st.quat_wxyz, EARTH_MAG_NED_GAUSS)
        h = self.geo.alt_amsl_m - st.pos_ned_m[2]
        pressure_hpa = 1013.25 * (1.0 - 2.25577e-5 * h) ** 5.25588
        return C_HIGHRES_IMU, (
            int(t * 1e6),
            sf[0],
            sf[1],
            sf[2],
            gyro[0],
            gyro[1],
            gyro[2],
            m[0],
            m[1],
            m[2],
            pressure_hpa,
            0.0,
            h,
            15.0 - 0.0065 * h,
            0x1FFF,
            0,
        )

    def _global_position_int(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        lat, lon, alt = self.geo.to_global(st.pos_ned_m)
        v = st.vel_ned_m_s
        hdg = math.degrees(euler_of(st.quat_wxyz)[2]) % 360.0
        return C_GLOBAL_POSITION_INT, (
            int(t * 1000) & 0xFFFFFFFF,
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            round((alt - self.home_global[2]) * 1000),
            _i16(v[0] * 100),
            _i16(v[1] * 100),
            _i16(v[2] * 100),
            round(hdg * 100) % 36000,
        )

    def _local_position_ned(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        p = st.pos_ned_m
        o = self.origin
        v = st.vel_ned_m_s
        return C_LOCAL_POSITION_NED, (
            int(t * 1000) & 0xFFFFFFFF,
            p[0] - o[0],
            p[1] - o[1],
            p[2] - o[2],
            v[0],
            v[1],
            v[2],
        )

    def _odometry(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        p = st.pos_ned_m
        o = self.origin
        q = st.quat_wxyz
        vb = ned_to_body(q, st.vel_ned_m_s)
        w = st.rates_frd_rad_s
        return C_ODOMETRY, (
            int(t * 1e6),
            p[0] - o[0],
            p[1] - o[1],
            p[2] - o[2],
            q[0],
            q[1],
            q[2],
            q[3],
            vb[0],
            vb[1],
            vb[2],
            w[0],
            w[1],
            w[2],
            *_NAN_COV,
            *_NAN_COV,
            MAV_FRAME_LOCAL_NED,
            MAV_FRAME_BODY_FRD,
            0,
            0,
            100,
        )

    def _altitude(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        d = st.pos_ned_m[2]
        amsl = self.geo.alt_amsl_m - d
        return C_ALTITUDE, (
            int(t * 1e6),
            amsl,
            amsl,
            -(d - self.origin[2]),
            self.home_world[2] - d,
            math.nan,
            -d,
        )

    def _attitude_target(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        cm = self.commander
        sp = cm.setpoint
        if cm.armed and cm.mode is Mode.OFFBOARD and sp is not None:
            q = sp.quat_wxyz or st.quat_wxyz
            r = sp.rates_frd_rad_s
            return C_ATTITUDE_TARGET, (
                int(t * 1000) & 0xFFFFFFFF,
                q[0],
                q[1],
                q[2],
                q[3],
                r[0],
                r[1],
                r[2],
                sp.thrust_norm,
                sp.type_mask & 0xFF,
            )
        q = st.quat_wxyz
        return C_ATTITUDE_TARGET, (
            int(t * 1000) & 0xFFFFFFFF,
            q[0],
            q[1],
            q[2],
            q[3],
            0.0,
            0.0,
            0.0,
            st.thrust_norm,
            0,
        )

    def _vfr_hud(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        v = st.vel_ned_m_s
        gs = math.hypot(v[0], v[1])
        hdg = round(math.degrees(euler_of(st.quat_wxyz)[2]) % 360.0) % 360
        return C_VFR_HUD, (
            gs,
            gs,
            self.geo.alt_amsl_m - st.pos_ned_m[2],
            -v[2],
            hdg,
            round(max(0.0, min(1.0, st.thrust_norm)) * 100),
        )

    def _timesync_request(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        return C_TIMESYNC, (0, int(t * 1e9))

    def _extended_sys_state(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        return C_EXTENDED_SYS_STATE, (MAV_VTOL_STATE_UNDEFINED, self.commander.landed_state(st))

    def _home_position(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        lat, lon, alt = self.home_global
        h = self.home_world
        o = self.origin
        return C_HOME_POSITION, (
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            h[0] - o[0],
            h[1] - o[1],
            h[2] - o[2],
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            int(t * 1e6),
        )

    def _battery_status(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        return C_BATTERY_STATUS, (
            -1,
            -1,
            INT16_MAX,
            4050,
            4050,
            4050,
            4050,
            UINT16_MAX,
            UINT16_MAX,
            UINT16_MAX,
            UINT16_MAX,
            UINT16_MAX,
            UINT16_MAX,
            -1,
            0,
            1,
            1,
            100,
            0,
            1,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _gps_raw_int(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        lat, lon, alt = self.geo.to_global(st.pos_ned_m)
        v = st.vel_ned_m_s
        gs = math.hypot(v[0], v[1])
        cog = round(math.degrees(math.atan2(v[1], v[0])) % 360.0 * 100) % 36000
        return C_GPS_RAW_INT, (
            int(t * 1e6),
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            80,
            120,
            min(UINT16_MAX - 1, int(gs * 100)),
            cog if gs > 0.2 else UINT16_MAX,
            3,
            12,
            round(alt * 1000),
            500,
            800,
            200,
            0,
            0,
        )

    def _autopilot_version(self, st: Any, t: float) -> tuple[Any, tuple[Any, ...]]:
        uid = 0x5349_4D00_0000_0000 | self.system_id
        return C_AUTOPILOT_VERSION, (
            CAPABILITIES,
            uid,
            FLIGHT_SW_VERSION,
            0,
            0,
            0,
            0,
            0,
            *([0] * 24),
            *([0] * 18),
        )

    # -- receiving ----------------------------------------------------------------------------
    def handle_datagram(self, link: UdpLink, data: bytes, addr: Any, now_s: float) -> None:
        """Decode and act on one datagram; never raises for bad input (it is counted)."""
        frames, problems = split_datagram(data)
        for p in problems:
            self._count(f"rx_{p}")
        for frame in frames:
            try:
                msg = self._decoder.decode(frame)
            except FrameError as exc:
                self._count(f"rx_{exc.reason}")
                continue
            self._count("rx_messages")
            self._frame = frame
            name = msg.get_type()
            handler = self._handlers.get(name)
            if handler is None:
                self._count("rx_ignored")
                continue
            try:
                handler(link, msg, now_s)
            except Exception as exc:  # noqa: BLE001
                # Defence in depth: no input may stop the simulation; count it and say so.
                self._count("rx_handler_errors")
                log.warning("%s: dropped %s: %s: %s", self.name, name, type(exc).__name__, exc)
        self.flush_statustexts(now_s)

    def _addressed_to_us(self, target_system: int, target_component: int) -> bool:
        ok = target_system in (0, self.system_id) and target_component in (
            0,
            MAV_COMP_ID_AUTOPILOT1,
        )
        if not ok:
            self._count("rx_foreign")
        return ok

    def _ack(self, link: UdpLink, msg: Any, command: int, result: int, now_s: float) -> None:
        self._send(
            link,
            C_COMMAND_ACK,
            (command & 0xFFFF, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()),
            now_s,
        )

    def _on_heartbeat(self, link: UdpLink, msg: Any, now_s: float) -> None:
        self._count("rx_heartbeats")

    def _on_command_long(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(link, msg, msg.command, p, now_s)

    def _on_command_int(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        self._command(link, msg, msg.command, p, now_s)

    def _command(
        self, link: UdpLink, msg: Any, command: int, p: Sequence[float], now_s: float
    ) -> None:
        self._count("rx_commands")
        if command == MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(link, p, now_s)
        elif command == MAV_CMD_GET_MESSAGE_INTERVAL:
            result = self._get_message_interval(link, p, now_s)
        elif command == MAV_CMD_REQUEST_MESSAGE:
            result = self._request_message(link, p, now_s)
        elif command == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._send(link, *self._autopilot_version(self.state(), now_s), now_s)
            result = MAV_RESULT_ACCEPTED
        elif command == MAV_CMD_GET_HOME_POSITION:
            self._send(link, *self._home_position(self.state(), now_s), now_s)
            result = MAV_RESULT_ACCEPTED
        else:
            outcome = self.commander.handle_command(command, p, now_s, self.state())
            result = outcome.result
        self._ack(link, msg, command, result, now_s)

    @staticmethod
    def _msg_id_param(x: float) -> int | None:
        """A message id from a command's float param, rounded as PX4 does ((int)(x + 0.5f))."""
        if not math.isfinite(x):
            return None
        v = int(x + 0.5)
        return v if 0 <= v <= 16777215 else None

    def _set_message_interval(self, link: UdpLink, p: Sequence[float], now_s: float) -> int:
        """PX4's rules: HEARTBEAT fixed, unknown streams and a non-zero param 3, 4 or 7 (response
        target, which PX4 does not support) FAILED; interval < 0 (or -inf) off, 0 or NaN the
        default, > 0 (+inf: off) that interval in microseconds."""
        msg_id = self._msg_id_param(p[0])
        interval = p[1]
        if msg_id is None or msg_id == HEARTBEAT_ID or not link.streams.known(msg_id):
            return MAV_RESULT_FAILED
        if any(math.isfinite(p[i]) and int(p[i] + 0.5) != 0 for i in (2, 3, 6)):
            return MAV_RESULT_FAILED
        if math.isnan(interval) or abs(interval) <= 1e-5:
            interval = 0.0
        elif interval < 0 or math.isinf(interval):
            interval = -1.0
        link.streams.set_interval(msg_id, interval, now_s)
        log.debug("%s: %s interval of %d -> %g us", self.name, link.name, msg_id, interval)
        return MAV_RESULT_ACCEPTED

    def _get_message_interval(self, link: UdpLink, p: Sequence[float], now_s: float) -> int:
        msg_id = self._msg_id_param(p[0])
        if msg_id is None:
            return MAV_RESULT_DENIED
        if link.streams.known(msg_id):
            iv = link.streams.interval_s(msg_id)
            interval_us = round(iv * 1e6) if iv > 0 else -1
        else:
            interval_us = 0  # MAVLink: 0 = not available
        self._send(link, C_MESSAGE_INTERVAL, (interval_us, msg_id), now_s)
        return MAV_RESULT_ACCEPTED

    def _request_message(self, link: UdpLink, p: Sequence[float], now_s: float) -> int:
        msg_id = self._msg_id_param(p[0])
        if msg_id is None:
            return MAV_RESULT_DENIED
        builder = self._builders.get(msg_id)
        if builder is None:
            return MAV_RESULT_DENIED  # PX4: no stream of that message
        self._send(link, *builder(self.state(), now_s), now_s)
        return MAV_RESULT_ACCEPTED

    def _on_set_attitude_target(self, link: UdpLink, msg: Any, now_s: float) -> None:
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
            self._count(f"rx_setpoint_{sp}")
            return
        self._count("rx_setpoints")
        self.commander.on_attitude_target(sp, self.state())

    # -- parameters ---------------------------------------------------------------------------
    def _send_param(self, link: UdpLink, name: str, now_s: float) -> None:
        ps = self.params
        args = (
            wire_value(ps, name),
            len(ps),
            ps.index(name),
            encode_param_id(name),
            ps.spec(name).mav_type,
        )
        link.send(link.encoder.frame(_PARAM_VALUE_RAW, *args), now_s)

    def _on_param_request_list(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        for name in self.params.names:
            self._send_param(link, name, now_s)

    def _on_param_request_read(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        if msg.param_index >= 0:
            name = self.params.name_at(msg.param_index)
        else:
            name = decode_param_id(msg.param_id)
        if name is None or name not in self.params:
            self._count("rx_param_unknown")
            return
        self._send_param(link, name, now_s)

    def _on_param_set(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        name = decode_param_id(msg.param_id)
        if name not in self.params:
            self._count("rx_param_unknown")
            return
        raw = frame_payload(self._frame, _PARAM_SET_LEN)[:4]
        try:
            value = from_wire(raw, msg.param_type)
            old = self.params[name]
            new = self.params.set(name, value)
        except ParamError as exc:
            self._count("rx_param_rejected")
            log.info("%s: PARAM_SET refused: %s", self.name, exc)
        else:
            if new != old:
                log.info("%s: parameter %s = %g (was %g)", self.name, name, new, old)
        self._send_param(link, name, now_s)  # the value in force, changed or not

    # -- small protocols ----------------------------------------------------------------------
    def _on_timesync(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if msg.tc1 != 0:
            return  # an answer to our own request
        self._send(link, C_TIMESYNC, (int(now_s * 1e9), msg.ts1), now_s)

    def _on_ping(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if msg.target_system != 0 or msg.target_component != 0:
            return  # a reply to someone's ping, or addressed elsewhere
        self._send(
            link,
            C_PING,
            (msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()),
            now_s,
        )

    def _on_mission_request_list(self, link: UdpLink, msg: Any, now_s: float) -> None:
        if not self._addressed_to_us(msg.target_system, msg.target_component):
            return
        mission_type = getattr(msg, "mission_type", 0)
        self._send(
            link,
            C_MISSION_COUNT,
            (0, msg.get_srcSystem(), msg.get_srcComponent(), mission_type),
            now_s,
        )
