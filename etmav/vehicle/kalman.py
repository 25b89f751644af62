"""A Kalman filter per axis for x = (p, v, a): the triple integrator of the paper as the process
model, driven by white jerk noise of spectral density ``jerk_psd`` (the real jerk differs from
the planned one by the vehicle's lags and the wind), with scalar measurement updates of the
position, the velocity (an estimator's output, LOCAL_POSITION_NED) and the acceleration (the
thrust model corrected by the IMU, :class:`~etmav.vehicle.estimation.StateEstimator`).

So that sensor noise does not fire the send-on-delta trigger: noise of 5 mm in position and
1 cm/s in velocity alone would spend a third of a δ = 0.05 tube; filtered, a fraction of that.

Written for the hot path in plain floats: the covariance is symmetric, kept as its six entries,
and every update is scalar (no matrix inverse). Pure mathematics: no I/O, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from etmav.core.errors import check_number


@dataclass(frozen=True)
class KalmanConfig:
    """Standard deviations of the measurements and the process noise's spectral density."""

    position_std_m: float = 0.005
    velocity_std_m_s: float = 0.01
    acceleration_std_m_s2: float = 0.05
    #: the jerk's deviation from the plan, per Hz (m^2/s^5). 0.3 measured best of {0.3, 2} on
    #: the docking with motion-capture noise, seeds 1..10 (delta events 80 against 108)
    jerk_psd_m2_s5: float = 0.3

    def __post_init__(self) -> None:
        check_number("position_std_m", self.position_std_m, gt=0, unit="m")
        check_number("velocity_std_m_s", self.velocity_std_m_s, gt=0, unit="m/s")
        check_number("acceleration_std_m_s2", self.acceleration_std_m_s2, gt=0, unit="m/s^2")
        check_number("jerk_psd_m2_s5", self.jerk_psd_m2_s5, gt=0)


class AxisKalman:
    """One axis: ``predict`` to a time, ``update`` a component with a measurement."""

    def __init__(self, cfg: KalmanConfig, x0: tuple[float, float, float], t0: float) -> None:
        self.cfg = cfg
        self.t = t0
        self.x = list(x0)
        sp, sv, sa = cfg.position_std_m, cfg.velocity_std_m_s, cfg.acceleration_std_m_s2
        # P as (pp, pv, pa, vv, va, aa): starting from one measurement of each component
        self.P = [sp * sp, 0.0, 0.0, sv * sv, 0.0, sa * sa]
        self._r = (sp * sp, sv * sv, sa * sa)

    def predict(self, t: float, jerk: float = 0.0) -> None:
        """Flow to time ``t`` with constant ``jerk`` (the plan's), adding the process noise."""
        dt = t - self.t
        if dt <= 0.0:
            return
        self.t = t
        p, v, a = self.x
        h = 0.5 * dt * dt
        self.x = [p + v * dt + a * h + jerk * h * dt / 3.0, v + a * dt + jerk * h, a + jerk * dt]
        pp, pv, pa, vv, va, aa = self.P
        # F P F^T with F = [[1, dt, h], [0, 1, dt], [0, 0, 1]]
        r0 = (pp + dt * pv + h * pa, pv + dt * vv + h * va, pa + dt * va + h * aa)
        r1 = (pv + dt * pa, vv + dt * va, va + dt * aa)
        npp = r0[0] + dt * r0[1] + h * r0[2]
        npv = r0[1] + dt * r0[2]
        nvv = r1[1] + dt * r1[2]
        q = self.cfg.jerk_psd_m2_s5
        d2 = dt * dt
        d3 = d2 * dt
        # the integrated white-jerk process noise
        self.P = [
            npp + q * d3 * d2 / 20.0,
            npv + q * d2 * d2 / 8.0,
            r0[2] + q * d3 / 6.0,
            nvv + q * d3 / 3.0,
            r1[2] + q * d2 / 2.0,
            aa + q * dt,
        ]

    def update(self, k: int, z: float) -> None:
        """Measurement ``z`` of component k (0 position, 1 velocity, 2 acceleration)."""
        pp, pv, pa, vv, va, aa = self.P
        col = ((pp, pv, pa), (pv, vv, va), (pa, va, aa))[k]  # P H^T
        s = col[k] + self._r[k]
        if not s > 0.0:
            return
        g0, g1, g2 = col[0] / s, col[1] / s, col[2] / s
        innovation = z - self.x[k]
        self.x = [
            self.x[0] + g0 * innovation,
            self.x[1] + g1 * innovation,
            self.x[2] + g2 * innovation,
        ]
        # (I - K H) P, symmetric: subtract K col^T
        self.P = [
            pp - g0 * col[0],
            pv - g0 * col[1],
            pa - g0 * col[2],
            vv - g1 * col[1],
            va - g1 * col[2],
            aa - g2 * col[2],
        ]

    def state_at(self, t: float) -> tuple[float, float, float]:
        """The state carried to time t by the process model (no noise, no jerk)."""
        dt = t - self.t
        p, v, a = self.x
        return p + v * dt + 0.5 * a * dt * dt, v + a * dt, a

    @property
    def std(self) -> tuple[float, float, float]:
        """Standard deviations of (p, v, a)."""
        return (
            math.sqrt(max(self.P[0], 0.0)),
            math.sqrt(max(self.P[3], 0.0)),
            math.sqrt(max(self.P[5], 0.0)),
        )
