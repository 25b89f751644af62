"""The disturbance observer, the envelope it leaves and its feed-forward: checked against a least-
squares fit (numpy's, not ours), against the physics of a tilted thrust, and end to end through
the estimator and the setpoint composer on a simulated airframe that is heavier, draggier and
in a wind the model knows nothing of."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etmav.companion.setpoint import (
    COMPENSATION_FLOOR_M_S2,
    SetpointComposer,
    compensated,
    shrunk,
)
from etmav.core.daemon_config import DaemonConfig
from etmav.vehicle.disturbance import WARM_UP_S, Disturbance, DisturbanceObserver
from etmav.vehicle.envelope import hold_envelope
from etmav.vehicle.estimation import EstimatorConfig, StateEstimator
from etmav.vehicle.flatness import STANDARD_GRAVITY_M_S2 as G


def _excitation(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, velocities and thrust accelerations of a manoeuvring flight (50 Hz)."""
    t = np.arange(n) * 0.02
    v = np.stack([np.sin(t), np.cos(0.7 * t), 0.3 * np.sin(1.3 * t)], axis=1)
    f = np.stack([0.5 * np.sin(2 * t), 0.3 + 0 * t, -G + np.sin(0.9 * t)], axis=1)
    return t, v, f


def test_it_finds_a_steady_disturbance_a_drag_error_and_a_thrust_gain_error() -> None:
    rng = np.random.default_rng(1)
    t, v, f = _excitation(3000)
    d, b, k = np.array([2.0, -1.0, 0.5]), 1.0, -0.15
    y = d - b * v + k * f + rng.normal(0.0, 0.05, v.shape)
    ob = DisturbanceObserver(0.2)
    for i in range(len(t)):
        ob.update(float(t[i]), list(y[i]), list(v[i]), list(f[i]))
    est = ob.estimate()
    # the same model fitted by least squares over the last 20 s (d constant there)
    last = slice(-1000, None)
    rows = [
        np.column_stack([np.eye(3)[i].repeat(1000).reshape(3, -1).T, -v[last, i], f[last, i]])
        for i in range(3)
    ]
    fit, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate([y[last, i] for i in range(3)]))
    # within the filter's own uncertainty (d's vertical part and k look alike while the
    # thrust stays near g: its spread is the widest)
    for i in range(3):
        assert abs(est.d[i] - fit[i]) <= 3 * est.d_std[i] + 0.02, i
    assert (est.b, est.k) == pytest.approx((fit[3], fit[4]), abs=0.02)
    assert (est.b, est.k) == pytest.approx((b, k), abs=0.03)
    assert all(0 < s < 0.2 for s in est.d_std)


def test_the_drag_compensated_never_falls_below_a_quarter_of_the_models() -> None:
    """A residual that grows with the velocity (as a gust's does, the vehicle pushed along by
    it) reads as less drag; b stops where c + b is a quarter of c (below zero it would be a
    positive velocity feedback), and a drag error within that is still learned."""
    t, v, f = _excitation(3000)
    c = 1.0
    for b_true, b_want in ((-2.0, -0.75 * c), (-0.5, -0.5)):
        ob = DisturbanceObserver(0.2, drag_1_s=c)
        y = -b_true * v
        for i in range(len(t)):
            ob.update(float(t[i]), list(y[i]), list(v[i]), list(f[i]))
        assert ob.estimate().b == pytest.approx(b_want, abs=0.03), b_true
    with pytest.raises(ValueError, match="linear_drag_1_s"):
        DisturbanceObserver(0.2, drag_1_s=-1.0)


def test_d_follows_a_step_at_its_time_constant_and_b_k_wait_for_the_warm_up() -> None:
    ob = DisturbanceObserver(0.1)
    v, f = [0.5, 0.0, 0.0], [0.0, 0.0, -G]
    t = 0.0
    while t < WARM_UP_S - 0.05:  # a wind's force of 3 m/s^2 north, from the first sample
        ob.update(t, [3.0, 0.0, 0.0], v, f)
        t += 0.02
    est = ob.estimate()
    assert est.d[0] == pytest.approx(3.0, abs=0.05) and est.b == 0.0 and est.k == 0.0
    ob.restart()  # our setpoints took over again: d unknown, what was learned of b, k kept
    assert ob.estimate().d == (0.0, 0.0, 0.0)
    ob.update(10.0, [math.nan, 0.0, 0.0], v, f)  # a non-finite sample is no sample
    assert ob.updates == sum(1 for _ in range(int((WARM_UP_S - 0.05) / 0.02) + 1))


def test_the_envelope_of_a_hold_in_wind() -> None:
    still = hold_envelope((0.0, 0.0, 0.0), 0.5, math.radians(45), 0.05, 0.9)
    assert still.tilt_deg == 0.0 and still.thrust_norm == pytest.approx(0.5)
    assert still.horizontal_left_m_s2 == pytest.approx(G)  # tan 45 deg
    assert still.exceeded == ""
    # 12 m/s of wind on 1 N/(m/s) per kg: 12 m/s^2 downwind, 50.7 deg to hold
    gale = hold_envelope((12.0, 0.0, 0.0), 0.5, math.radians(45), 0.05, 0.9)
    assert gale.tilt_deg == pytest.approx(math.degrees(math.atan2(12.0, G)))
    assert gale.exceeded.startswith("holding station needs 50.7 deg of tilt")
    assert gale.horizontal_left_m_s2 == 0.0
    # a vehicle 40 % heavier than the model: hover asks 1.4 x 0.5 = 0.7; 0.9 leaves 2.8 m/s^2
    heavy = hold_envelope((0.0, 0.0, 0.4 * G), 0.5, math.radians(45), 0.05, 0.9)
    assert heavy.thrust_norm == pytest.approx(0.7) and heavy.exceeded == ""
    assert heavy.up_left_m_s2 == pytest.approx(0.9 / 0.5 * G - 1.4 * G)
    brick = hold_envelope((0.0, 0.0, 0.9 * G), 0.5, math.radians(45), 0.05, 0.9)
    assert "beyond the thrust limit of 0.9" in brick.exceeded


def test_the_feed_forward_makes_the_rotors_cancel_what_the_observer_found() -> None:
    """With the rotors making (1 + k) f, drag (c + b) v and a push d, the thrust the composer
    asks of the transformation gives the planned acceleration (all but floor^2 / e of a
    compensation e far above the noise floor: here under 0.2 %)."""
    c = 1.0
    dist = Disturbance((1.5, -0.7, 0.9), b=0.4, k=-0.2)
    ref = [(0.0, 0.3, 0.2, 0.1), (0.0, -0.5, -0.1, 0.0), (0.0, 0.1, 0.05, -0.2)]
    acc, jerk = compensated(ref, c, dist)
    f_cmd = np.array(acc) - np.array([0.0, 0.0, G])  # the transformation's thrust vector
    v = np.array([r[1] for r in ref])
    a_true = (1 + dist.k) * f_cmd + np.array([0.0, 0.0, G]) - (c + dist.b) * v + dist.d
    assert a_true == pytest.approx([r[2] for r in ref], abs=0.005)
    # the jerk fed forward: the thrust vector's rate, scaled the same way
    assert jerk == pytest.approx(tuple((r[3] + (c + dist.b) * r[2]) / (1 + dist.k) for r in ref))


def test_a_compensation_at_the_imus_noise_is_barely_fed_forward_a_real_one_whole() -> None:
    """The observer's estimate carries the IMU's noise: a compensation of its size (a few
    cm/s^2) is fed forward barely, one at the floor by half, a wind's nearly whole; signs
    kept, and floor 0 feeds everything."""
    floor = COMPENSATION_FLOOR_M_S2
    nominal = (1.0, -2.0, 0.5)
    out = shrunk((1.0 + 0.02, -2.0 - floor, 0.5 + 2.0), nominal)
    fed = [o - n for o, n in zip(out, nominal, strict=True)]
    assert 0.0 < fed[0] < 0.15 * 0.02  # noise: under 15 % of it
    assert fed[1] == pytest.approx(-0.5 * floor)
    assert fed[2] == pytest.approx(2.0, rel=1e-3)
    assert shrunk((3.0, 2.0, 1.0), nominal, 0.0) == pytest.approx((3.0, 2.0, 1.0))
    assert shrunk(nominal, nominal) == nominal


def _imu(est: StateEstimator, t: float, acc_ned: np.ndarray) -> None:
    """A level vehicle's IMU sample of the acceleration acc_ned (FRD = NED when level)."""
    est.on_imu(t, t, list(acc_ned - np.array([0.0, 0.0, G])))


def test_the_estimator_observes_only_in_the_air_with_our_setpoints_in_control() -> None:
    cfg = EstimatorConfig(hover_thrust=0.5, linear_drag_1_s=1.0, disturbance_tau_s=0.1)
    est = StateEstimator(cfg, np.zeros(3))
    est.on_position(0.0, 0.0, [0.0, 0.0, -5.0], [0.0, 0.0, 0.0])
    est.on_attitude(0.0, 0.0, [1.0, 0.0, 0.0, 0.0])
    est.on_thrust_command(0.5, 0.0)  # hover, level: the model says a = 0
    wind_force = np.array([2.0, 0.0, 0.0])  # 2 m/s of wind on 1 N/(m/s) per kg
    for k in range(1, 20):  # the autopilot flies: our commands are not the rotors'
        _imu(est, 0.02 * k, wind_force)
    assert est.disturbance.d == (0.0, 0.0, 0.0)
    est.set_control(True, grounded=False)
    for k in range(20, 60):
        _imu(est, 0.02 * k, wind_force)
    assert est.disturbance.d[0] == pytest.approx(2.0, abs=0.01)
    # the state's acceleration is the IMU's, explained: model + what the observer found
    assert est.state().acc_ned_m_s2 == pytest.approx(wind_force, abs=0.01)
    est.set_control(True, grounded=True)  # on the ground: nothing is estimated, nothing fed
    assert est.disturbance.d == (0.0, 0.0, 0.0)


def test_the_composer_leans_into_the_wind_the_observer_found() -> None:
    """Hovering in a 2 m/s^2 push north: the setpoint turns the level vehicle's thrust south
    (its pitch rate) and asks for |(-2, 0, -g)| of thrust."""
    cfg = DaemonConfig(hover_thrust=0.5)
    comp = SetpointComposer(cfg, 0.5)
    level = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    hover = [(0.0, 0.0, 0.0, 0.0)] * 3
    calm = comp.compose(lambda t: hover, 0.0, 0.0, level, 0.0)
    windy = comp.compose(
        lambda t: hover, 0.0, 0.0, level, 0.0, disturbance=Disturbance((2.0, 0.0, 0.0))
    )
    assert calm.setpoint.thrust_norm == pytest.approx(0.5)  # type: ignore[union-attr]
    fed = 2.0 * 4.0 / (4.0 + COMPENSATION_FLOOR_M_S2**2)  # all but 0.06 % of it
    assert windy.setpoint.thrust_norm == pytest.approx(0.5 * math.hypot(fed, G) / G)  # type: ignore[union-attr]
    # nose up (FRD pitch > 0) tilts the thrust back, south, against the push
    assert windy.setpoint.rates_frd_rad_s[1] > 0  # type: ignore[union-attr]
