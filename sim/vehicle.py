"""One simulated multirotor: physics, its PX4-like low-level controllers, wind and sensor noise.

The public surface used by the MAVLink endpoint and the commander:

* :class:`SimVehicle` with ``spawn_on_ground`` / ``spawn_airborne``, one active control input
  (``command_motors_off``, ``command_rates``, ``command_attitude``, ``command_trajectory`` and
  its shorthands ``command_position`` / ``command_velocity``; the last call wins and stays),
  ``step(n)``, ``state`` and ``imu_sample``;
* :class:`VehicleState` here, :class:`~sim.environment.Wind` and
  :class:`~sim.environment.SensorNoise` (frozen dataclasses).

Frames NED / FRD, SI units, radians. The quaternion rotates body FRD into NED. Rotor numbering
and the yaw-torque sign: :mod:`sim.airframe`. Loop rates: the rate controller runs at every
physics step, the attitude loop at about 250 Hz, the position/velocity loop at about 100 Hz
(PX4's usual rates), each on the vehicle's own time.

``ground_altitude_m`` is the altitude (up-positive) of the flat ground relative to the NED
origin, so the ground plane is NED down = ``-ground_altitude_m`` (the default 0 puts the ground
at the origin).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from sim.airframe import Airframe
from sim.attitude_control import AttitudeGains, attitude_rates
from sim.checks import check_finite, clipped_thrust, vec3, vec4
from sim.dynamics import QuadDynamics
from sim.environment import SensorNoise, Wind
from sim.position_control import (
    MotionLimits,
    PositionController,
    PositionGains,
    TrajectorySetpoint,
    fly_velocity,
    hold_position,
)
from sim.rate_control import RateController, RateGains
from sim.rotation import body_z_ned, quat_from_body_z, quat_from_euler, yaw_from_quat

__all__ = ["SensorNoise", "SimVehicle", "VehicleState", "Wind"]

PHYSICS_HZ_MIN = 200.0
PHYSICS_HZ_MAX = 2000.0
#: Time the vehicle must rest on the ground before it is reported landed (PX4's land detector
#: needs a similar short confirmation).
LANDED_HYSTERESIS_S = 0.3
ATTITUDE_LOOP_HZ = 250.0
POSITION_LOOP_HZ = 100.0

#: The SIH quadrotor (a frozen dataclass: safe to share as a default).
DEFAULT_AIRFRAME = Airframe()

_OFF, _RATES, _ATTITUDE, _TRAJECTORY = 0, 1, 2, 3


@dataclass(frozen=True)
class VehicleState:
    """A snapshot of the true vehicle state (no sensor noise)."""

    time_s: float
    pos_ned_m: tuple[float, float, float]
    vel_ned_m_s: tuple[float, float, float]
    accel_ned_m_s2: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    rates_frd_rad_s: tuple[float, float, float]
    specific_force_frd_m_s2: tuple[float, float, float]
    motor_thrust_n: tuple[float, float, float, float]
    thrust_norm: float
    landed: bool
    on_ground: bool


class SimVehicle:
    """A quad-X multirotor with PX4-like rate, attitude and position control."""

    def __init__(  # noqa: PLR0913 - the airframe and keyword-only options
        self,
        airframe: Airframe = DEFAULT_AIRFRAME,
        *,
        physics_hz: float = 400.0,
        wind: Wind | None = None,
        noise: SensorNoise | None = None,
        seed: int = 0,
        rate_loop_ideal: bool = False,
        ground_altitude_m: float = 0.0,
        rate_gains: RateGains | None = None,
        attitude_gains: AttitudeGains | None = None,
        position_gains: PositionGains | None = None,
        hover_thrust_norm: float | None = None,
    ) -> None:
        """``hover_thrust_norm``: what the position controller believes the hover thrust is
        (PX4's MPC_THR_HOVER; default the airframe's own, m g / (4 T_max)); its integrators
        take up a wrong one, as PX4's do."""
        if not isinstance(airframe, Airframe):
            raise ValueError(  # noqa: TRY004
                f"airframe must be an Airframe, got {type(airframe).__name__}"
            )
        check_finite("physics_hz", physics_hz)
        if not PHYSICS_HZ_MIN <= physics_hz <= PHYSICS_HZ_MAX:
            raise ValueError(
                f"physics_hz must be in [{PHYSICS_HZ_MIN:g}, {PHYSICS_HZ_MAX:g}], "
                f"got {physics_hz!r}"
            )
        check_finite("ground_altitude_m", ground_altitude_m)
        self.airframe = airframe
        self.physics_hz = float(physics_hz)
        self._dt = 1.0 / self.physics_hz
        self.wind = wind or Wind()
        self.noise = noise or SensorNoise()
        self.seed = int(seed)
        self.rate_loop_ideal = bool(rate_loop_ideal)
        self._ground_down = 0.0 - float(ground_altitude_m)
        self._dyn = QuadDynamics(airframe, self._dt, self._ground_down)
        self._rc = RateController(airframe, self._dt, rate_gains)
        self._att_gains = attitude_gains or AttitudeGains()
        # outer loops run every n-th step; the position loop every k-th attitude update
        self._att_decimation = max(1, round(self.physics_hz / ATTITUDE_LOOP_HZ))
        self._pos_per_att = max(1, round(self.physics_hz / POSITION_LOOP_HZ / self._att_decimation))
        self._pc = PositionController(
            self._pos_per_att * self._att_decimation * self._dt,
            airframe.hover_thrust_norm if hover_thrust_norm is None else hover_thrust_norm,
            airframe.gravity_m_s2,
            position_gains,
            drag_per_mass_1_s=airframe.linear_drag_n_s_m / airframe.mass_kg,
        )
        self._default_limits = MotionLimits.of_gains(self._pc.gains)
        self._thrust_scale = 4.0 * airframe.max_thrust_per_rotor_n
        self._landed_steps = max(1, math.ceil(LANDED_HYSTERESIS_S * self.physics_hz - 1e-9))
        self._seed_environment()
        self._steps = 0
        self._t0 = 0.0
        self.spawn_on_ground((0.0, 0.0, self._ground_down))

    def _seed_environment(self) -> None:
        """Seeded random streams: one for the wind, one for the sensors, independent."""
        self._rng_wind = random.Random(f"etmav-sim-wind-{self.seed}")
        self._rng_sensor = random.Random(f"etmav-sim-sensor-{self.seed}")
        self._gust = [0.0, 0.0, 0.0]
        w = self.wind
        if w.gust_std_m_s > 0.0:
            self._gust_phi = math.exp(-self._dt / w.gust_time_constant_s)
            self._gust_sigma = w.gust_std_m_s * math.sqrt(1.0 - self._gust_phi**2)
            self._gust = [self._rng_wind.gauss(0.0, w.gust_std_m_s) for _ in range(3)]
        self._gusty = w.gust_std_m_s > 0.0
        self._apply_wind()

    # ------------------------------------------------------------------ spawning
    def spawn_on_ground(self, pos_ned_m: tuple[float, float, float], yaw_rad: float = 0.0) -> None:
        """Rest on the ground at (north, east) of ``pos_ned_m`` (its down value is replaced by the
        ground plane), level, motors off, landed."""
        pos = vec3("pos_ned_m", pos_ned_m)
        check_finite("yaw_rad", yaw_rad)
        self._dyn.reset(
            (pos[0], pos[1], self._ground_down), (0.0, 0.0, 0.0), quat_from_euler(0.0, 0.0, yaw_rad)
        )
        self._dyn.contact = True
        self._dyn.contact_steps = self._landed_steps
        self._reset_control()
        self._mode = _OFF
        self._thrust_norm = 0.0

    def spawn_airborne(
        self,
        pos_ned_m: tuple[float, float, float],
        vel_ned_m_s: tuple[float, float, float],
        accel_ned_m_s2: tuple[float, float, float],
        yaw_rad: float = 0.0,
    ) -> None:
        """Fly at the given position, velocity and kinematic acceleration, rates zero.

        The thrust vector is ``m (a - g) + c_d (v - mean wind)`` (it is along ``a - g`` when the
        air-relative velocity is zero), the attitude puts body -z along it with heading
        ``yaw_rad``, all rotors already give a quarter of it, and the active command becomes
        ``command_rates((0, 0, 0), matching thrust)``, so the acceleration holds at the start.
        Raises ValueError if that thrust exceeds the rotors' maximum.
        """
        pos = vec3("pos_ned_m", pos_ned_m)
        vel = vec3("vel_ned_m_s", vel_ned_m_s)
        acc = vec3("accel_ned_m_s2", accel_ned_m_s2)
        check_finite("yaw_rad", yaw_rad)
        if not pos[2] < self._ground_down:
            raise ValueError(
                f"spawn_airborne: pos_ned_m[2] must be above the ground (< {self._ground_down!r}), "
                f"got {pos[2]!r}"
            )
        af = self.airframe
        m, kd, g = af.mass_kg, af.linear_drag_n_s_m, af.gravity_m_s2
        wm = self.wind.mean_ned_m_s
        fx = m * acc[0] + kd * (vel[0] - wm[0])
        fy = m * acc[1] + kd * (vel[1] - wm[1])
        fz = m * (acc[2] - g) + kd * (vel[2] - wm[2])
        f = math.sqrt(fx * fx + fy * fy + fz * fz)
        if f > self._thrust_scale:
            raise ValueError(
                f"spawn_airborne: accel_ned_m_s2 {acc!r} needs {f:.3f} N of thrust, more than "
                f"the maximum {self._thrust_scale:.3f} N"
            )
        if f < 1e-12:
            q = quat_from_euler(0.0, 0.0, yaw_rad)
        else:
            q = quat_from_body_z((-fx / f, -fy / f, -fz / f), yaw_rad)
        self._dyn.reset(pos, vel, q, accel_ned_m_s2=acc, motor_thrust_n=(0.25 * f,) * 4)
        self._reset_control()
        self._mode = _RATES
        self._rates_sp = (0.0, 0.0, 0.0)
        self._thrust_norm = f / self._thrust_scale

    def _reset_control(self) -> None:
        d = self._dyn
        self._rc.reset((d.wx, d.wy, d.wz))
        self._pc.reset()
        self._rates_sp = (0.0, 0.0, 0.0)
        self._att_sp = (d.qw, d.qx, d.qy, d.qz)
        self._yaw_rate_ff = 0.0
        self._traj = hold_position((d.pn, d.pe, d.pd))
        self._limits = self._default_limits
        self._yaw_sp = 0.0
        self._att_countdown = 0
        self._pos_countdown = 0

    # ------------------------------------------------------------------ read-out
    @property
    def time_s(self) -> float:
        return self._t0 + self._steps * self._dt

    @property
    def dt_s(self) -> float:
        return self._dt

    @property
    def on_ground(self) -> bool:
        return self._dyn.contact

    @property
    def landed(self) -> bool:
        d = self._dyn
        return d.contact and d.contact_steps >= self._landed_steps

    @property
    def state(self) -> VehicleState:
        d = self._dyn
        q = (d.qw, d.qx, d.qy, d.qz)
        return VehicleState(
            time_s=self.time_s,
            pos_ned_m=(d.pn, d.pe, d.pd),
            vel_ned_m_s=(d.vn, d.ve, d.vd),
            accel_ned_m_s2=(d.an, d.ae, d.ad),
            quat_wxyz=q,
            rates_frd_rad_s=(d.wx, d.wy, d.wz),
            specific_force_frd_m_s2=d.specific_force_frd(),
            motor_thrust_n=(d.t0, d.t1, d.t2, d.t3),
            thrust_norm=self._thrust_norm,
            landed=self.landed,
            on_ground=d.contact,
        )

    def imu_sample(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(specific force FRD m/s^2, gyro FRD rad/s) with seeded white noise."""
        d = self._dyn
        sf = d.specific_force_frd()
        n = self.noise
        g = self._rng_sensor.gauss
        sa, sg = n.accel_std_m_s2, n.gyro_std_rad_s
        if sa > 0.0:
            sf = (sf[0] + g(0.0, sa), sf[1] + g(0.0, sa), sf[2] + g(0.0, sa))
        gyro = (d.wx, d.wy, d.wz)
        if sg > 0.0:
            gyro = (gyro[0] + g(0.0, sg), gyro[1] + g(0.0, sg), gyro[2] + g(0.0, sg))
        return sf, gyro

    def nav_sample(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(position NED m, velocity NED m/s) with seeded white noise (an ideal GNSS/EKF)."""
        d = self._dyn
        n = self.noise
        g = self._rng_sensor.gauss
        pos = (d.pn, d.pe, d.pd)
        vel = (d.vn, d.ve, d.vd)
        if n.pos_std_m > 0.0:
            s = n.pos_std_m
            pos = (pos[0] + g(0.0, s), pos[1] + g(0.0, s), pos[2] + g(0.0, s))
        if n.vel_std_m_s > 0.0:
            s = n.vel_std_m_s
            vel = (vel[0] + g(0.0, s), vel[1] + g(0.0, s), vel[2] + g(0.0, s))
        return pos, vel

    # ------------------------------------------------------------------ commands
    def command_motors_off(self) -> None:
        """Disarmed: rotor targets zero (the rotors spin down with the motor lag)."""
        self._mode = _OFF
        self._thrust_norm = 0.0
        self._reset_control()

    def command_rates(
        self, rates_frd_rad_s: tuple[float, float, float], thrust_norm: float
    ) -> None:
        """Body-rate setpoint (FRD, rad/s) and normalised collective thrust (clipped to [0, 1])."""
        r = vec3("rates_frd_rad_s", rates_frd_rad_s)
        t = clipped_thrust("thrust_norm", thrust_norm)
        self._enter(_RATES)
        self._rates_sp = r
        self._thrust_norm = t

    def command_attitude(
        self,
        quat_wxyz: tuple[float, float, float, float],
        thrust_norm: float,
        yaw_rate_rad_s: float | None = None,
    ) -> None:
        """Attitude setpoint (body FRD -> NED, normalised here), thrust, optional yaw-rate
        feed-forward about NED down."""
        q = vec4("quat_wxyz", quat_wxyz)
        n = math.sqrt(sum(v * v for v in q))
        if not n > 1e-6:
            raise ValueError(f"quat_wxyz must have a non-zero norm, got {quat_wxyz!r}")
        t = clipped_thrust("thrust_norm", thrust_norm)
        ff = 0.0
        if yaw_rate_rad_s is not None:
            check_finite("yaw_rate_rad_s", yaw_rate_rad_s)
            ff = float(yaw_rate_rad_s)
        if self._mode != _ATTITUDE:
            self._enter(_ATTITUDE)
            self._att_countdown = 0
        self._att_sp = (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
        self._thrust_norm = t
        self._yaw_rate_ff = ff

    def command_position(
        self, pos_ned_m: tuple[float, float, float], yaw_rad: float | None = None
    ) -> None:
        """Fly to and hold a NED position; heading ``yaw_rad`` or, if None, the current one."""
        p = vec3("pos_ned_m", pos_ned_m)
        self.command_trajectory(hold_position(p, self._yaw_target(yaw_rad)))

    def command_velocity(
        self, vel_ned_m_s: tuple[float, float, float], yaw_rad: float | None = None
    ) -> None:
        """Fly a NED velocity (limited to the speed limits); (0, 0, +0.7) descends and lands."""
        v = vec3("vel_ned_m_s", vel_ned_m_s)
        self.command_trajectory(fly_velocity(v, self._yaw_target(yaw_rad)))

    def command_trajectory(
        self, sp: TrajectorySetpoint, limits: MotionLimits | None = None
    ) -> None:
        """Fly a trajectory setpoint (NaN per axis where not given; see
        :mod:`sim.position_control`) within ``limits`` (default: the position gains' limits,
        smoothed). A NaN yaw with a NaN yaw rate keeps the heading being flown."""
        problem = sp.problem() or (limits.problem() if limits is not None else None)
        if problem is not None:
            raise ValueError(f"command_trajectory: {problem}")
        entering = self._mode != _TRAJECTORY
        self._enter_cascade()
        self._traj = sp
        self._limits = limits or self._default_limits
        if not math.isnan(sp.yaw_rad):
            self._yaw_sp = float(sp.yaw_rad)
        elif entering:
            self._yaw_sp = self._yaw_target(None)
        rate = sp.yaw_rate_rad_s
        self._yaw_rate_ff = 0.0 if math.isnan(rate) else float(rate)

    def _yaw_target(self, yaw_rad: float | None) -> float:
        if yaw_rad is None:
            d = self._dyn
            return yaw_from_quat((d.qw, d.qx, d.qy, d.qz))
        check_finite("yaw_rad", yaw_rad)
        return float(yaw_rad)

    def _enter(self, mode: int) -> None:
        if self._mode == _OFF:
            d = self._dyn
            self._rc.reset((d.wx, d.wy, d.wz))
        self._mode = mode

    def _enter_cascade(self) -> None:
        if self._mode != _TRAJECTORY:
            d = self._dyn
            if d.contact or self._mode == _OFF:
                self._pc.reset((d.vn, d.ve, d.vd))
            else:
                f = -(d.t0 + d.t1 + d.t2 + d.t3) / self.airframe.mass_kg
                z = body_z_ned((d.qw, d.qx, d.qy, d.qz))
                self._pc.initialise((f * z[0], f * z[1], f * z[2]), (d.vn, d.ve, d.vd))
            self._att_countdown = 0
            self._pos_countdown = 0
        self._enter(_TRAJECTORY)

    # ------------------------------------------------------------------ time
    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps of :attr:`dt_s`."""
        dyn = self._dyn
        rc = self._rc
        ideal = self.rate_loop_ideal
        scale = self._thrust_scale
        gusty = self._gusty
        for _ in range(n):
            mode = self._mode
            if mode == _OFF:
                if ideal:
                    dyn.step_ideal(0.0, 0.0, 0.0, 0.0)
                else:
                    dyn.step(0.0, 0.0, 0.0, 0.0)
            else:
                if mode >= _ATTITUDE:
                    self._att_countdown -= 1
                    if self._att_countdown <= 0:
                        self._att_countdown = self._att_decimation
                        self._outer_loops(mode)
                spx, spy, spz = self._rates_sp
                f = self._thrust_norm * scale
                if ideal:
                    dyn.step_ideal(f, spx, spy, spz)
                else:
                    c0, c1, c2, c3 = rc.update(
                        spx, spy, spz, dyn.wx, dyn.wy, dyn.wz, f, dyn.contact
                    )
                    dyn.step(c0, c1, c2, c3)
            if gusty:
                self._update_gusts()
            self._steps += 1

    def _outer_loops(self, mode: int) -> None:
        d = self._dyn
        if mode == _TRAJECTORY:
            self._pos_countdown -= 1
            if self._pos_countdown <= 0:
                self._pos_countdown = self._pos_per_att
                sp = self._traj
                if math.isnan(sp.yaw_rad) and self._yaw_rate_ff:
                    self._yaw_sp += self._yaw_rate_ff * self._pc.dt  # a yaw rate alone: integrate
                self._att_sp, self._thrust_norm = self._pc.update(
                    sp,
                    self._limits,
                    (d.pn, d.pe, d.pd),
                    (d.vn, d.ve, d.vd),
                    (d.an, d.ae, d.ad),
                    self._yaw_sp,
                    d.contact,
                )
        self._rates_sp = attitude_rates(
            (d.qw, d.qx, d.qy, d.qz), self._att_sp, self._att_gains, self._yaw_rate_ff
        )

    def _update_gusts(self) -> None:
        g = self._rng_wind.gauss
        phi, sig = self._gust_phi, self._gust_sigma
        gu = self._gust
        gu[0] = gu[0] * phi + sig * g(0.0, 1.0)
        gu[1] = gu[1] * phi + sig * g(0.0, 1.0)
        gu[2] = gu[2] * phi + sig * g(0.0, 1.0)
        self._apply_wind()

    def _apply_wind(self) -> None:
        m = self.wind.mean_ned_m_s
        d = self._dyn
        d.wind_n = m[0] + self._gust[0]
        d.wind_e = m[1] + self._gust[1]
        d.wind_d = m[2] + self._gust[2]


def benchmark_steps(n: int = 20000, *, mode: str = "rates", physics_hz: float = 400.0) -> float:
    """Seconds of wall time per ``step()`` in hover (``mode``: rates, attitude or position)."""
    from etmav.core.clock import MonotonicClock

    v = SimVehicle(physics_hz=physics_hz)
    v.spawn_airborne((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    if mode == "attitude":
        v.command_attitude((1.0, 0.0, 0.0, 0.0), v.airframe.hover_thrust_norm)
    elif mode == "position":
        v.command_position((0.0, 0.0, -10.0))
    elif mode != "rates":
        raise ValueError(f"mode must be rates, attitude or position, got {mode!r}")
    clock = MonotonicClock()
    t0 = clock.wall()
    v.step(n)
    return (clock.wall() - t0) / n
