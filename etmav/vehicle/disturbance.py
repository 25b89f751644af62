"""The disturbance observer: what the thrust model leaves unexplained in the IMU's acceleration,
estimated as a Kalman filter over five parameters, with their uncertainty.

The thrust model predicts the acceleration (NED) from the thrust commanded (through the rotors'
lag), the measured attitude and the nominal drag: ``m = f + g e_d - c v`` with f = -R e_z mu.
What the IMU measures beyond it, ``y = a_imu - m``, is modelled per axis i as

    y_i = d_i - b v_i + k f_i + noise

- ``d`` (3): an acceleration the airframe does not make, slowly varying: the wind's force (the
  drag of the air's speed, c w), a force nobody modelled; a random walk;
- ``b``: the drag per unit mass the model lacks (1/s; the airframe's drag is c + b);
- ``k``: the thrust's relative gain error (the rotors make (1 + k) f: a wrong mass, a wrong
  MPC_THR_HOVER, a weak battery); the vertical part of d and k look alike while the thrust is
  steady and separate as it changes, which the filter's covariance carries.

The drag and gain terms follow the flight at once (they scale with v and f), where a low-pass
of the residual lags by its time constant: at the send-on-delta threshold of 0.05 m/s^2 a lag
of 0.2 s on a drag error of 1/s fires the trigger. ``disturbance_tau_s`` sets how fast d
follows (the random walk's intensity against the measurement noise: a steady-state gain of
dt / tau per sample). Pure: values in, values out; no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from etmav.core.errors import check_number

#: The measurement noise the filter is tuned against (m/s^2, per sample): only the ratio to
#: the random walks matters for d; it sets how much a sample teaches b and k.
MEASUREMENT_STD_M_S2 = 0.05
#: Prior standard deviations: d (m/s^2), b (1/s), k.
PRIOR_STD = (3.0, 3.0, 3.0, 0.3, 0.1)
#: Random walks of b (1/s per sqrt(s)) and k (per sqrt(s)): both change slowly.
DRIFT_B = 0.02
DRIFT_K = 0.005
#: After a restart only d is learned for this long (s): the first samples after our setpoints
#: take over carry the autopilot's own thrust and the rotors' settling, which b and k (their
#: regressors v and f large and growing together) would otherwise take for themselves.
WARM_UP_S = 1.0
#: |k| is kept below this (a thrust gain error of 50 %) and b below MAX_B (1/s: the drag
#: again three times over the model's and more).
MAX_K = 0.5
MAX_B = 3.0
#: ... and the drag compensated, c + b, above this share of the model's c. A drag below zero
#: does not exist, and compensated it is a positive feedback on the velocity; in gusts the filter
#: drives b there (the vehicle's velocity follows the part of the gust d has not yet caught, so
#: the regression on v takes it for drag: b = -1.2/s and beyond, measured in 4 m/s with 1 m/s
#: gusts, where c is 1/s).
MIN_DRAG_SHARE = 0.25


@dataclass(frozen=True)
class Disturbance:
    """The estimate: d (NED, m/s^2), the drag error b (1/s), the thrust gain error k, and the
    standard deviations of d."""

    d: tuple[float, float, float] = (0.0, 0.0, 0.0)
    b: float = 0.0
    k: float = 0.0
    d_std: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def acceleration(self, v: Sequence[float], f: Sequence[float]) -> list[float]:
        """The unmodelled acceleration at velocity v with the thrust acceleration f (NED)."""
        return [self.d[i] - self.b * v[i] + self.k * f[i] for i in range(3)]


NONE = Disturbance()


class DisturbanceObserver:
    """The five-parameter Kalman filter; :meth:`update` on each IMU sample (in the air, our
    setpoints in control), :meth:`estimate` for the composer and the state. In plain floats:
    it runs on every IMU sample, where numpy's per-call cost on 5 x 5 arrays would be most of
    the time (about 5x slower, measured)."""

    def __init__(self, tau_s: float, drag_1_s: float = 0.0) -> None:
        check_number("disturbance_tau_s", tau_s, gt=0, unit="s")
        check_number("linear_drag_1_s", drag_1_s, ge=0, unit="1/s")
        self.tau_s = tau_s
        #: the lowest b: the drag compensated stays MIN_DRAG_SHARE of the model's c, or more
        self.min_b = -(1.0 - MIN_DRAG_SHARE) * drag_1_s
        self.x = [0.0] * 5
        self.P = [[(PRIOR_STD[i] ** 2 if i == j else 0.0) for j in range(5)] for i in range(5)]
        self._t: float | None = None
        self._since: float | None = None  # when the current run of updates began
        self.updates = 0

    def restart(self) -> None:
        """d unknown again (the vehicle left the ground, or our setpoints took over); the
        drag and gain errors learned are kept."""
        for i in range(3):
            self.x[i] = 0.0
            for j in range(5):
                self.P[i][j] = self.P[j][i] = 0.0
            self.P[i][i] = PRIOR_STD[i] ** 2
        self._t = self._since = None

    def update(
        self,
        t: float,
        y: Sequence[float],
        v: Sequence[float],
        f: Sequence[float],
    ) -> None:
        """The IMU's residual ``y`` against the model at vehicle time ``t``, with the velocity
        ``v`` and the modelled thrust acceleration ``f`` then."""
        if not math.isfinite(sum(y) + sum(v) + sum(f)):
            return
        r = MEASUREMENT_STD_M_S2**2
        x, P = self.x, self.P
        if self._t is not None:
            dt = min(max(t - self._t, 0.0), 0.5)
            # the random walk of d: a steady-state gain of about dt / tau per sample
            q_d = r * (dt / self.tau_s) ** 2
            for i in range(3):
                P[i][i] += q_d
            P[3][3] += DRIFT_B**2 * dt
            P[4][4] += DRIFT_K**2 * dt
        self._t = t
        if self._since is None:
            self._since = t
        learn = t - self._since >= WARM_UP_S  # b and k too (else their regressors are 0)
        for i in range(3):  # three scalar measurements, one per axis: h = e_i, -v_i, f_i
            vi, fi = (-float(v[i]), float(f[i])) if learn else (0.0, 0.0)
            ph = [P[m][i] + P[m][3] * vi + P[m][4] * fi for m in range(5)]
            s = ph[i] + ph[3] * vi + ph[4] * fi + r
            innov = float(y[i]) - (x[i] + x[3] * vi + x[4] * fi)
            gain = [p / s for p in ph]
            for m in range(5):
                x[m] += gain[m] * innov
                row, gm = P[m], gain[m]
                for n in range(5):
                    row[n] -= gm * ph[n]
        x[3] = min(max(x[3], self.min_b), MAX_B)
        x[4] = min(max(x[4], -MAX_K), MAX_K)
        self.updates += 1

    def estimate(self) -> Disturbance:
        x, P = self.x, self.P
        return Disturbance(
            (x[0], x[1], x[2]),
            x[3],
            x[4],
            tuple(math.sqrt(max(0.0, P[i][i])) for i in range(3)),  # type: ignore[arg-type]
        )
