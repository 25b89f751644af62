"""Physics of the simulator: closed forms, invariants, conventions, ground contact, noise."""

from __future__ import annotations

import math

import pytest

from sim.airframe import Airframe
from sim.dynamics import QuadDynamics
from sim.rotation import (
    euler_from_quat,
    quat_from_body_z,
    quat_from_euler,
)
from sim.rotation import frd_to_ned as rotate_frd_to_ned
from sim.rotation import ned_to_frd as rotate_ned_to_frd
from sim.vehicle import SensorNoise, SimVehicle, Wind

G = 9.80665


def test_airframe_defaults_are_px4_sih() -> None:
    af = Airframe()
    assert af.mass_kg == 1.0 and af.max_thrust_per_rotor_n == 5.0
    assert af.inertia_kg_m2 == (0.025, 0.025, 0.03)
    assert af.hover_thrust_norm == pytest.approx(G / 20.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("mass_kg", 0.0),
        ("mass_kg", float("nan")),
        ("max_thrust_per_rotor_n", -1.0),
        ("motor_time_constant_s", float("inf")),
        ("linear_drag_n_s_m", -0.1),
        ("inertia_kg_m2", (0.1, 0.0, 0.1)),
        ("inertia_kg_m2", (0.1, 0.1)),
        ("yaw_torque_per_thrust_m", 0.0),
    ],
)
def test_airframe_validation_names_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field.split("_kg")[0]):
        Airframe(**{field: value})  # type: ignore[arg-type]


def test_drag_may_be_zero() -> None:
    Airframe(linear_drag_n_s_m=0.0, angular_drag_n_m_s_rad=0.0)


@pytest.mark.parametrize("hz", [199.0, 2001.0, float("nan"), 0.0])
def test_physics_hz_out_of_range_raises(hz: float) -> None:
    with pytest.raises(ValueError, match="physics_hz"):
        SimVehicle(physics_hz=hz)


@pytest.mark.parametrize("hz", [200.0, 2000.0])
def test_physics_hz_limits_accepted(hz: float) -> None:
    v = SimVehicle(physics_hz=hz)
    assert v.dt_s == pytest.approx(1.0 / hz)
    v.step(10)
    assert v.time_s == pytest.approx(10.0 / hz)


def test_free_fall_with_linear_drag_matches_closed_form() -> None:
    af = Airframe()
    v = SimVehicle(af, physics_hz=1000.0)
    v.spawn_airborne((0.0, 0.0, -200.0), (0.0, 0.0, 0.0), (0.0, 0.0, G))
    v.command_motors_off()
    s0 = v.state
    assert s0.accel_ned_m_s2 == pytest.approx((0.0, 0.0, G), abs=1e-12)
    assert s0.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
    v.step(1)
    assert v.state.accel_ned_m_s2[2] == pytest.approx(G, abs=1e-9)
    v.step(1999)  # 2 s
    tau = af.mass_kg / af.linear_drag_n_s_m
    t = v.time_s
    vd = G * tau * (1.0 - math.exp(-t / tau))
    pd = -200.0 + G * tau * (t - tau * (1.0 - math.exp(-t / tau)))
    s = v.state
    assert s.vel_ned_m_s[2] == pytest.approx(vd, rel=2e-3)
    assert s.pos_ned_m[2] == pytest.approx(pd, abs=0.02)
    assert s.vel_ned_m_s[0] == 0.0 and s.vel_ned_m_s[1] == 0.0
    # an ideal accelerometer in free fall reads only the drag
    assert s.specific_force_frd_m_s2[2] == pytest.approx(-af.linear_drag_n_s_m * vd, rel=1e-3)


def test_hover_equilibrium_at_hover_thrust() -> None:
    v = SimVehicle()
    v.spawn_airborne((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    hover = v.airframe.hover_thrust_norm
    assert v.state.thrust_norm == pytest.approx(hover, rel=1e-12)
    assert v.state.motor_thrust_n == pytest.approx((G / 4,) * 4)
    assert v.state.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, -G), abs=1e-12)
    v.command_rates((0.0, 0.0, 0.0), hover)
    v.step(2000)  # 5 s
    s = v.state
    assert max(abs(p - q) for p, q in zip(s.pos_ned_m, (0.0, 0.0, -10.0), strict=False)) < 1e-6
    assert max(abs(a) for a in s.accel_ned_m_s2) < 1e-9


def test_quaternion_stays_unit_over_long_runs() -> None:
    v = SimVehicle(rate_loop_ideal=True, physics_hz=2000.0)
    v.spawn_airborne((0.0, 0.0, -1e4), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    v.command_rates((1.3, -0.7, 2.1), v.airframe.hover_thrust_norm)
    worst = 0.0
    for _ in range(50):
        v.step(1000)
        q = v.state.quat_wxyz
        worst = max(worst, abs(math.sqrt(sum(c * c for c in q)) - 1.0))
    assert worst < 1e-12


def test_ideal_rate_loop_integrates_rates_exactly() -> None:
    # constant roll rate about body x: roll angle = w t exactly
    v = SimVehicle(rate_loop_ideal=True)
    v.spawn_airborne((0.0, 0.0, -100.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), yaw_rad=0.3)
    v.command_rates((0.5, 0.0, 0.0), v.airframe.hover_thrust_norm)
    v.step(400)
    roll, pitch, yaw = euler_from_quat(v.state.quat_wxyz)
    assert roll == pytest.approx(0.5, abs=1e-9)
    assert pitch == pytest.approx(0.0, abs=1e-9)
    assert yaw == pytest.approx(0.3, abs=1e-9)
    assert v.state.rates_frd_rad_s == (0.5, 0.0, 0.0)


def test_ideal_rate_loop_thrust_acts_at_once() -> None:
    af = Airframe(linear_drag_n_s_m=0.0)
    v = SimVehicle(af, rate_loop_ideal=True)
    v.spawn_airborne((0.0, 0.0, -100.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    v.command_rates((0.0, 0.0, 0.0), 0.7)
    v.step(1)
    assert v.state.accel_ned_m_s2[2] == pytest.approx(G - 0.7 * 20.0, abs=1e-9)


def test_motor_lag_reaches_63_percent_after_one_time_constant() -> None:
    af = Airframe()
    v = SimVehicle(af)
    v.spawn_on_ground((0.0, 0.0, 0.0))
    v.command_rates((0.0, 0.0, 0.0), 0.3)  # below hover: stays on the ground
    n = round(af.motor_time_constant_s / v.dt_s)
    v.step(n)
    target = 0.3 * af.max_thrust_per_rotor_n
    for t in v.state.motor_thrust_n:
        assert t / target == pytest.approx(1.0 - math.exp(-1.0), abs=1e-9)
    # and the rotors spin down with the same lag when disarmed
    v.step(20 * n)
    v.command_motors_off()
    v.step(n)
    for t in v.state.motor_thrust_n:
        assert t / target == pytest.approx(math.exp(-1.0), abs=1e-6)


def test_yaw_torque_sign_ccw_rotors_yaw_right() -> None:
    """Rotors 0 and 1 (PX4 motors 1, 2) spin counter-clockwise seen from above: more thrust on
    them turns the body clockwise seen from above, i.e. positive yaw about FRD +z."""
    af = Airframe()
    d = QuadDynamics(af, 1.0 / 400.0, ground_down_m=0.0)
    t = 0.3 * af.max_thrust_per_rotor_n
    d.reset((0.0, 0.0, -50.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), motor_thrust_n=(t,) * 4)
    for _ in range(40):
        d.step(t * 1.2, t * 1.2, t * 0.8, t * 0.8)
    assert d.wz > 0.0
    assert abs(d.wx) < 1e-12 and abs(d.wy) < 1e-12


def test_roll_and_pitch_torque_signs_from_rotor_positions() -> None:
    af = Airframe()
    t = 0.3 * af.max_thrust_per_rotor_n

    def rates_after(c: tuple[float, float, float, float]) -> tuple[float, float, float]:
        d = QuadDynamics(af, 1.0 / 400.0, ground_down_m=0.0)
        d.reset((0.0, 0.0, -50.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), motor_thrust_n=(t,) * 4)
        for _ in range(20):
            d.step(*c)
        return d.wx, d.wy, d.wz

    # left rotors (1: rear left, 2: front left) up -> roll right (+x)
    wx, wy, _ = rates_after((t, 1.2 * t, 1.2 * t, t))
    assert wx > 0 and abs(wy) < 1e-9
    # front rotors (0: front right, 2: front left) up -> pitch up (+y)
    wx, wy, _ = rates_after((1.2 * t, t, 1.2 * t, t))
    assert wy > 0 and abs(wx) < 1e-9


def test_positive_roll_rate_command_rolls_right() -> None:
    v = SimVehicle()
    v.spawn_airborne((0.0, 0.0, -50.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    v.command_rates((0.5, 0.0, 0.0), v.airframe.hover_thrust_norm)
    v.step(200)
    s = v.state
    roll, _, _ = euler_from_quat(s.quat_wxyz)
    assert s.rates_frd_rad_s[0] > 0.4 and roll > 0.0
    # right side down: the body y axis points below the horizon, and the vehicle drifts right
    q = s.quat_wxyz
    assert rotate_frd_to_ned(q, (0.0, 1.0, 0.0))[2] > 0.0
    assert s.vel_ned_m_s[1] > 0.0
    v.command_rates((0.0, 0.5, 0.0), v.airframe.hover_thrust_norm)
    v.step(200)
    assert v.state.rates_frd_rad_s[1] > 0.4  # positive pitch rate: nose up


def test_spawn_airborne_acceleration_and_specific_force_consistent() -> None:
    v = SimVehicle()
    acc = (1.2, -0.8, -0.5)
    vel = (2.0, 1.0, -0.3)
    v.spawn_airborne((5.0, -3.0, -20.0), vel, acc, yaw_rad=1.0)
    s = v.state
    assert s.accel_ned_m_s2 == pytest.approx(acc, abs=1e-12)
    sf_expected = rotate_ned_to_frd(s.quat_wxyz, (acc[0], acc[1], acc[2] - G))
    assert s.specific_force_frd_m_s2 == pytest.approx(sf_expected, abs=1e-9)
    assert len(set(s.motor_thrust_n)) == 1 and s.motor_thrust_n[0] > 0
    assert euler_from_quat(s.quat_wxyz)[2] == pytest.approx(1.0, abs=1e-9)
    v.step(1)
    assert v.state.accel_ned_m_s2 == pytest.approx(acc, abs=1e-6)


def test_spawn_airborne_thrust_along_a_minus_g_and_steady_without_drag() -> None:
    af = Airframe(linear_drag_n_s_m=0.0, angular_drag_n_m_s_rad=0.0)
    v = SimVehicle(af)
    acc = (0.7, 0.4, -1.0)
    v.spawn_airborne((0.0, 0.0, -50.0), (1.0, 0.0, 0.0), acc, yaw_rad=-0.5)
    s0 = v.state
    # body -z is along a - g, specific force purely along body z
    up = rotate_frd_to_ned(s0.quat_wxyz, (0.0, 0.0, -1.0))
    f = (acc[0], acc[1], acc[2] - G)
    n = math.sqrt(sum(c * c for c in f))
    assert up == pytest.approx(tuple(c / n for c in f), abs=1e-12)
    assert s0.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, -n), abs=1e-9)
    assert s0.thrust_norm == pytest.approx(n * af.mass_kg / 20.0)
    v.command_rates((0.0, 0.0, 0.0), s0.thrust_norm)
    v.step(800)
    s = v.state
    assert s.accel_ned_m_s2 == pytest.approx(acc, abs=1e-6)
    assert s.specific_force_frd_m_s2 == pytest.approx(s0.specific_force_frd_m_s2, abs=1e-6)
    t = s.time_s
    assert s.vel_ned_m_s[0] == pytest.approx(1.0 + acc[0] * t, abs=1e-6)


def test_spawn_airborne_rejects_unreachable_acceleration_and_ground() -> None:
    v = SimVehicle()
    with pytest.raises(ValueError, match="thrust"):
        v.spawn_airborne((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, -20.0))
    with pytest.raises(ValueError, match="pos_ned_m"):
        v.spawn_airborne((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def test_quat_helpers_round_trip() -> None:
    for rpy in [(0.1, -0.2, 0.3), (-0.5, 0.4, -2.9), (0.0, 0.0, math.pi / 2)]:
        q = quat_from_euler(*rpy)
        assert euler_from_quat(q) == pytest.approx(rpy, abs=1e-12)
        z = rotate_frd_to_ned(q, (0.0, 0.0, 1.0))
        q2 = quat_from_body_z(z, rpy[2])
        assert rotate_frd_to_ned(q2, (0.0, 0.0, 1.0)) == pytest.approx(z, abs=1e-12)
        assert euler_from_quat(q2)[2] == pytest.approx(rpy[2], abs=1e-12)


# ---------------------------------------------------------------------- ground contact
def test_resting_on_ground_no_sinking_and_landed() -> None:
    v = SimVehicle()
    v.spawn_on_ground((3.0, 4.0, 123.0), yaw_rad=0.5)
    s = v.state
    assert s.pos_ned_m == (3.0, 4.0, 0.0)
    assert s.landed and s.on_ground
    assert s.specific_force_frd_m_s2 == pytest.approx((0.0, 0.0, -G), abs=1e-12)
    v.command_rates((0.0, 0.0, 0.0), 0.3)
    v.step(800)
    s = v.state
    assert s.pos_ned_m == (3.0, 4.0, 0.0)
    assert s.vel_ned_m_s == (0.0, 0.0, 0.0) and s.landed


def test_ground_altitude_sets_the_plane() -> None:
    v = SimVehicle(ground_altitude_m=12.5)
    assert v.state.pos_ned_m[2] == -12.5 and v.state.on_ground
    v.spawn_airborne((0.0, 0.0, -13.5), (0.0, 0.0, 0.0), (0.0, 0.0, G))
    v.command_motors_off()
    v.step(800)
    assert v.state.pos_ned_m[2] == -12.5


def test_thrust_equal_to_weight_on_ground_does_not_flicker() -> None:
    v = SimVehicle()
    v.command_rates((0.0, 0.0, 0.0), v.airframe.hover_thrust_norm)
    for _ in range(100):
        v.step(4)
        assert v.state.on_ground and v.state.landed


def test_drop_touchdown_no_sinking_then_landed_with_hysteresis() -> None:
    v = SimVehicle()
    v.spawn_airborne((0.0, 0.0, -2.0), (1.5, -0.5, 0.0), (0.0, 0.0, G))
    v.command_motors_off()
    touchdown = None
    landed_at = None
    deepest = -math.inf
    for _k in range(2000):
        v.step()
        s = v.state
        deepest = max(deepest, s.pos_ned_m[2])
        if touchdown is None and s.on_ground:
            touchdown = s.time_s
            ne = s.pos_ned_m[:2]
        if landed_at is None and s.landed:
            landed_at = s.time_s
    assert deepest <= 0.0
    assert touchdown is not None and landed_at is not None
    assert 0.25 <= landed_at - touchdown <= 0.35
    s = v.state
    assert s.pos_ned_m[:2] == ne  # friction: no sliding after touchdown
    assert s.vel_ned_m_s == (0.0, 0.0, 0.0) and s.pos_ned_m[2] == 0.0


def test_tilt_command_on_ground_does_not_slide() -> None:
    v = SimVehicle()
    v.spawn_on_ground((1.0, 1.0, 0.0))
    v.command_attitude(quat_from_euler(0.5, 0.0, 0.0), 0.45)
    v.step(1200)
    s = v.state
    assert s.pos_ned_m == (1.0, 1.0, 0.0) and s.landed


def test_takeoff_leaves_landed_state() -> None:
    v = SimVehicle()
    v.command_rates((0.0, 0.0, 0.0), 0.7)
    v.step(100)
    s = v.state
    assert not s.on_ground and not s.landed and s.pos_ned_m[2] < 0.0


# ---------------------------------------------------------------------- wind and noise
def test_mean_wind_pushes_a_level_vehicle_downwind() -> None:
    v = SimVehicle(wind=Wind(mean_ned_m_s=(0.0, 3.0, 0.0)))
    # spawn_airborne leans into the mean wind: the requested zero acceleration holds
    v.spawn_airborne((0.0, 0.0, -20.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert euler_from_quat(v.state.quat_wxyz)[0] < -0.1
    v.step(400)
    assert max(abs(c) for c in v.state.vel_ned_m_s) < 1e-9
    # level, the drag of the wind accelerates the vehicle downwind: v = w (1 - exp(-t c_d / m))
    v.command_attitude((1.0, 0.0, 0.0, 0.0), v.airframe.hover_thrust_norm)
    v.step(400)
    assert v.state.vel_ned_m_s[1] > 1.0


def test_seeded_noise_and_gusts_are_deterministic() -> None:
    def run(seed: int) -> list[object]:
        v = SimVehicle(
            noise=SensorNoise(
                accel_std_m_s2=0.1, gyro_std_rad_s=0.01, pos_std_m=0.2, vel_std_m_s=0.1
            ),
            wind=Wind(gust_std_m_s=1.0, gust_time_constant_s=0.5),
            seed=seed,
        )
        v.spawn_airborne((0.0, 0.0, -20.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        out: list[object] = []
        for _ in range(20):
            v.step(20)
            out.append(v.imu_sample())
            out.append(v.nav_sample())
        out.append(v.state.pos_ned_m)
        return out

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a != c
    # the noise is really there
    v = SimVehicle(noise=SensorNoise(accel_std_m_s2=0.1), seed=1)
    samples = [v.imu_sample()[0][0] for _ in range(2000)]
    mean = sum(samples) / len(samples)
    std = math.sqrt(sum((x - mean) ** 2 for x in samples) / len(samples))
    assert std == pytest.approx(0.1, rel=0.1)


def test_noise_free_imu_is_the_true_state() -> None:
    v = SimVehicle()
    sf, gyro = v.imu_sample()
    assert sf == pytest.approx((0.0, 0.0, -G), abs=1e-12) and gyro == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    "bad",
    [
        {"wind": "Wind(gust_std_m_s=-1.0)"},
        {"wind": "Wind(mean_ned_m_s=(0.0, float('nan'), 0.0))"},
        {"wind": "Wind(gust_time_constant_s=0.0)"},
        {"noise": "SensorNoise(gyro_std_rad_s=float('inf'))"},
    ],
)
def test_wind_and_noise_validation(bad: dict[str, str]) -> None:
    (expr,) = bad.values()
    with pytest.raises(ValueError):
        eval(expr, {"Wind": Wind, "SensorNoise": SensorNoise})
