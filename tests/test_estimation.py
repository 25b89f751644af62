"""Telemetry to per-axis state: time alignment, ordering, staleness, the acceleration filters."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from etmav.vehicle.clock_restart import RESTART_SAMPLES
from etmav.vehicle.estimation import EstimatorConfig, StateEstimator, TimeAligner

HOVER_FORCE_FRD = np.array([0.0, 0.0, -9.80665])
LEVEL_Q = np.array([1.0, 0.0, 0.0, 0.0])


def test_aligner_takes_least_latency_offset() -> None:
    rng = np.random.default_rng(0)
    al = TimeAligner(window_s=10.0)
    true_offset = 100.0
    for k in range(200):
        vehicle = 0.01 * k
        al.observe_sample(vehicle, vehicle + true_offset + 0.002 + rng.exponential(0.003))
    assert al.offset_s == pytest.approx(true_offset + 0.002, abs=2e-4)
    assert al.to_local(1.0) == pytest.approx(101.002, abs=2e-4)


def test_aligner_follows_a_stalled_vehicle_clock_within_its_window() -> None:
    al = TimeAligner(window_s=1.0)
    for k in range(100):  # vehicle and local in step, 10 ms latency
        al.observe_sample(0.01 * k, 0.01 * k + 0.01)
    assert al.offset_s == pytest.approx(0.01)
    for k in range(100, 300):  # the vehicle lost 0.5 s (a stalled simulator)
        al.observe_sample(0.01 * k - 0.5, 0.01 * k + 0.01)
    assert al.offset_s == pytest.approx(0.51)


def test_timesync_is_kept_for_the_record() -> None:
    al = TimeAligner()
    al.observe_sample(0.0, 50.3)
    al.observe_timesync(local_sent_s=50.0, remote_s=-0.2, local_rx_s=50.02)  # rtt 20 ms
    al.observe_timesync(local_sent_s=51.0, remote_s=0.8005, local_rx_s=51.001)  # rtt 1 ms wins
    assert al.timesync_offset_s == pytest.approx(51.0005 - 0.8005)
    assert al.offset_s == pytest.approx(50.3)
    with pytest.raises(ValueError):
        TimeAligner().to_local(0.0)


def test_state_relative_to_target_and_ordering() -> None:
    est = StateEstimator(
        EstimatorConfig(acc_source="imu", extrapolate=False), np.array([1.0, 2.0, -5.0])
    )
    assert not est.ready and est.is_stale(0.0)
    assert est.on_attitude(0.0, 10.0, LEVEL_Q)
    assert est.on_imu(0.0, 10.0, HOVER_FORCE_FRD)
    assert est.on_position(0.01, 10.01, np.array([1.5, 2.0, -4.0]), np.array([0.1, 0.0, -0.2]))
    s = est.state()
    np.testing.assert_allclose(s.x[:, 0], [0.5, 0.0, 1.0])
    np.testing.assert_allclose(s.x[:, 1], [0.1, 0.0, -0.2])
    np.testing.assert_allclose(s.x[:, 2], 0.0, atol=1e-12)
    # an old or repeated sample is refused and counted; a non-finite one too
    assert not est.on_position(0.005, 10.02, np.zeros(3), np.zeros(3))
    assert not est.on_position(0.01, 10.02, np.zeros(3), np.zeros(3))
    assert not est.on_position(0.02, 10.02, np.array([math.nan, 0, 0]), np.zeros(3))
    assert est.counters.out_of_order == 2 and est.counters.non_finite == 1
    np.testing.assert_allclose(est.state().x[:, 0], [0.5, 0.0, 1.0])


def test_the_state_is_memoised_per_input_and_shared_read_only() -> None:
    """state() answers several callers a sample: asked again with nothing new it is the same
    object, which nobody can change in place; a new sample, time or target gives a new one."""
    est = StateEstimator(EstimatorConfig(acc_source="imu"), np.zeros(3))
    est.on_attitude(0.0, 0.0, LEVEL_Q)
    est.on_imu(0.0, 0.0, HOVER_FORCE_FRD)
    est.on_position(0.0, 0.0, np.array([1.0, 0.0, 0.0]), np.zeros(3))
    s = est.state()
    assert est.state() is s
    for arr in (s.x, s.pos_ned_m, s.vel_ned_m_s, s.acc_ned_m_s2, s.rot_ned_frd):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 7.0
    assert est.state(0.1) is not s
    est.target_ned_m = np.array([1.0, 0.0, 0.0])
    assert est.state().x[0, 0] == 0.0
    est.on_position(0.02, 0.02, np.array([2.0, 0.0, 0.0]), np.zeros(3))
    assert est.state().x[0, 0] == 1.0


def test_staleness() -> None:
    est = StateEstimator(EstimatorConfig(stale_after_s=0.3), np.zeros(3))
    est.on_attitude(0.0, 0.0, LEVEL_Q)
    est.on_position(0.0, 0.0, np.zeros(3), np.zeros(3))
    assert est.ready and not est.is_stale(0.29)
    assert est.is_stale(0.31)


def test_extrapolation_is_constant_acceleration() -> None:
    est = StateEstimator(EstimatorConfig(acc_source="imu"), np.zeros(3))
    est.on_attitude(0.0, 0.0, LEVEL_Q)
    est.on_imu(0.0, 0.0, HOVER_FORCE_FRD + np.array([1.0, 0.0, 0.0]))  # 1 m/s^2 north
    est.on_position(0.0, 0.0, np.zeros(3), np.array([2.0, 0.0, 0.0]))
    s = est.state(0.1)
    assert s.x[0, 0] == pytest.approx(2.0 * 0.1 + 0.5 * 0.01)
    assert s.x[0, 1] == pytest.approx(2.1)


def test_thrust_model_tilted() -> None:
    cfg = EstimatorConfig(acc_source="thrust_model", hover_thrust=0.5, linear_drag_1_s=1.0)
    est = StateEstimator(cfg, np.zeros(3))
    roll = 0.1
    rot = Rotation.from_euler("ZYX", [0.0, 0.0, roll])
    x, y, z, w = rot.as_quat()
    est.on_attitude(0.0, 0.0, np.array([w, x, y, z]))
    est.on_position(0.0, 0.0, np.zeros(3), np.array([0.0, 0.5, 0.0]))
    est.on_thrust_command(0.5 / math.cos(roll))  # holds altitude while rolled
    a = est.acceleration_ned_m_s2()
    assert a[1] == pytest.approx(9.80665 * math.tan(roll) - 0.5)
    assert a[2] == pytest.approx(0.0, abs=1e-12)


def test_complementary_filter_rejects_imu_noise_and_removes_bias() -> None:
    rng = np.random.default_rng(1)
    cfg = EstimatorConfig(acc_source="complementary", acc_filter_tau_s=0.3, hover_thrust=0.5)
    est = StateEstimator(cfg, np.zeros(3))
    est.on_attitude(0.0, 0.0, LEVEL_Q)
    est.on_position(0.0, 0.0, np.zeros(3), np.zeros(3))
    est.on_thrust_command(0.5)
    bias = np.array([0.05, -0.03, 0.0])  # e.g. a wrong hover thrust or wind
    accs = []
    for k in range(1, 500):
        t = 0.02 * k
        est.on_imu(t, t, HOVER_FORCE_FRD + bias + rng.normal(scale=0.1, size=3))
        accs.append(est.acceleration_ned_m_s2())
    tail = np.array(accs[-100:])
    np.testing.assert_allclose(tail.mean(axis=0), bias, atol=0.02)
    assert tail.std(axis=0).max() < 0.05  # the raw noise is 0.1


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="acc_source"):
        EstimatorConfig(acc_source="gps")
    with pytest.raises(ValueError, match="stale_after_s"):
        EstimatorConfig(stale_after_s=0)


def test_thrust_in_force_follows_the_command_history() -> None:
    est = StateEstimator(EstimatorConfig(thrust_time_constant_s=0.05), np.zeros(3))
    est.on_thrust_command(0.5, 1.0)
    est.on_thrust_command(0.7, 2.0)
    assert est.thrust_at(1.5) == pytest.approx(0.5)
    assert est.thrust_at(2.0) == pytest.approx(0.5)
    assert est.thrust_at(2.05) == pytest.approx(0.7 - 0.2 * math.exp(-1.0))
    est.on_thrust_command(0.6, 2.1)  # lagged value carried over at the switch
    before = 0.7 - 0.2 * math.exp(-2.0)
    assert est.thrust_at(2.1) == pytest.approx(before)
    assert est.thrust_at(2.2) == pytest.approx(0.6 + (before - 0.6) * math.exp(-2.0))
    ideal = StateEstimator(EstimatorConfig(), np.zeros(3))
    ideal.on_thrust_command(0.4, 1.0)
    ideal.on_thrust_command(0.6, 2.0)
    assert ideal.thrust_at(1.99) == 0.4 and ideal.thrust_at(2.0) == 0.6


def test_timesync_disagreement_is_the_least_latency() -> None:
    al = TimeAligner()
    assert al.disagreement_s is None
    for k in range(50):  # local = vehicle + 100 s, 3 ms least latency
        al.observe_sample(0.01 * k, 100.0 + 0.01 * k + 0.003 + 0.001 * (k % 3))
    al.observe_timesync(local_sent_s=100.6, remote_s=0.6005, local_rx_s=100.601)
    assert al.disagreement_s == pytest.approx(0.003, abs=1e-9)


def test_a_clock_that_goes_back_seconds_is_a_restarted_autopilot() -> None:
    """A sample a little older than the newest is a reordering on the link, one seconds older
    alone a replay; a run of them on a new rising clock is an autopilot whose time_boot_ms began
    again: told once, with the newest time before and the new clock's first."""
    est = StateEstimator(EstimatorConfig(extrapolate=False), np.zeros(3))
    assert est.on_position(70.0, 10.0, np.zeros(3), np.zeros(3))
    assert not est.on_position(69.99, 10.02, np.zeros(3), np.zeros(3))  # reordered
    assert not est.on_position(12.0, 10.03, np.zeros(3), np.zeros(3))  # one old frame replayed
    assert est.on_position(70.02, 10.04, np.zeros(3), np.zeros(3))
    assert est.counters.clock_went_back is None
    for k in range(RESTART_SAMPLES):
        assert not est.on_position(0.2 + 0.02 * k, 11.5 + 0.02 * k, np.zeros(3), np.zeros(3))
        restarted = k == RESTART_SAMPLES - 1
        assert (est.counters.clock_went_back is not None) == restarted
    assert est.counters.clock_went_back == (70.02, 0.2)


def test_the_offset_now_is_not_a_window_behind_when_the_clocks_run_at_different_rates() -> None:
    """A simulator 13 % behind its speed (its clock 0.87 s a local second): the window's least
    offset is the one of a second ago, 0.13 s off the offset now; the recent one is within
    0.03 s of it, and with equal rates both are the least latency."""
    slow, even = TimeAligner(), TimeAligner()
    for k in range(200):  # 4 s of 50 Hz samples, 2 ms latency
        local = 0.02 * k
        slow.observe_sample(0.87 * local, local + 0.002)
        even.observe_sample(local, local + 0.002)
    now = 0.02 * 199 + 0.002
    offset_now = now - 0.87 * 0.02 * 199
    assert offset_now - slow.offset_s == pytest.approx(0.13, abs=0.01)  # type: ignore[operator]
    assert abs(offset_now - slow.recent_offset_s(now)) < 0.03  # type: ignore[operator]
    assert even.recent_offset_s(now) == pytest.approx(0.002) == even.offset_s
    assert TimeAligner().recent_offset_s(1.0) is None
