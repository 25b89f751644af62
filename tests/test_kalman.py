"""The per-axis Kalman filter against the textbook matrix form (numpy), and what it is for: less
noise in p and v than the raw samples, no lag on a moving target."""

from __future__ import annotations

import numpy as np
import pytest

from etmav.vehicle.kalman import AxisKalman, KalmanConfig


def _textbook(
    cfg: KalmanConfig, steps: list[tuple[float, int, float]], x0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    x = x0.astype(float).copy()
    r = [cfg.position_std_m**2, cfg.velocity_std_m_s**2, cfg.acceleration_std_m_s2**2]
    P = np.diag(r)
    t = 0.0
    q = cfg.jerk_psd_m2_s5
    for t_new, k, z in steps:
        dt = t_new - t
        if dt > 0:
            F = np.array([[1, dt, dt * dt / 2], [0, 1, dt], [0, 0, 1]])
            Q = q * np.array(
                [
                    [dt**5 / 20, dt**4 / 8, dt**3 / 6],
                    [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                    [dt**3 / 6, dt**2 / 2, dt],
                ]
            )
            x, P, t = F @ x, F @ P @ F.T + Q, t_new
        H = np.zeros((1, 3))
        H[0, k] = 1.0
        S = H @ P @ H.T + r[k]
        K = P @ H.T / S
        x = x + (K * (z - H @ x)).ravel()
        P = (np.eye(3) - K @ H) @ P
    return x, P


def test_the_filter_is_the_textbook_kalman_filter() -> None:
    rng = np.random.default_rng(0)
    cfg = KalmanConfig()
    steps = []
    t = 0.0
    for _ in range(300):
        t += float(rng.uniform(0.005, 0.05))
        for k in rng.permutation(3):
            steps.append((t, int(k), float(rng.normal())))
    x0 = np.array([0.1, -0.2, 0.3])
    kf = AxisKalman(cfg, (0.1, -0.2, 0.3), 0.0)
    for t_new, k, z in steps:
        kf.predict(t_new)
        kf.update(k, z)
    x, P = _textbook(cfg, steps, x0)
    np.testing.assert_allclose(kf.x, x, rtol=1e-9, atol=1e-12)
    full = np.array(
        [[kf.P[0], kf.P[1], kf.P[2]], [kf.P[1], kf.P[3], kf.P[4]], [kf.P[2], kf.P[4], kf.P[5]]]
    )
    np.testing.assert_allclose(full, P, rtol=1e-7, atol=1e-14)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_noise_shrinks_and_a_moving_axis_is_tracked_without_lag(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg = KalmanConfig()
    dt, jerk = 0.02, 0.8  # a jerk of the docking's size, unknown to the filter
    ts = np.arange(0.0, 10.0, dt)
    a = jerk * np.sin(ts)
    v = jerk * (1 - np.cos(ts))
    p = jerk * (ts - np.sin(ts))
    kf = AxisKalman(cfg, (0.0, 0.0, 0.0), 0.0)
    raw, filt = [], []
    for k, t in enumerate(ts[1:], start=1):
        zp = p[k] + rng.normal(0, cfg.position_std_m)
        zv = v[k] + rng.normal(0, cfg.velocity_std_m_s)
        za = a[k] + rng.normal(0, 0.01)
        kf.predict(float(t))
        for i, z in enumerate((zp, zv, za)):
            kf.update(i, float(z))
        raw.append((zp - p[k], zv - v[k]))
        filt.append((kf.x[0] - p[k], kf.x[1] - v[k]))
    raw_rms = np.sqrt(np.mean(np.square(raw[50:]), axis=0))
    filt_rms = np.sqrt(np.mean(np.square(filt[50:]), axis=0))
    assert np.all(filt_rms < 0.7 * raw_rms), (raw_rms, filt_rms)
    assert abs(np.mean(np.array(filt[50:])[:, 0])) < 1e-3  # no lag: no bias on the moving axis
