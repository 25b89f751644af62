"""The input transformation (15): exact identities, finite differences of the rigid body, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from etmav.flatness import (
    GRAVITY_NED_M_S2,
    THRUST_AXIS_FRD,
    InputTransform,
    SetpointLimits,
    TransformConfig,
    input_matrix,
    input_matrix_pinv,
    jerk_to_rates,
    quat_to_rot,
    skew,
    thrust_from_acceleration,
    tilt_rad,
    yaw_rad,
)


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    return Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()


def test_skew_is_cross_product() -> None:
    rng = np.random.default_rng(0)
    for _ in range(100):
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-14)


def test_pinv_is_exact_right_inverse() -> None:
    rng = np.random.default_rng(1)
    for _ in range(1000):
        r = rng.normal(size=3)
        r /= np.linalg.norm(r)
        mu = float(rng.uniform(0.01, 40.0)) * rng.choice([-1.0, 1.0])
        m = input_matrix(mu, r)
        np.testing.assert_allclose(m @ input_matrix_pinv(mu, r), np.eye(3), atol=1e-12)
        # ... and the minimum-norm one: equal to the Moore-Penrose pseudo-inverse.
        np.testing.assert_allclose(input_matrix_pinv(mu, r), np.linalg.pinv(m), atol=1e-9)


def test_pinv_refuses_zero_thrust() -> None:
    with pytest.raises(ValueError, match="mu"):
        input_matrix_pinv(0.0)


def _accel(rot: np.ndarray, mu: float) -> np.ndarray:
    return rot @ THRUST_AXIS_FRD * mu + GRAVITY_NED_M_S2


def test_rates_reproduce_finite_difference_jerk() -> None:
    """Fly the rigid body (12) with (mu_dot, omega) for +-h; d a / dt is the jerk that (15) inverts."""
    rng = np.random.default_rng(2)
    h = 1e-5
    for _ in range(200):
        rot0 = _random_rotation(rng)
        mu0 = float(rng.uniform(2.0, 20.0))
        mu_dot = float(rng.normal())
        omega = rng.normal(size=3)

        def a_at(t: float, rot0=rot0, mu0=mu0, mu_dot=mu_dot, omega=omega) -> np.ndarray:
            return _accel(rot0 @ expm(skew(omega) * t), mu0 + mu_dot * t)

        jerk = (a_at(h) - a_at(-h)) / (2 * h)
        got_mu_dot, got_omega = jerk_to_rates(jerk, rot0, mu0)
        assert got_mu_dot == pytest.approx(mu_dot, abs=1e-6)
        # Only the part of omega across the thrust axis moves a: the least-norm answer drops the rest.
        expected = omega - THRUST_AXIS_FRD * (THRUST_AXIS_FRD @ omega)
        np.testing.assert_allclose(got_omega, expected, atol=1e-6)
        np.testing.assert_allclose(got_omega @ THRUST_AXIS_FRD, 0.0, atol=1e-12)


def test_thrust_magnitude_and_direction() -> None:
    mu, b = thrust_from_acceleration(np.zeros(3))
    assert mu == pytest.approx(9.80665)
    np.testing.assert_allclose(b, [0, 0, -1])
    mu, b = thrust_from_acceleration(np.array([1.0, 0.0, 0.0]))
    assert mu == pytest.approx(math.hypot(1.0, 9.80665))
    assert b[0] > 0 and b[2] < 0
    with pytest.raises(ValueError, match="free fall"):
        thrust_from_acceleration(GRAVITY_NED_M_S2)


def test_hover_is_hover_thrust_and_zero_rates() -> None:
    tf = InputTransform(TransformConfig(hover_thrust=0.42))
    sp = tf(np.zeros(3), np.zeros(3), np.eye(3), yaw_ref_rad=0.0)
    assert sp.thrust_norm == pytest.approx(0.42)
    np.testing.assert_allclose(sp.rates_frd_rad_s, 0.0, atol=1e-15)
    assert sp.clipped == () and sp.is_finite()


def test_quaternion_and_euler_helpers() -> None:
    rng = np.random.default_rng(3)
    for _ in range(50):
        rot = Rotation.random(random_state=int(rng.integers(1 << 31)))
        x, y, z, w = rot.as_quat()
        np.testing.assert_allclose(quat_to_rot(np.array([w, x, y, z])), rot.as_matrix(), atol=1e-12)
        yaw = rot.as_euler("ZYX")[0]
        assert yaw_rad(rot.as_matrix()) == pytest.approx(yaw, abs=1e-9)
    assert tilt_rad(np.eye(3)) == pytest.approx(0.0)
    tilted = Rotation.from_euler("ZYX", [0.3, 0.2, 0.0]).as_matrix()
    assert tilt_rad(tilted) == pytest.approx(0.2, abs=1e-12)


def test_feedforward_flies_the_triple_integrator() -> None:
    """An ideal rigid body commanded by the pure feed-forward follows the planned a*(t) exactly."""
    tf = InputTransform(
        TransformConfig(
            attitude_gain_1_s=0.0, yaw_gain_1_s=0.0, limits=SetpointLimits(thrust_norm_max=1.0)
        )
    )
    dt = 1e-4
    rot = np.eye(3)
    w = np.array([1.1, 0.7, 1.3])

    def plan(t: float) -> tuple[np.ndarray, np.ndarray]:
        acc = np.array(
            [0.8 * math.sin(w[0] * t), 0.5 * (1 - math.cos(w[1] * t)), -0.6 * math.sin(w[2] * t)]
        )
        jerk = np.array(
            [
                0.8 * w[0] * math.cos(w[0] * t),
                0.5 * w[1] * math.sin(w[1] * t),
                -0.6 * w[2] * math.cos(w[2] * t),
            ]
        )
        return acc, jerk

    t = 0.0
    while t < 3.0:
        acc, jerk = plan(t)
        sp = tf(acc, jerk, rot)
        rot = rot @ expm(skew(np.array(sp.rates_frd_rad_s)) * dt)
        t += dt
    acc, _ = plan(t)
    mu, _ = thrust_from_acceleration(acc)
    np.testing.assert_allclose(_accel(rot, mu), acc, atol=2e-3)


def test_feedback_turns_thrust_toward_plan() -> None:
    tf = InputTransform(TransformConfig(attitude_gain_1_s=5.0))
    rot = Rotation.from_euler("ZYX", [0.0, 0.0, 0.2]).as_matrix()  # rolled right: thrust leans +E
    sp = tf(np.zeros(3), np.zeros(3), rot, yaw_ref_rad=0.0)
    assert sp.rates_frd_rad_s[0] < 0  # roll back left
    assert sp.rates_frd_rad_s[1] == pytest.approx(0.0, abs=1e-12)


def test_limits_clip_and_count() -> None:
    lim = SetpointLimits(
        max_tilt_rad=math.radians(10),
        max_roll_pitch_rate_rad_s=0.5,
        max_yaw_rate_rad_s=0.2,
        thrust_norm_min=0.1,
        thrust_norm_max=0.6,
    )
    tf = InputTransform(TransformConfig(attitude_gain_1_s=10.0, limits=lim))
    sp = tf(np.array([5.0, 0.0, -8.0]), np.array([0.0, 30.0, 0.0]), np.eye(3), yaw_ref_rad=1.0)
    assert set(sp.clipped) >= {"tilt", "roll_rate", "pitch_rate", "yaw_rate", "thrust"}
    assert abs(sp.rates_frd_rad_s[0]) <= 0.5 and abs(sp.rates_frd_rad_s[1]) <= 0.5
    assert abs(sp.rates_frd_rad_s[2]) <= 0.2
    assert sp.thrust_norm == 0.6
    assert all(tf.clip_counts[name] == 1 for name in sp.clipped)
    with pytest.raises(ValueError, match="max_tilt_rad"):
        SetpointLimits(max_tilt_rad=2.0)
