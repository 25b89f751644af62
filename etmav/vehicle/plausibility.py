"""Plausibility of telemetry samples: what no real vehicle does is rejected before it reaches the
estimate, counted by kind, and the first of each kind becomes an alarm.

- ``beyond_bounds``: a position farther than ``max_position_m`` from home, a speed above
  ``max_speed_m_s``, a specific force above ``max_accel_m_s2``, a quaternion whose norm is off
  by more than ``max_quaternion_norm_error``;
- ``time_jump``: a sample whose time ran ahead of the local clock by more than
  ``max_time_jump_s`` since the last sample of its kind (a far-future ``time_boot_ms`` would
  otherwise end the scenario at once);
- ``position_jump``: a position farther than ``max_position_jump_m`` from where the last one,
  its velocity and the acceleration put the vehicle (a spoofed burst that would move the plan's
  start); a velocity off its prediction by more than ``max_velocity_jump_m_s``;
- ``attitude_jump``: an attitude rotated from the last one by more than the measured body rates
  explain, plus ``max_attitude_jump_rad``.

After a rejection the next sample is compared with the last accepted one, over the longer time:
a vehicle that really jumped (an estimator reset) keeps being rejected until the telemetry is
stale, which is a failsafe (HOLD), never a flight on a position the daemon does not believe.
Pure: values in, verdicts out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from etmav.core.errors import check_number

KINDS = ("beyond_bounds", "time_jump", "position_jump", "attitude_jump")


@dataclass(frozen=True)
class PlausibilityLimits:
    max_position_m: float = 10_000.0
    max_speed_m_s: float = 50.0
    max_accel_m_s2: float = 100.0
    max_quaternion_norm_error: float = 0.1
    max_time_jump_s: float = 1.0
    max_position_jump_m: float = 1.0
    max_velocity_jump_m_s: float = 3.0
    max_attitude_jump_rad: float = 0.5

    def __post_init__(self) -> None:
        for name in (
            "max_position_m",
            "max_speed_m_s",
            "max_accel_m_s2",
            "max_quaternion_norm_error",
            "max_time_jump_s",
            "max_position_jump_m",
            "max_velocity_jump_m_s",
            "max_attitude_jump_rad",
        ):
            check_number(name, getattr(self, name), gt=0)


@dataclass
class PlausibilityCheck:
    """The checks, with their counters and alarms (one per kind, the first occurrence)."""

    limits: PlausibilityLimits = field(default_factory=PlausibilityLimits)
    rejected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(KINDS, 0))
    alarms: list[tuple[str, str]] = field(default_factory=list)  # (kind, detail)

    def _reject(self, kind: str, detail: str) -> bool:
        self.rejected[kind] += 1
        if self.rejected[kind] == 1:
            self.alarms.append((kind, detail))
        return False

    def timing(self, dt_vehicle_s: float, dt_local_s: float) -> bool:
        """Whether a sample's time, ``dt_vehicle_s`` after the last of its kind that arrived
        ``dt_local_s`` before it, is believable."""
        ahead = dt_vehicle_s - dt_local_s
        if ahead > self.limits.max_time_jump_s:
            return self._reject("time_jump", f"the sample's clock ran {ahead:.3g} s ahead")
        return True

    def position(
        self,
        pos: Sequence[float],
        vel: Sequence[float],
        predicted: tuple[Sequence[float], Sequence[float]] | None,
    ) -> bool:
        """A position and velocity sample, against (predicted position, predicted velocity)."""
        lim = self.limits
        if math.hypot(*pos) > lim.max_position_m:
            return self._reject("beyond_bounds", f"position {list(pos)} m")
        if math.hypot(*vel) > lim.max_speed_m_s:
            return self._reject("beyond_bounds", f"velocity {list(vel)} m/s")
        if predicted is None:
            return True
        pp, pv = predicted
        jump = math.dist(pos, pp)
        if jump > lim.max_position_jump_m:
            return self._reject("position_jump", f"{jump:.3g} m from where the vehicle should be")
        vjump = math.dist(vel, pv)
        if vjump > lim.max_velocity_jump_m_s:
            return self._reject("position_jump", f"velocity {vjump:.3g} m/s off its prediction")
        return True

    def attitude(
        self,
        q: Sequence[float],
        last_q: Sequence[float] | None,
        rate_rad_s: float,
        dt_s: float,
    ) -> bool:
        """A quaternion (w, x, y, z), against the last one and the body rate's magnitude."""
        w, x, y, z = q
        n = math.hypot(w, x, y, z)
        if abs(n - 1.0) > self.limits.max_quaternion_norm_error:
            return self._reject("beyond_bounds", f"quaternion of norm {n:.3g}")
        if last_q is None:
            return True
        lw, lx, ly, lz = last_q
        dot = abs(w * lw + x * lx + y * ly + z * lz) / n
        angle = 2.0 * math.acos(min(1.0, dot))
        allowed = rate_rad_s * dt_s + self.limits.max_attitude_jump_rad
        if angle > allowed:
            return self._reject(
                "attitude_jump",
                f"turned {math.degrees(angle):.3g} deg, the rates allow "
                f"{math.degrees(allowed):.3g}",
            )
        return True

    def specific_force(self, f: Sequence[float]) -> bool:
        if math.hypot(*f) > self.limits.max_accel_m_s2:
            return self._reject("beyond_bounds", f"specific force {list(f)} m/s^2")
        return True
