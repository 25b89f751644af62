"""What the simulated autopilot says of its own estimator (ESTIMATOR_STATUS): which outputs are
valid and how accurate its position is.

The simulator's estimate is the true state plus the configured sensor noise, so its accuracy is
that noise (a position noise of 5 mm: 5 mm), never better than :data:`ACCURACY_FLOOR_M` (a
motion-capture EKF2 reports a few millimetres); ``estimator.horiz_accuracy_m`` and
``vert_accuracy_m`` say otherwise (an RTK fix that has dropped to a float solution, a
motion-capture volume seen by too few cameras). Which outputs are valid follows EKF2's aiding
parameters as PX4 names them: without external-vision (``EKF2_EV_CTRL`` bit 0) or GNSS
(``EKF2_GPS_CTRL`` bit 0) horizontal position there is no horizontal position, only its
dead-reckoned prediction ending.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.environment import SensorNoise
from sim.params import ParamStore

#: ESTIMATOR_STATUS_FLAGS (common.xml)
ESTIMATOR_ATTITUDE = 1
ESTIMATOR_VELOCITY_HORIZ = 2
ESTIMATOR_VELOCITY_VERT = 4
ESTIMATOR_POS_HORIZ_REL = 8
ESTIMATOR_POS_HORIZ_ABS = 16
ESTIMATOR_POS_VERT_ABS = 32
ESTIMATOR_POS_VERT_AGL = 64
ESTIMATOR_PRED_POS_HORIZ_REL = 256
ESTIMATOR_PRED_POS_HORIZ_ABS = 512
#: The best accuracy reported (m, 1 sigma).
ACCURACY_FLOOR_M = 0.002
#: Bit 0 of EKF2_EV_CTRL and of EKF2_GPS_CTRL: horizontal position fused.
HORIZONTAL_POSITION_BIT = 1


@dataclass(frozen=True)
class EstimatorSpec:
    """``estimator:`` of the simulator config: the accuracies reported (m, 1 sigma; None: the
    configured position noise, at least :data:`ACCURACY_FLOOR_M`)."""

    horiz_accuracy_m: float | None = None
    vert_accuracy_m: float | None = None

    def accuracies_m(self, noise: SensorNoise | None) -> tuple[float, float]:
        """(horizontal, vertical) accuracy reported, with ``noise`` the sensors'."""
        measured = max(ACCURACY_FLOOR_M, 0.0 if noise is None else noise.pos_std_m)
        h = measured if self.horiz_accuracy_m is None else self.horiz_accuracy_m
        v = measured if self.vert_accuracy_m is None else self.vert_accuracy_m
        return h, v


def status_flags(params: ParamStore) -> int:
    """ESTIMATOR_STATUS.flags under EKF2's aiding parameters ``params``."""
    flags = ESTIMATOR_ATTITUDE | ESTIMATOR_VELOCITY_HORIZ | ESTIMATOR_VELOCITY_VERT
    flags |= ESTIMATOR_POS_VERT_ABS | ESTIMATOR_POS_VERT_AGL
    aided = (
        params.get_int("EKF2_EV_CTRL") | params.get_int("EKF2_GPS_CTRL")
    ) & HORIZONTAL_POSITION_BIT
    if aided:
        flags |= ESTIMATOR_POS_HORIZ_REL | ESTIMATOR_POS_HORIZ_ABS
        flags |= ESTIMATOR_PRED_POS_HORIZ_REL | ESTIMATOR_PRED_POS_HORIZ_ABS
    return flags
