"""The vehicle as the daemon sees it: the state estimate fed from the lean sample values, the
setpoint composer (both made once the hover thrust is known), the landed state and the heading
to hold. Pure: samples in with their local arrival time, no clock read."""

from __future__ import annotations

import numpy as np

from etmav.companion.setpoint import SetpointComposer
from etmav.core.daemon_config import DaemonConfig
from etmav.mav import wire
from etmav.vehicle.estimation import StateEstimator

#: MAV_LANDED_STATE_ON_GROUND
LANDED_ON_GROUND = 1


class VehicleTelemetry:
    def __init__(self, cfg: DaemonConfig, target_ned_m: tuple[float, float, float]) -> None:
        self.cfg = cfg
        self._target = target_ned_m
        self.hover_thrust: float | None = cfg.hover_thrust
        self.estimator: StateEstimator | None = None
        self.composer: SetpointComposer | None = None
        self.landed_state = 0
        self.yaw_ref_rad: float | None = None
        if self.hover_thrust is not None:
            self.set_hover_thrust(self.hover_thrust)

    def set_hover_thrust(self, hover_thrust: float) -> None:
        """The airframe's hover thrust (MPC_THR_HOVER): the estimator's and composer's scale."""
        self.hover_thrust = hover_thrust
        self.estimator = StateEstimator(
            self.cfg.estimator_config(hover_thrust), np.asarray(self._target, dtype=float)
        )
        self.composer = SetpointComposer(self.cfg, hover_thrust)

    @property
    def ready(self) -> bool:
        return self.estimator is not None and self.estimator.ready

    @property
    def on_ground(self) -> bool:
        return self.landed_state == LANDED_ON_GROUND

    def hold_heading(self) -> None:
        """Hold the heading the vehicle has now."""
        if self.estimator is not None:
            self.yaw_ref_rad = self.estimator.yaw_rad

    def on_sample(self, m: wire.Sample, now: float) -> bool:
        """Feed one sample (received at local ``now``); True if the estimator took it."""
        est = self.estimator
        if est is None:
            return False
        if isinstance(m, wire.LocalPositionNed):
            return est.on_position(m.time_boot_ms * 1e-3, now, (m.x, m.y, m.z), (m.vx, m.vy, m.vz))
        if isinstance(m, wire.AttitudeQuaternion):
            q, rates = (m.q1, m.q2, m.q3, m.q4), (m.rollspeed, m.pitchspeed, m.yawspeed)
            return est.on_attitude(m.time_boot_ms * 1e-3, now, q, rates)
        return est.on_imu(m.time_usec * 1e-6, now, (m.xacc, m.yacc, m.zacc))
