"""The world around a simulated vehicle: wind and sensor noise (frozen, validated values)."""

from __future__ import annotations

from dataclasses import dataclass

from sim.checks import check_finite, check_nonneg


@dataclass(frozen=True)
class Wind:
    """Mean wind (NED, m/s) plus seeded first-order (Gauss-Markov) gusts per axis."""

    mean_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_std_m_s: float = 0.0
    gust_time_constant_s: float = 2.0

    def __post_init__(self) -> None:
        if len(self.mean_ned_m_s) != 3:
            raise ValueError(f"Wind.mean_ned_m_s must have 3 components, got {self.mean_ned_m_s!r}")
        for i, v in enumerate(self.mean_ned_m_s):
            check_finite(f"Wind.mean_ned_m_s[{i}]", v)
        check_nonneg("Wind.gust_std_m_s", self.gust_std_m_s)
        check_finite("Wind.gust_time_constant_s", self.gust_time_constant_s)
        if not self.gust_time_constant_s > 0:
            raise ValueError(
                f"Wind.gust_time_constant_s must be > 0, got {self.gust_time_constant_s!r}"
            )


@dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of white Gaussian sensor noise."""

    accel_std_m_s2: float = 0.0
    gyro_std_rad_s: float = 0.0
    pos_std_m: float = 0.0
    vel_std_m_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("accel_std_m_s2", "gyro_std_rad_s", "pos_std_m", "vel_std_m_s"):
            check_nonneg(f"SensorNoise.{name}", getattr(self, name))
