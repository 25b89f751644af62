"""The cascaded position / velocity / acceleration controller, as PX4's ``mc_pos_control`` flies a
trajectory setpoint (written from scratch after PX4's ``PositionControl``).

A :class:`TrajectorySetpoint` carries, per axis, a position, a velocity and an acceleration, each
NaN where it is not given, plus a yaw or a yaw rate: what PX4 calls ``trajectory_setpoint`` and
what SET_POSITION_TARGET_* becomes. Per axis:

* position given: ``v_sp = P_pos (p_sp - p)`` plus the velocity as feed-forward if also given;
  only a velocity: ``v_sp`` is that velocity; neither: the axis is not velocity-controlled;
* ``v_sp`` is limited to the mode's horizontal and vertical speed limits (:class:`MotionLimits`);
* velocity-controlled axes: ``a_sp = P (v_sp - v) + I int(v_sp - v) - D a`` plus the acceleration
  feed-forward; other axes fly the given acceleration alone (no integrator, as PX4);
* the acceleration becomes a thrust direction (body z along ``-(a_sp - g)``, tilt limited) and a
  collective thrust that keeps the vertical acceleration (vertical priority), scaled by the hover
  thrust; integrators are frozen while the tilt or the thrust saturates or the vehicle rests on
  the ground (anti-windup).

PX4's input rule (``PositionControl::_inputValid``) is :meth:`TrajectorySetpoint.problem`: every
axis needs some setpoint, and north and east come in pairs.

Two things PX4 does elsewhere are done here: in the auto modes (``MotionLimits.smooth``) the
velocity setpoint is slew-limited (MPC_ACC_HOR, MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX) and smoothed by
a critically damped second-order filter whose rate is fed forward, standing in for PX4's
jerk-limited auto trajectories; offboard setpoints are flown unsmoothed, as in PX4. And a drag
feed-forward ``(c_d / m) v_sp`` (the simulator knows its own airframe; PX4 leaves drag to the
integrator) makes velocity tracking in still air exact; entering in flight preloads the
integrators with the thrust acting at that moment, so switching modes does not bump.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sim.rotation import Quat, Vec3, quat_from_body_z

NAN = math.nan
NAN3: Vec3 = (NAN, NAN, NAN)


@dataclass(frozen=True)
class PositionGains:
    """PX4-like defaults (MPC_XY_P, MPC_Z_P, MPC_XY_VEL_*_ACC, MPC_Z_VEL_*_ACC) and the limits the
    vehicle flies within unless a mode gives its own (:class:`MotionLimits`)."""

    pos_p_xy_1_s: float = 0.95
    pos_p_z_1_s: float = 1.0
    vel_p_xy_1_s: float = 1.8
    vel_i_xy_1_s2: float = 0.4
    vel_d_xy: float = 0.2
    vel_p_z_1_s: float = 4.0
    vel_i_z_1_s2: float = 2.0
    vel_d_z: float = 0.0
    max_speed_xy_m_s: float = 5.0
    max_speed_up_m_s: float = 1.5
    max_speed_down_m_s: float = 1.0
    max_tilt_rad: float = math.radians(35.0)
    thrust_min_norm: float = 0.12
    thrust_max_norm: float = 1.0
    integral_limit_m_s2: float = 5.0
    #: the velocity setpoint slews at most this fast (PX4 smooths it likewise: MPC_ACC_HOR,
    #: MPC_ACC_UP_MAX, MPC_ACC_DOWN_MAX); the slew is fed forward as acceleration
    max_accel_xy_m_s2: float = 3.0
    max_accel_up_m_s2: float = 4.0
    max_accel_down_m_s2: float = 3.0
    #: natural frequency of the critically damped smoothing after the slew limit
    smoothing_1_s: float = 8.0


@dataclass(frozen=True)
class MotionLimits:
    """What a flight mode flies within (PX4's vehicle constraints): speed limits, the tilt limit,
    and, when ``smooth``, the slew limits of the velocity setpoint."""

    speed_xy_m_s: float
    speed_up_m_s: float
    speed_down_m_s: float
    tilt_rad: float
    accel_xy_m_s2: float
    accel_up_m_s2: float
    accel_down_m_s2: float
    smooth: bool = True

    @classmethod
    def of_gains(cls, g: PositionGains) -> MotionLimits:
        return cls(
            g.max_speed_xy_m_s,
            g.max_speed_up_m_s,
            g.max_speed_down_m_s,
            g.max_tilt_rad,
            g.max_accel_xy_m_s2,
            g.max_accel_up_m_s2,
            g.max_accel_down_m_s2,
        )

    def problem(self) -> str | None:
        """Why these limits cannot be flown, or None."""
        for name in ("speed_xy_m_s", "speed_up_m_s", "speed_down_m_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                return f"MotionLimits.{name} must be finite and > 0, got {v!r}"
        if not 0.0 < self.tilt_rad < math.pi / 2:
            return f"MotionLimits.tilt_rad must be in (0, pi/2), got {self.tilt_rad!r}"
        return None


@dataclass(frozen=True)
class TrajectorySetpoint:
    """Position (m), velocity (m/s), acceleration (m/s^2), NED, NaN per axis where not given;
    yaw (rad, NaN: keep the heading) and yaw rate (rad/s, NaN: none)."""

    pos_ned_m: Vec3 = NAN3
    vel_ned_m_s: Vec3 = NAN3
    accel_ned_m_s2: Vec3 = NAN3
    yaw_rad: float = NAN
    yaw_rate_rad_s: float = NAN

    def problem(self) -> str | None:
        """PX4's rule for a setpoint its position controller can fly (``_inputValid``), or None."""
        names = ("north", "east", "down")
        for i in range(3):
            if not any(
                math.isfinite(v[i]) for v in (self.pos_ned_m, self.vel_ned_m_s, self.accel_ned_m_s2)
            ):
                return f"no position, velocity or acceleration for the {names[i]} axis"
        for what, v in (
            ("position", self.pos_ned_m),
            ("velocity", self.vel_ned_m_s),
            ("acceleration", self.accel_ned_m_s2),
        ):
            if math.isfinite(v[0]) != math.isfinite(v[1]):
                return f"north and east {what} must both be given or both be absent"
        for name in ("yaw_rad", "yaw_rate_rad_s"):
            if math.isinf(getattr(self, name)):
                return f"{name} must be finite or NaN, got {getattr(self, name)!r}"
        return None


def hold_position(pos_ned_m: Vec3, yaw_rad: float = NAN) -> TrajectorySetpoint:
    return TrajectorySetpoint(pos_ned_m=pos_ned_m, yaw_rad=yaw_rad)


def fly_velocity(vel_ned_m_s: Vec3, yaw_rad: float = NAN) -> TrajectorySetpoint:
    return TrajectorySetpoint(vel_ned_m_s=vel_ned_m_s, yaw_rad=yaw_rad)


def _clip(v: float, lim: float) -> float:
    return lim if v > lim else (max(v, -lim))


def _ff(x: float) -> float:
    """A feed-forward term: NaN (not given) contributes nothing."""
    return 0.0 if math.isnan(x) else x


class PositionController:
    """Trajectory setpoint -> velocity PID -> acceleration -> (attitude, normalised thrust)."""

    def __init__(
        self,
        dt_s: float,
        hover_thrust_norm: float,
        gravity_m_s2: float,
        gains: PositionGains | None = None,
        *,
        drag_per_mass_1_s: float = 0.0,
    ) -> None:
        self.dt = dt_s
        self.hover = hover_thrust_norm
        self.g = gravity_m_s2
        self.gains = gains or PositionGains()
        self.drag = drag_per_mass_1_s
        self.reset()

    def reset(self, vel: Vec3 = (0.0, 0.0, 0.0)) -> None:
        """Zero the velocity integrators (on the ground, before a take-off); the smoothed
        velocity setpoint starts at ``vel``."""
        self.integral = [0.0, 0.0, 0.0]
        self._start_reference(vel)

    def _start_reference(self, vel: Vec3) -> None:
        self.ref = list(vel)  # slew-limited velocity setpoint
        self.filtered = list(vel)  # smoothed velocity setpoint
        self.filtered_rate = [0.0, 0.0, 0.0]  # its rate (fed forward)

    def initialise(self, thrust_accel_ned: Vec3, vel: Vec3) -> None:
        """Bumpless entry in flight: preload the integrators so that, with zero velocity error,
        the output is the thrust acting now (``thrust_accel_ned``: rotor thrust / mass, NED)."""
        lim = self.gains.integral_limit_m_s2
        k = self.drag
        self._start_reference(vel)
        self.integral = [
            _clip(thrust_accel_ned[0] - k * vel[0], lim),
            _clip(thrust_accel_ned[1] - k * vel[1], lim),
            _clip(thrust_accel_ned[2] + self.g - k * vel[2], lim),
        ]

    def velocity_setpoint(self, sp: TrajectorySetpoint, pos: Vec3, lim: MotionLimits) -> Vec3:
        """The velocity each axis flies (NaN: not velocity-controlled), within the speed limits."""
        g = self.gains
        out = [NAN, NAN, NAN]
        for i, kp in enumerate((g.pos_p_xy_1_s, g.pos_p_xy_1_s, g.pos_p_z_1_s)):
            p, v = sp.pos_ned_m[i], sp.vel_ned_m_s[i]
            if not math.isnan(p):
                out[i] = kp * (p - pos[i]) + _ff(v)
            elif not math.isnan(v):
                out[i] = v
        vn, ve, vd = out
        h = math.hypot(vn, ve)
        if h > lim.speed_xy_m_s:  # False for NaN
            vn *= lim.speed_xy_m_s / h
            ve *= lim.speed_xy_m_s / h
        if vd < -lim.speed_up_m_s:
            vd = -lim.speed_up_m_s
        elif vd > lim.speed_down_m_s:
            vd = lim.speed_down_m_s
        return vn, ve, vd

    def _smooth(self, vel_sp: Vec3, vel: Vec3, lim: MotionLimits) -> tuple[Vec3, Vec3]:
        """The slew-limited, smoothed velocity setpoint and its rate; uncontrolled axes follow the
        measured velocity so that taking them over later does not bump."""
        ref, fv, fa = self.ref, self.filtered, self.filtered_rate
        dt = self.dt
        for i in range(3):
            if vel_sp[i] != vel_sp[i]:
                ref[i] = fv[i] = vel[i]
                fa[i] = 0.0
        dn, de = _ff(vel_sp[0] - ref[0]), _ff(vel_sp[1] - ref[1])
        step_h = lim.accel_xy_m_s2 * dt
        h = math.hypot(dn, de)
        if h > step_h:
            dn *= step_h / h
            de *= step_h / h
        dd = max(-lim.accel_up_m_s2 * dt, min(lim.accel_down_m_s2 * dt, _ff(vel_sp[2] - ref[2])))
        ref[0] += dn
        ref[1] += de
        ref[2] += dd
        # critically damped second-order smoothing of the slewed reference rounds the corners
        # (so the lagging vehicle does not overshoot the speed limits); its rate is fed forward
        w = self.gains.smoothing_1_s
        k1 = w * w * dt
        k2 = 2.0 * w * dt
        for i in range(3):
            fa[i] += k1 * (ref[i] - fv[i]) - k2 * fa[i]
            fv[i] += fa[i] * dt
        return (fv[0], fv[1], fv[2]), (fa[0], fa[1], fa[2])

    def update(
        self,
        sp: TrajectorySetpoint,
        lim: MotionLimits,
        pos: Vec3,
        vel: Vec3,
        accel: Vec3,
        yaw_sp: float,
        freeze_integral: bool,
    ) -> tuple[Quat, float]:
        """One position-loop step: (attitude setpoint quaternion, normalised thrust)."""
        vel_sp = self.velocity_setpoint(sp, pos, lim)
        if lim.smooth:
            vel_sp, rate = self._smooth(vel_sp, vel, lim)
        else:
            rate = (0.0, 0.0, 0.0)
        g = self.gains
        acc = [0.0, 0.0, 0.0]
        err = [0.0, 0.0, 0.0]
        controlled = [False, False, False]
        for i, (kp, kd) in enumerate(
            ((g.vel_p_xy_1_s, g.vel_d_xy), (g.vel_p_xy_1_s, g.vel_d_xy), (g.vel_p_z_1_s, g.vel_d_z))
        ):
            a_ff = _ff(sp.accel_ned_m_s2[i])
            v = vel_sp[i]
            if not math.isnan(v):
                controlled[i] = True
                err[i] = v - vel[i]
                acc[i] = kp * err[i] + self.integral[i] - kd * accel[i] + self.drag * v
                acc[i] += rate[i] + a_ff
            else:
                acc[i] = a_ff
        q, thrust, tilt_limited, thrust_limited = self._thrust(acc, yaw_sp, lim.tilt_rad)
        if not freeze_integral:
            self._integrate(err, controlled, tilt_limited, thrust_limited)
        return q, thrust

    def _thrust(
        self, acc: list[float], yaw_sp: float, max_tilt: float
    ) -> tuple[Quat, float, bool, bool]:
        """Acceleration setpoint -> (attitude, thrust, tilt limited, thrust limited); body z along
        ``-(a - g)`` with some positive vertical thrust kept (vertical priority)."""
        g = self.gains
        an, ae, ad = acc
        up = self.g - ad
        min_up = self.g * g.thrust_min_norm / self.hover * math.cos(max_tilt)
        up = max(up, min_up)
        horiz = math.hypot(an, ae)
        max_h = up * math.tan(max_tilt)
        tilt_limited = horiz > max_h
        if tilt_limited:
            k = max_h / horiz
            an *= k
            ae *= k
        zn, ze, zd = -an, -ae, up
        nz = math.sqrt(zn * zn + ze * ze + zd * zd)
        zn, ze, zd = zn / nz, ze / nz, zd / nz
        thrust = self.hover * up / self.g / zd
        thrust_limited = False
        if thrust > g.thrust_max_norm:
            thrust = g.thrust_max_norm
            thrust_limited = True
        elif thrust < g.thrust_min_norm:
            thrust = g.thrust_min_norm
            thrust_limited = True
        return quat_from_body_z((zn, ze, zd), yaw_sp), thrust, tilt_limited, thrust_limited

    def _integrate(
        self, err: list[float], controlled: list[bool], tilt_limited: bool, thrust_limited: bool
    ) -> None:
        g = self.gains
        lim = g.integral_limit_m_s2
        dt = self.dt
        it = self.integral
        if not tilt_limited:
            for i in (0, 1):
                if controlled[i]:
                    it[i] = _clip(it[i] + g.vel_i_xy_1_s2 * err[i] * dt, lim)
        if not thrust_limited and controlled[2]:
            it[2] = _clip(it[2] + g.vel_i_z_1_s2 * err[2] * dt, lim)
