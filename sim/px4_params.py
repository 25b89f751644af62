"""PX4's parameters that the simulator acts on or that clients read, with PX4's names, types,
defaults and ranges (from PX4's parameter definitions: commander, navigator, mc_pos_control,
mavlink). Nothing else is listed: a client asking for another name gets PARAM_ERROR."""

from __future__ import annotations

from dataclasses import dataclass

MAV_PARAM_TYPE_INT32 = 6  # MAVLink MAV_PARAM_TYPE
MAV_PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name, INT32 or REAL32, default and allowed range (inclusive)."""

    name: str
    is_int: bool
    default: float
    minimum: float
    maximum: float
    description: str

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_INT32 if self.is_int else MAV_PARAM_TYPE_REAL32


def _f(name: str, default: float, lo: float, hi: float, text: str) -> ParamSpec:
    return ParamSpec(name, False, default, lo, hi, text)


def _i(name: str, default: int, lo: int, hi: int, text: str) -> ParamSpec:
    return ParamSpec(name, True, float(default), float(lo), float(hi), text)


PX4_PARAMS: tuple[ParamSpec, ...] = (
    _f("COM_OF_LOSS_T", 1.0, 0.0, 60.0, "offboard signal timeout before the failsafe, s"),
    _f("COM_FAIL_ACT_T", 5.0, 0.0, 25.0, "hold delay before a failsafe's action, s"),
    _i(
        "COM_OBL_RC_ACT",
        0,
        0,
        7,
        "offboard loss action: 0 Position, 1 Altitude, 2 Manual, "
        "3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm",
    ),
    _i(
        "NAV_RCL_ACT",
        2,
        0,
        6,
        "manual control loss action: 1 Hold, 2 Return, 3 Land, "
        "5 Terminate, 6 Disarm (used when a fallback needs the absent RC)",
    ),
    _f("MPC_THR_HOVER", 0.5, 0.1, 0.8, "hover thrust (normalised); the airframe's unless set"),
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "auto-disarm this long after landing, s (<=0 off)"),
    _f(
        "COM_DISARM_PRFLT",
        10.0,
        -1.0,
        20.0,
        "auto-disarm if no take-off this long after arming, s (<=0 off)",
    ),
    _i("MAV_SYS_ID", 1, 1, 250, "MAVLink system id (takes effect at restart)"),
    _f("MIS_TAKEOFF_ALT", 2.5, 0.0, 1000.0, "take-off altitude above home, m"),
    _f("MPC_LAND_SPEED", 0.7, 0.3, 2.0, "landing descent speed, m/s"),
    _f("MPC_TKO_SPEED", 1.5, 1.0, 5.0, "take-off climb speed, m/s"),
    _i("COM_RC_IN_MODE", 4, 0, 4, "manual control input: 4 = none (simulator has no RC)"),
    # multicopter position control (mc_pos_control_params.c)
    _f("MPC_XY_CRUISE", 5.0, 3.0, 20.0, "horizontal speed in the auto modes, m/s"),
    _f("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, "maximum horizontal speed (offboard), m/s"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "maximum climb speed (offboard), m/s"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "maximum descent speed (offboard), m/s"),
    _f("MPC_Z_V_AUTO_UP", 3.0, 0.5, 8.0, "climb speed in the auto modes, m/s"),
    _f("MPC_Z_V_AUTO_DN", 1.5, 0.5, 4.0, "descent speed in the auto modes, m/s"),
    _f("MPC_ACC_HOR", 3.0, 2.0, 15.0, "horizontal acceleration in the auto modes, m/s^2"),
    _f("MPC_ACC_HOR_MAX", 5.0, 2.0, 15.0, "maximum horizontal acceleration, m/s^2"),
    _f("MPC_ACC_UP_MAX", 4.0, 2.0, 15.0, "maximum upward acceleration, m/s^2"),
    _f("MPC_ACC_DOWN_MAX", 3.0, 2.0, 15.0, "maximum downward acceleration, m/s^2"),
    _f("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, "maximum tilt in the air, deg"),
    _f("MPC_LAND_ALT1", 10.0, 0.0, 122.0, "landing: slow down below this height, m"),
    _f("MPC_LAND_ALT2", 5.0, 0.0, 122.0, "landing: MPC_LAND_SPEED below this height, m"),
    # navigator (navigator_params.c, mission_params.c, rtl_params.c), with the values PX4's
    # multicopter defaults (rc.mc_defaults) set over the generic ones: NAV_ACC_RAD 2 (10),
    # RTL_RETURN_ALT 30 (60), RTL_DESCEND_ALT 10 (30)
    _f("NAV_ACC_RAD", 2.0, 0.05, 200.0, "waypoint acceptance radius, m"),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 5.0, "multicopter altitude acceptance radius, m"),
    _i("NAV_DLL_ACT", 0, 0, 6, "data link loss action (not simulated: the link never drops)"),
    _f("RTL_RETURN_ALT", 30.0, 0.0, 150.0, "Return: altitude above home to fly back at, m"),
    _f("RTL_DESCEND_ALT", 10.0, 2.0, 100.0, "Return: loiter altitude above home, m"),
    _f("RTL_LAND_DELAY", 0.0, -1.0, 300.0, "Return: hover before landing, s (-1: never land)"),
    _f("RTL_MIN_DIST", 10.0, 0.5, 100.0, "Return: inside this radius the cone applies, m"),
    _i("RTL_CONE_ANG", 45, 0, 90, "Return: half angle of the return cone, deg (0: no cone)"),
    # EKF2's aiding (PX4 1.14 and later; ekf2 params): what the estimator fuses
    _i(
        "EKF2_EV_CTRL",
        15,
        0,
        15,
        "external vision aiding: bit 0 horizontal position, 1 vertical position, 2 velocity, 3 yaw",
    ),
    _i(
        "EKF2_GPS_CTRL",
        7,
        0,
        15,
        "GNSS aiding: bit 0 lon/lat, 1 altitude, 2 3-D velocity, 3 heading",
    ),
    _i("EKF2_HGT_REF", 1, 0, 3, "height reference: 0 barometer, 1 GNSS, 2 range sensor, 3 vision"),
    # system identity (read by ground stations)
    _i("SYS_AUTOSTART", 10040, 0, 9999999, "airframe: 10040 sihsim_quadx"),
    _i("MAV_TYPE", 2, 0, 22, "MAVLink vehicle type: 2 quadrotor"),
    _i("MAV_COMP_ID", 1, 1, 250, "MAVLink component id (takes effect at restart)"),
)
