"""Telemetry as PX4's mavlink streams send it, from the vehicle's true state (HIGHRES_IMU from
the IMU model: specific force and body rates with the configured noise), stamped with the
vehicle's simulated time. Each builder returns the message's spec and its values in wire order.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from etmav.core.frames import LocalFrame
from etmav.mav.wire import MessageSpec
from etmav.mav.wire import spec as codec
from sim.commander import Commander
from sim.estimator_status import ACCURACY_FLOOR_M, status_flags
from sim.geo import GeoReference
from sim.mav.extra_messages import PROTOCOL_VERSION
from sim.mission_runner import MISSION_STATE_NO_MISSION
from sim.modes import Mode
from sim.rotation import euler_from_quat, ned_to_frd
from sim.setpoints import AttitudeTarget
from sim.vehicle import SimVehicle, VehicleState

Built = tuple[MessageSpec, tuple[Any, ...]]
Builder = Callable[[VehicleState, float], Built]

# MAVLink constants (common.xml / minimal.xml)
MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_PX4 = 12
MAVLINK_VERSION = 3
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_VTOL_STATE_UNDEFINED = 0
MISSION_MODE_IN_MISSION = 1  # MISSION_CURRENT.mission_mode
MISSION_MODE_SUSPENDED = 2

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
# PARAM_ENCODE_BYTEWISE, FTP, SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED,
# SET_POSITION_TARGET_GLOBAL_INT, MAVLINK2 (PX4's mavlink_main send_autopilot_capabilities)
CAPABILITIES = 1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 8192
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # "v1.15.0", official release
MAVLINK_PROTOCOL_VERSION = 200  # PROTOCOL_VERSION: MAVLink 2.0, as PX4 reports it
MAVLINK_PROTOCOL_MIN = 100

EARTH_MAG_NED_GAUSS = (0.21, 0.01, 0.43)  # roughly Zurich, PX4 SITL's default home
UINT16_MAX = 65535
INT16_MAX = 32767
_NAN_COV = (math.nan,) + (0.0,) * 20


def _i16(x: float) -> int:
    return max(-32768, min(32767, round(x)))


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
C_AUTOPILOT_VERSION = codec("AUTOPILOT_VERSION")
C_MISSION_CURRENT = codec("MISSION_CURRENT")
C_ESTIMATOR_STATUS = codec("ESTIMATOR_STATUS")


class Telemetry:
    """The message builders of one vehicle (id -> builder, :attr:`builders`)."""

    def __init__(
        self,
        *,
        vehicle: SimVehicle,
        commander: Commander,
        system_id: int,
        geo: GeoReference,
        local_origin_ned_m: Sequence[float],
        home_ned_m: Sequence[float],
        boot_unix_s: float,
        uid: int | None = None,
        estimator_accuracy_m: tuple[float, float] = (ACCURACY_FLOOR_M, ACCURACY_FLOOR_M),
        local_yaw_deg: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.estimator_accuracy_m = estimator_accuracy_m
        #: AUTOPILOT_VERSION's uid: a run's own (``--uid``), else "SIM" and the system id
        self.uid = autopilot_uid(None, system_id) if uid is None else uid
        self.commander = commander
        self.system_id = system_id
        self.geo = geo
        self.origin = tuple(float(v) for v in local_origin_ned_m)
        #: the local frame (LOCAL_POSITION_NED's, the attitude's) in the world: its origin and
        #: heading (PX4's EKF origin where it started; a motion-capture frame turned by yaw)
        self.frame = LocalFrame((self.origin[0], self.origin[1], self.origin[2]), local_yaw_deg)
        self.home_world = tuple(float(v) for v in home_ned_m)
        self.home_global = geo.to_global(self.home_world)
        self.boot_unix_s = boot_unix_s
        self.builders: dict[int, Builder] = {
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
            C_ESTIMATOR_STATUS.msg_id: self._estimator_status,
            C_HOME_POSITION.msg_id: self._home_position,
            C_BATTERY_STATUS.msg_id: self._battery_status,
            C_GPS_RAW_INT.msg_id: self._gps_raw_int,
            C_AUTOPILOT_VERSION.msg_id: self._autopilot_version,
            C_MISSION_CURRENT.msg_id: self._mission_current,
            PROTOCOL_VERSION.msg_id: self._protocol_version,
        }

    def _heartbeat(self, st: VehicleState, t: float) -> Built:
        cm = self.commander
        return C_HEARTBEAT, (
            cm.custom_mode,
            MAV_TYPE_QUADROTOR,
            MAV_AUTOPILOT_PX4,
            cm.base_mode,
            cm.system_status,
            MAVLINK_VERSION,
        )

    def _sys_status(self, st: VehicleState, t: float) -> Built:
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

    def _system_time(self, st: VehicleState, t: float) -> Built:
        return C_SYSTEM_TIME, (int((self.boot_unix_s + t) * 1e6), int(t * 1000) & 0xFFFFFFFF)

    def _attitude(self, st: VehicleState, t: float) -> Built:
        r, p, y = euler_from_quat(self.frame.quat_in(st.quat_wxyz))
        w = st.rates_frd_rad_s
        return C_ATTITUDE, (int(t * 1000) & 0xFFFFFFFF, r, p, y, w[0], w[1], w[2])

    def _attitude_quaternion(self, st: VehicleState, t: float) -> Built:
        q = self.frame.quat_in(st.quat_wxyz)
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

    def _highres_imu(self, st: VehicleState, t: float) -> Built:
        sf, gyro = self.vehicle.imu_sample()
        m = ned_to_frd(st.quat_wxyz, EARTH_MAG_NED_GAUSS)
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

    def _global_position_int(self, st: VehicleState, t: float) -> Built:
        lat, lon, alt = self.geo.to_global(st.pos_ned_m)
        v = st.vel_ned_m_s
        hdg = math.degrees(euler_from_quat(st.quat_wxyz)[2]) % 360.0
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

    def _local_position_ned(self, st: VehicleState, t: float) -> Built:
        p, v = self.vehicle.nav_sample()  # the estimate's noise (physics.noise) on the truth
        pl, vl = self.frame.point_in(p), self.frame.vector_in(v)
        return C_LOCAL_POSITION_NED, (int(t * 1000) & 0xFFFFFFFF, *pl, *vl)

    def _odometry(self, st: VehicleState, t: float) -> Built:
        pl = self.frame.point_in(st.pos_ned_m)
        vb = ned_to_frd(st.quat_wxyz, st.vel_ned_m_s)
        q = self.frame.quat_in(st.quat_wxyz)
        w = st.rates_frd_rad_s
        return C_ODOMETRY, (
            int(t * 1e6),
            *pl,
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

    def _altitude(self, st: VehicleState, t: float) -> Built:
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

    def _attitude_target(self, st: VehicleState, t: float) -> Built:
        cm = self.commander
        sp = cm.setpoint
        if cm.armed and cm.mode is Mode.OFFBOARD and isinstance(sp, AttitudeTarget):
            q = sp.quat_wxyz or st.quat_wxyz
            q = self.frame.quat_in(q)  # the target (world, as the commander took it) as sent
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
        q = self.frame.quat_in(st.quat_wxyz)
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

    def _vfr_hud(self, st: VehicleState, t: float) -> Built:
        v = st.vel_ned_m_s
        gs = math.hypot(v[0], v[1])
        hdg = round(math.degrees(euler_from_quat(st.quat_wxyz)[2]) % 360.0) % 360
        return C_VFR_HUD, (
            gs,
            gs,
            self.geo.alt_amsl_m - st.pos_ned_m[2],
            -v[2],
            hdg,
            round(max(0.0, min(1.0, st.thrust_norm)) * 100),
        )

    def _timesync_request(self, st: VehicleState, t: float) -> Built:
        return C_TIMESYNC, (0, int(t * 1e9))

    def _extended_sys_state(self, st: VehicleState, t: float) -> Built:
        return C_EXTENDED_SYS_STATE, (MAV_VTOL_STATE_UNDEFINED, self.commander.landed_state(st))

    def _estimator_status(self, st: VehicleState, t: float) -> Built:
        """EKF2's innovation test ratios (all well inside their gates: 0.1) and its accuracy."""
        h, v = self.estimator_accuracy_m
        flags = status_flags(self.commander.params)
        return C_ESTIMATOR_STATUS, (int(t * 1e6), 0.1, 0.1, 0.1, 0.1, 0.1, 0.0, h, v, flags)

    def _home_position(self, st: VehicleState, t: float) -> Built:
        lat, lon, alt = self.home_global
        h = self.frame.point_in(self.home_world)
        return C_HOME_POSITION, (
            round(lat * 1e7),
            round(lon * 1e7),
            round(alt * 1000),
            h[0],
            h[1],
            h[2],
            1.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            int(t * 1e6),
        )

    def _battery_status(self, st: VehicleState, t: float) -> Built:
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

    def _gps_raw_int(self, st: VehicleState, t: float) -> Built:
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

    def _autopilot_version(self, st: VehicleState, t: float) -> Built:
        return C_AUTOPILOT_VERSION, (
            CAPABILITIES,
            self.uid,
            FLIGHT_SW_VERSION,
            0,
            0,
            0,
            0,
            0,
            *([0] * 24),
            *([0] * 18),
        )

    def _mission_current(self, st: VehicleState, t: float) -> Built:
        runner = self.commander.navigator.mission
        in_mission = self.commander.mode is Mode.MISSION
        state = runner.mission_state(in_mission)
        total = len(runner.store.mission)
        mode = MISSION_MODE_IN_MISSION if in_mission else MISSION_MODE_SUSPENDED
        seq = runner.current_seq if state != MISSION_STATE_NO_MISSION else 0
        return C_MISSION_CURRENT, (seq, total, state, mode)

    def _protocol_version(self, st: VehicleState, t: float) -> Built:
        return PROTOCOL_VERSION, (
            MAVLINK_PROTOCOL_VERSION,
            MAVLINK_PROTOCOL_MIN,
            MAVLINK_PROTOCOL_VERSION,
            *([0] * 8),
            *([0] * 8),
        )


def autopilot_uid(run_uid: int | None, system_id: int) -> int:
    """The uid a vehicle reports in AUTOPILOT_VERSION: the run's 56-bit id (``--uid``) and the
    system id in the low byte, so that a client that knows the run's id can tell its own
    simulator from one left over on the same ports; without one, "SIM" and the system id."""
    base = 0x5349_4D00_0000_00 if run_uid is None else run_uid
    return (base << 8 | system_id) & 0xFFFF_FFFF_FFFF_FFFF
