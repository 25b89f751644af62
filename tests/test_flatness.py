"""The input transformation (15): exact identities, finite differences of the rigid body, limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from etmav.vehicle.flatness import (
    GRAVITY_NED_M_S2,
    THRUST_AXIS_FRD,
    InputTransform,
    SetpointLimits,
    TransformConfig,
    attitude_target,
    input_matrix,
    input_matrix_pinv,
    jerk_to_rates,
    quat_to_rot,
    rot_to_quat,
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
    """Fly the rigid body (12) with (mu_dot, omega) for +-h; d a / dt is the jerk that (15)
    inverts."""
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
        # Only the part of omega across the thrust axis moves a: the least-norm answer drops the
        # rest.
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


_WIDE = SetpointLimits(
    max_tilt_rad=math.radians(89.0),
    max_roll_pitch_rate_rad_s=1e6,
    max_yaw_rate_rad_s=1e6,
    thrust_norm_min=0.0,
    thrust_norm_max=1.0,
)


def _fly(rot0: np.ndarray, omega: np.ndarray, t: float) -> np.ndarray:
    return rot0 @ expm(skew(omega) * t)


def test_transform_closed_form_matches_rigid_body_finite_differences() -> None:
    """The daemon's path (InputTransform.__call__, plain floats): flying the rigid body (12) with
    its (mu_dot, omega) for +-h reproduces the planned jerk; with a heading reference the yaw
    rate added along r moves the heading at yaw_gain * error and leaves the jerk unchanged."""
    rng = np.random.default_rng(11)
    h = 1e-5
    for yaw_ref in (None, 0.4):
        tf = InputTransform(TransformConfig(attitude_gain_1_s=0.0, yaw_gain_1_s=2.0, limits=_WIDE))
        for _ in range(100):
            rot0 = Rotation.from_euler(
                "ZYX", [rng.uniform(-3, 3), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6)]
            ).as_matrix()
            acc = rng.normal(scale=2.0, size=3)
            jerk = rng.normal(scale=3.0, size=3)
            sp = tf(list(acc), list(jerk), [list(r) for r in rot0], yaw_ref_rad=yaw_ref)
            assert sp.clipped == ()
            omega = np.array(sp.rates_frd_rad_s)
            mu0, mu_dot = sp.mu_m_s2, sp.mu_dot_m_s3

            def a_at(t: float, rot0=rot0, omega=omega, mu0=mu0, mu_dot=mu_dot) -> np.ndarray:
                return _accel(_fly(rot0, omega, t), mu0 + mu_dot * t)

            np.testing.assert_allclose((a_at(h) - a_at(-h)) / (2 * h), jerk, atol=1e-5)
            if yaw_ref is not None:
                yaw_dot = math.remainder(
                    yaw_rad(_fly(rot0, omega, h)) - yaw_rad(_fly(rot0, omega, -h)), 2 * math.pi
                ) / (2 * h)
                err = math.remainder(yaw_ref - yaw_rad(rot0), 2 * math.pi)
                assert yaw_dot == pytest.approx(2.0 * err, abs=1e-5)


def test_ninety_degree_roll_skips_the_heading_hold_instead_of_dividing_by_zero() -> None:
    tf = InputTransform(TransformConfig(limits=_WIDE))
    for roll in (math.pi / 2, -math.pi / 2):
        rot = Rotation.from_euler("ZYX", [0.3, 0.0, roll]).as_matrix()
        sp = tf([0.0, 0.0, 0.0], [0.5, -0.2, 0.1], rot, yaw_ref_rad=0.0)
        assert sp.is_finite() and "yaw_hold" in sp.clipped
        assert sp.rates_frd_rad_s[2] == 0.0
    pitched = Rotation.from_euler("ZYX", [0.3, math.pi / 2, 0.0]).as_matrix()  # gimbal lock
    assert tf([0.0, 0.0, 0.0], [0.5, 0.0, 0.0], pitched, yaw_ref_rad=0.0).is_finite()
    assert tf.clip_counts["yaw_hold"] >= 2


def test_feedforward_may_not_tilt_beyond_the_limit() -> None:
    lim = SetpointLimits(max_tilt_rad=math.radians(30.0))
    tf = InputTransform(TransformConfig(attitude_gain_1_s=0.0, limits=lim))
    rot = Rotation.from_euler("ZYX", [0.0, 0.0, math.radians(32.0)]).as_matrix()  # rolled right
    # a jerk toward +E (thrust leaning further right): tilts further, dropped and counted
    sp = tf([0.0, 0.0, 0.0], [0.0, 3.0, 0.0], rot)
    assert "tilt_feedforward" in sp.clipped and sp.rates_frd_rad_s[:2] == (0.0, 0.0)
    # toward -E: tilts the vehicle back up, kept
    sp = tf([0.0, 0.0, 0.0], [0.0, -3.0, 0.0], rot)
    assert "tilt_feedforward" not in sp.clipped and sp.rates_frd_rad_s[0] < 0
    # a plan beyond the limit too: its direction is clipped, the feed-forward further out dropped
    sp = tf([0.0, 8.0, 0.0], [0.0, 3.0, 0.0], rot)
    assert {"tilt", "tilt_feedforward"} <= set(sp.clipped)
    assert tf.clip_counts["tilt_feedforward"] == 2
    # below the limit the feed-forward is the plan's, whatever its direction
    upright = tf([0.0, 0.0, 0.0], [0.0, 3.0, 0.0], np.eye(3))
    assert "tilt_feedforward" not in upright.clipped and upright.rates_frd_rad_s[0] != 0.0


def test_rot_to_quat_is_scipys_with_a_non_negative_w() -> None:
    rng = np.random.default_rng(11)
    rots = [Rotation.random(random_state=int(rng.integers(1 << 31))) for _ in range(200)]
    rots += [Rotation.from_euler("ZYX", e) for e in ([math.pi, 0, 0], [0, math.pi, 0], [0, 0, 3.1])]
    for rot in rots:
        q = rot_to_quat(rot.as_matrix())
        x, y, z, w = rot.as_quat()
        want = np.array([w, x, y, z]) * (1.0 if w >= 0 else -1.0)
        np.testing.assert_allclose(q, want, atol=1e-12)
        assert q[0] >= 0


def test_attitude_target_puts_the_thrust_on_the_plan_with_the_heading_held() -> None:
    """R r = (a* - g) / |a* - g|, yaw = the heading asked, the rates (15) at that attitude, and
    the thrust from the thrust-time acceleration; the tilt limit and thrust bounds clip."""
    cfg = TransformConfig(hover_thrust=0.5)
    rng = np.random.default_rng(12)
    for _ in range(200):
        acc, jerk = rng.uniform(-3, 3, size=3), rng.uniform(-1, 1, size=3)
        yaw = float(rng.uniform(-math.pi, math.pi))
        sp = attitude_target(acc, jerk, yaw, acc, cfg)
        assert sp.quat_wxyz is not None and sp.is_finite()
        rot = quat_to_rot(np.array(sp.quat_wxyz))
        mu, b = thrust_from_acceleration(acc)
        if "tilt" in sp.clipped:
            assert tilt_rad(rot) == pytest.approx(cfg.limits.max_tilt_rad, abs=1e-9)
        else:
            np.testing.assert_allclose(rot @ THRUST_AXIS_FRD, b, atol=1e-12)
            _, om = jerk_to_rates(jerk, rot, mu)
            np.testing.assert_allclose(sp.rates_frd_rad_s[:2], om[:2], atol=1e-12)
            assert sp.rates_frd_rad_s[2] == 0.0
        assert yaw_rad(rot) == pytest.approx(yaw, abs=1e-9)
        assert sp.thrust_norm == pytest.approx(min(0.9, max(0.05, 0.5 * mu / 9.80665)))
    hover = attitude_target(np.zeros(3), np.zeros(3), 0.4, np.ones(3), cfg)
    np.testing.assert_allclose(
        quat_to_rot(np.array(hover.quat_wxyz)),
        Rotation.from_euler("ZYX", [0.4, 0, 0]).as_matrix(),
        atol=1e-12,
    )
    assert hover.thrust_norm == pytest.approx(0.5 * math.sqrt(2 + (1 - 9.80665) ** 2) / 9.80665)
    counts = {"tilt": 0, "thrust": 0}
    attitude_target(np.array([30.0, 0, 0]), np.zeros(3), 0.0, np.array([0, 0, -30.0]), cfg, counts)
    assert counts == {"tilt": 1, "thrust": 1}
