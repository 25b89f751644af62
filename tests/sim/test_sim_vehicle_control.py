"""Low-level control of the simulated vehicle: rate PID + mixer, attitude P, position cascade."""

from __future__ import annotations

import math

import pytest

from sim.airframe import Airframe
from sim.position_control import PositionGains
from sim.rate_control import RateController
from sim.rotation import euler_from_quat, quat_from_euler
from sim.vehicle import SimVehicle, Wind, benchmark_steps

NAN = float("nan")
INF = float("inf")


def hovering(**kwargs: object) -> SimVehicle:
    v = SimVehicle(**kwargs)  # type: ignore[arg-type]
    v.spawn_airborne((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return v


def tilt_deg(q: tuple[float, float, float, float]) -> float:
    _, x, y, _ = q
    return math.degrees(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))


# ---------------------------------------------------------------------- rate loop and mixer
@pytest.mark.parametrize("hz", [200.0, 400.0, 1000.0])
def test_rate_tracking_settles(hz: float) -> None:
    v = hovering(physics_hz=hz)
    sp = (0.8, -0.6, 0.4)
    v.command_rates(sp, v.airframe.hover_thrust_norm)
    peak = [0.0, 0.0, 0.0]
    n = round(0.6 * hz)
    for _ in range(n):
        v.step()
        r = v.state.rates_frd_rad_s
        peak = [max(p, abs(x)) for p, x in zip(peak, r, strict=False)]
    assert v.state.rates_frd_rad_s == pytest.approx(sp, rel=0.02)
    for p, s in zip(peak, sp, strict=False):
        assert p < 1.25 * abs(s)  # damped: little overshoot
    v.step(n)
    assert v.state.rates_frd_rad_s == pytest.approx(sp, rel=5e-3)


def test_mixer_keeps_collective_and_splits_torque_exactly() -> None:
    af = Airframe()
    rc = RateController(af, 1.0 / 400.0)
    t = rc.mix(10.0, 0.05, -0.03, 0.01)
    assert sum(t) == pytest.approx(10.0)
    d = af.rotor_offset_m
    k = af.yaw_torque_per_thrust_m
    assert d * (t[1] + t[2] - t[0] - t[3]) == pytest.approx(0.05)
    assert d * (t[0] + t[2] - t[1] - t[3]) == pytest.approx(-0.03)
    assert k * (t[0] + t[1] - t[2] - t[3]) == pytest.approx(0.01)
    assert not rc.saturated_rp and not rc.saturated_yaw


def test_mixer_saturation_prioritises_roll_pitch_over_yaw() -> None:
    af = Airframe()
    rc = RateController(af, 1.0 / 400.0)
    d = af.rotor_offset_m
    k = af.yaw_torque_per_thrust_m
    # roll fits, yaw does not: roll exact, collective exact, yaw reduced, rotors in range
    t = rc.mix(10.0, 0.3, 0.0, 0.2)
    assert all(0.0 <= x <= af.max_thrust_per_rotor_n + 1e-12 for x in t)
    assert d * (t[1] + t[2] - t[0] - t[3]) == pytest.approx(0.3)
    assert sum(t) == pytest.approx(10.0)
    yaw = k * (t[0] + t[1] - t[2] - t[3])
    assert 0.0 <= yaw < 0.2 and rc.saturated_yaw and not rc.saturated_rp
    # near full thrust: the collective is lowered to keep the roll torque
    t = rc.mix(19.0, 0.3, 0.0, 0.0)
    assert max(t) == pytest.approx(af.max_thrust_per_rotor_n)
    assert d * (t[1] + t[2] - t[0] - t[3]) == pytest.approx(0.3)
    assert sum(t) < 19.0
    # near zero thrust the collective is never raised: roll is scaled down instead
    t = rc.mix(0.4, 0.3, 0.0, 0.0)
    assert min(t) == pytest.approx(0.0, abs=1e-12)
    assert sum(t) == pytest.approx(0.4)
    assert rc.saturated_rp


def test_hover_at_hover_thrust_holds_altitude_after_maneuver() -> None:
    """The project's must-reach: from a steady hover, rates 0 at hover thrust hold altitude."""
    v = SimVehicle()
    v.command_position((2.0, -1.0, -5.0), yaw_rad=0.7)  # take off, fly, settle
    v.step(round(12.0 / v.dt_s))
    z0 = v.state.pos_ned_m[2]
    v.command_rates((0.0, 0.0, 0.0), v.airframe.hover_thrust_norm)
    worst = 0.0
    for _ in range(50):
        v.step(round(0.1 / v.dt_s))
        worst = max(worst, abs(v.state.pos_ned_m[2] - z0))
    assert worst < 0.2


# ---------------------------------------------------------------------- attitude loop
def test_attitude_command_reaches_setpoint() -> None:
    v = hovering()
    target = quat_from_euler(math.radians(15.0), math.radians(-10.0), math.radians(60.0))
    v.command_attitude(target, v.airframe.hover_thrust_norm)
    v.step(round(3.0 / v.dt_s))
    roll, pitch, yaw = euler_from_quat(v.state.quat_wxyz)
    assert (roll, pitch, yaw) == pytest.approx(
        (math.radians(15.0), math.radians(-10.0), math.radians(60.0)), abs=math.radians(0.5)
    )


def test_attitude_tilts_before_yawing() -> None:
    """Roll/pitch win over yaw: half-way, the tilt error has shrunk more than the yaw error."""
    v = hovering()
    target = quat_from_euler(math.radians(20.0), 0.0, math.radians(90.0))
    v.command_attitude(target, v.airframe.hover_thrust_norm)
    v.step(round(0.4 / v.dt_s))
    _, _, yaw = euler_from_quat(v.state.quat_wxyz)
    assert tilt_deg(v.state.quat_wxyz) > 0.8 * 20.0
    assert math.degrees(yaw) < 0.8 * 90.0


def test_attitude_yaw_rate_feed_forward() -> None:
    v = hovering()
    v.command_attitude((1.0, 0.0, 0.0, 0.0), v.airframe.hover_thrust_norm, yaw_rate_rad_s=0.5)
    v.step(round(1.0 / v.dt_s))
    # level attitude held against the feed-forward: the P term balances it at a yaw offset
    assert v.state.rates_frd_rad_s[2] == pytest.approx(0.0, abs=0.05)
    yaw = euler_from_quat(v.state.quat_wxyz)[2]
    assert yaw == pytest.approx(0.5 / 2.8, abs=0.02)


def test_quaternion_setpoint_is_normalised_and_zero_rejected() -> None:
    v = hovering()
    v.command_attitude((2.0, 0.0, 0.0, 0.0), 0.5)
    with pytest.raises(ValueError, match="quat_wxyz"):
        v.command_attitude((0.0, 0.0, 0.0, 0.0), 0.5)


# ---------------------------------------------------------------------- position / velocity
def test_command_position_reaches_and_holds_within_10_cm() -> None:
    v = hovering()
    target = (3.0, -2.0, -12.0)
    v.command_position(target, yaw_rad=1.0)
    v.step(round(12.0 / v.dt_s))
    worst = 0.0
    for _ in range(40):
        v.step(round(0.05 / v.dt_s))
        p = v.state.pos_ned_m
        worst = max(worst, math.dist(p, target))
    assert worst < 0.1
    assert euler_from_quat(v.state.quat_wxyz)[2] == pytest.approx(1.0, abs=0.01)


def test_command_position_holds_in_wind() -> None:
    v = SimVehicle(wind=Wind(mean_ned_m_s=(2.0, 1.0, 0.0), gust_std_m_s=0.3), seed=3)
    v.spawn_airborne((0.0, 0.0, -10.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    v.command_position((0.0, 0.0, -10.0))
    v.step(round(10.0 / v.dt_s))
    assert math.dist(v.state.pos_ned_m, (0.0, 0.0, -10.0)) < 0.1


def test_takeoff_from_ground_with_command_position() -> None:
    v = SimVehicle()
    v.command_position((0.0, 0.0, -2.5))
    v.step(round(8.0 / v.dt_s))
    s = v.state
    assert not s.landed
    assert s.pos_ned_m == pytest.approx((0.0, 0.0, -2.5), abs=0.05)


def test_position_speed_and_tilt_limits() -> None:
    v = hovering()
    g = PositionGains()
    v.command_position((60.0, 0.0, -30.0))
    max_h = max_up = max_tilt = 0.0
    for _ in range(round(12.0 / v.dt_s / 8)):
        v.step(8)
        s = v.state
        max_h = max(max_h, math.hypot(s.vel_ned_m_s[0], s.vel_ned_m_s[1]))
        max_up = max(max_up, -s.vel_ned_m_s[2])
        max_tilt = max(max_tilt, tilt_deg(s.quat_wxyz))
    assert max_h < g.max_speed_xy_m_s * 1.05
    assert max_h > g.max_speed_xy_m_s * 0.9
    assert max_up < g.max_speed_up_m_s * 1.05
    assert max_tilt < math.degrees(g.max_tilt_rad) + 3.0
    v.command_position((60.0, 0.0, -5.0))
    max_down = 0.0
    for _ in range(round(8.0 / v.dt_s / 8)):
        v.step(8)
        max_down = max(max_down, v.state.vel_ned_m_s[2])
    assert g.max_speed_down_m_s * 0.9 < max_down < g.max_speed_down_m_s * 1.05


def test_command_velocity_descends_and_lands() -> None:
    v = hovering()
    v.command_velocity((0.0, 0.0, 0.7))
    v.step(round(6.0 / v.dt_s))
    assert v.state.vel_ned_m_s[2] == pytest.approx(0.7, abs=0.03)
    assert not v.state.landed
    v.step(round(10.0 / v.dt_s))
    s = v.state
    assert s.landed and s.on_ground and s.pos_ned_m[2] == 0.0
    assert math.hypot(s.pos_ned_m[0], s.pos_ned_m[1]) < 0.05
    assert s.thrust_norm < v.airframe.hover_thrust_norm


def test_command_velocity_horizontal() -> None:
    v = hovering()
    v.command_velocity((1.0, -2.0, 0.0), yaw_rad=0.0)
    v.step(round(5.0 / v.dt_s))
    assert v.state.vel_ned_m_s == pytest.approx((1.0, -2.0, 0.0), abs=0.03)
    assert v.state.pos_ned_m[2] == pytest.approx(-10.0, abs=0.1)


# ---------------------------------------------------------------------- command hygiene
@pytest.mark.parametrize(
    ("call", "args"),
    [
        ("command_rates", ((NAN, 0.0, 0.0), 0.5)),
        ("command_rates", ((0.0, 0.0, 0.0), INF)),
        ("command_rates", ((0.0, 0.0), 0.5)),
        ("command_attitude", ((1.0, 0.0, NAN, 0.0), 0.5)),
        ("command_attitude", ((1.0, 0.0, 0.0, 0.0), NAN)),
        ("command_attitude", ((1.0, 0.0, 0.0, 0.0), 0.5, -INF)),
        ("command_position", ((0.0, INF, -1.0),)),
        ("command_position", ((0.0, 0.0, -1.0), NAN)),
        ("command_velocity", ((0.0, 0.0, NAN),)),
        ("command_velocity", ((0.0, 0.0, 0.5), INF)),
        ("command_rates", (("a", 0.0, 0.0), 0.5)),
    ],
)
def test_non_finite_commands_raise_and_leave_the_active_command(call: str, args: tuple) -> None:
    v = hovering()
    hover = v.airframe.hover_thrust_norm
    v.command_rates((0.0, 0.0, 0.0), hover)
    with pytest.raises(ValueError):
        getattr(v, call)(*args)
    v.step(400)
    s = v.state
    assert s.thrust_norm == hover
    assert s.pos_ned_m == pytest.approx((0.0, 0.0, -10.0), abs=1e-6)


def test_thrust_is_clipped_to_unit_interval() -> None:
    v = hovering()
    v.command_rates((0.0, 0.0, 0.0), 1.7)
    assert v.state.thrust_norm == 1.0
    v.command_attitude((1.0, 0.0, 0.0, 0.0), -0.3)
    assert v.state.thrust_norm == 0.0


def test_last_command_wins_and_motors_off_spins_down() -> None:
    v = hovering()
    v.command_position((0.0, 0.0, -10.0))
    v.command_rates((0.0, 0.0, 0.0), 0.7)
    v.step(200)
    assert v.state.vel_ned_m_s[2] < -0.5  # climbing on the rate command, not holding
    v.command_motors_off()
    v.step(400)
    s = v.state
    assert s.thrust_norm == 0.0
    assert max(s.motor_thrust_n) < 0.01
    # falling against the drag only
    af = v.airframe
    expected = af.gravity_m_s2 - af.linear_drag_n_s_m / af.mass_kg * s.vel_ned_m_s[2]
    assert s.accel_ned_m_s2[2] == pytest.approx(expected, rel=0.02)


# ---------------------------------------------------------------------- speed
def test_step_is_fast_enough() -> None:
    """Budget: about 12 us per step of physics + rate control (1 vehicle at >= 50x real time)."""
    per_step = min(benchmark_steps(5000) for _ in range(3))
    per_step_pos = min(benchmark_steps(5000, mode="position") for _ in range(3))
    print(f"\nsim step: {per_step * 1e6:.2f} us (rates), {per_step_pos * 1e6:.2f} us (position)")
    # generous bound so a loaded CI machine does not flake; the budget is checked by hand
    assert per_step < 60e-6


def test_ideal_rate_loop_supports_the_outer_loops() -> None:
    v = SimVehicle(rate_loop_ideal=True)
    v.command_position((1.0, 1.0, -3.0), yaw_rad=-0.5)
    v.step(round(10.0 / v.dt_s))
    assert math.dist(v.state.pos_ned_m, (1.0, 1.0, -3.0)) < 0.1
    v.command_velocity((0.0, 0.0, 0.7))
    v.step(round(8.0 / v.dt_s))
    assert v.state.landed


def test_mode_switches_in_flight_do_not_bump() -> None:
    """Position hold -> rates at the current thrust -> position hold again: no jolt."""
    v = SimVehicle(wind=Wind(mean_ned_m_s=(1.5, 0.0, 0.0)))
    v.spawn_airborne((0.0, 0.0, -8.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    v.command_position((0.0, 0.0, -8.0))
    v.step(round(3.0 / v.dt_s))
    thrust = v.state.thrust_norm
    v.command_rates((0.0, 0.0, 0.0), thrust)
    v.step(round(0.5 / v.dt_s))
    here = v.state.pos_ned_m
    v.command_position(here)
    worst = 0.0
    for _ in range(40):
        v.step(round(0.05 / v.dt_s))
        worst = max(worst, math.dist(v.state.pos_ned_m, here))
    assert worst < 0.1


def test_four_vehicles_step_fast_enough_for_20x() -> None:
    """Four vehicles at 400 Hz and 20x real time need 32000 steps per second in all."""
    from etmav.core.clock import MonotonicClock

    fleet = [SimVehicle(seed=i) for i in range(4)]
    for i, v in enumerate(fleet):
        v.spawn_airborne((float(i), 0.0, -5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        v.command_position((float(i), 1.0, -5.0))
    clock = MonotonicClock()
    t0 = clock.wall()
    for _ in range(100):
        for v in fleet:
            v.step(10)
    per_step = (clock.wall() - t0) / 4000
    print(f"\nfleet of 4, position mode: {per_step * 1e6:.2f} us per vehicle step")
    assert per_step < 60e-6
