"""Telemetry no real vehicle sends is rejected before it reaches the estimate: a far-future time
stamp, a position or attitude jump, values beyond physical bounds; counted, one alarm per kind."""

from __future__ import annotations

import math

import numpy as np

from etmav.vehicle.estimation import EstimatorConfig, StateEstimator

LEVEL = (1.0, 0.0, 0.0, 0.0)


def _flying(n: int = 50) -> tuple[StateEstimator, float]:
    """An estimator fed n samples of a vehicle moving north at 1 m/s, 50 Hz."""
    est = StateEstimator(EstimatorConfig(hover_thrust=0.5), np.zeros(3))
    t = 0.0
    for k in range(n):
        t = 10.0 + 0.02 * k
        assert est.on_attitude(t, t + 90.0, LEVEL)
        assert est.on_imu(t, t + 90.0, (0.0, 0.0, -9.80665))
        assert est.on_position(t, t + 90.0, (t - 10.0, 0.0, -5.0), (1.0, 0.0, 0.0))
    return est, t


def test_a_far_future_time_stamp_is_rejected_and_does_not_move_the_clock() -> None:
    est, t = _flying()
    before = est.vehicle_now(t + 90.02)
    assert not est.on_position(t + 3600.0, t + 90.02, (t - 9.98, 0.0, -5.0), (1.0, 0.0, 0.0))
    assert not est.on_attitude(1e6, t + 90.02, LEVEL)
    assert est.vehicle_now(t + 90.02) == before
    assert est.plausibility.rejected["time_jump"] == 2
    assert [k for k, _ in est.plausibility.alarms] == ["time_jump"]  # one alarm per kind
    # the real next sample is still taken
    assert est.on_position(t + 0.02, t + 90.02, (t - 9.98, 0.0, -5.0), (1.0, 0.0, 0.0))


def test_a_spoofed_position_burst_is_rejected_and_then_the_telemetry_goes_stale() -> None:
    est, t = _flying()
    for k in range(1, 51):  # 50 frames that put the vehicle 5 m east
        tk = t + 0.02 * k
        assert not est.on_position(tk, tk + 90.0, (tk - 10.0, 5.0, -5.0), (1.0, 0.0, 0.0))
    assert est.plausibility.rejected["position_jump"] == 50
    assert abs(float(est.state().pos_ned_m[1])) < 1e-9  # the estimate never went east
    assert est.is_stale(t + 91.0)  # no believable position for 1 s: a failsafe's case


def test_an_attitude_flip_that_the_rates_do_not_explain_is_rejected() -> None:
    est, t = _flying()
    flipped = (0.0, 1.0, 0.0, 0.0)  # upside down, 20 ms after level, no body rate
    assert not est.on_attitude(t + 0.02, t + 90.02, flipped, (0.0, 0.0, 0.0))
    assert est.plausibility.rejected["attitude_jump"] == 1
    assert est.rot_rows[2][2] == 1.0  # still level
    # a real roll at 1 rad/s is believed
    a = 0.02
    q = (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0)
    assert est.on_attitude(t + 0.04, t + 90.04, q, (1.0, 0.0, 0.0))


def test_values_beyond_physical_bounds_are_rejected() -> None:
    est, t = _flying()
    assert not est.on_position(t + 0.02, t + 90.02, (1e5, 0.0, -5.0), (1.0, 0.0, 0.0))
    assert not est.on_position(t + 0.02, t + 90.02, (t - 9.98, 0.0, -5.0), (900.0, 0.0, 0.0))
    assert not est.on_imu(t + 0.02, t + 90.02, (0.0, 0.0, -5000.0))
    assert not est.on_attitude(t + 0.02, t + 90.02, (2.0, 0.0, 0.0, 0.0))
    assert est.plausibility.rejected["beyond_bounds"] == 4
