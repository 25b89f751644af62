"""What the commander and navigator drive, and what they read of the vehicle (protocols, so that
tests can give them fakes; :class:`sim.vehicle.SimVehicle` and its state satisfy them)."""

from __future__ import annotations

from typing import Protocol

from sim.position_control import MotionLimits, TrajectorySetpoint
from sim.rotation import Quat, Vec3


class Actuator(Protocol):
    def command_motors_off(self) -> None: ...

    def command_rates(self, rates_frd_rad_s: Vec3, thrust_norm: float) -> None: ...

    def command_attitude(
        self, quat_wxyz: Quat, thrust_norm: float, yaw_rate_rad_s: float | None = None
    ) -> None: ...

    def command_trajectory(
        self, sp: TrajectorySetpoint, limits: MotionLimits | None = None
    ) -> None: ...


class StateView(Protocol):
    """The part of :class:`sim.vehicle.VehicleState` the commander and navigator read."""

    @property
    def pos_ned_m(self) -> Vec3: ...

    @property
    def quat_wxyz(self) -> Quat: ...

    @property
    def landed(self) -> bool: ...
