"""A vehicle's local frame in a shared one: where an autopilot's local NED frame (its EKF's,
LOCAL_POSITION_NED's) lies in the scenario's frame: its origin there and its heading, the angle
about down from the scenario's north to the local frame's north (a motion-capture frame set up
by another vehicle's survey, a second EKF origin a few metres away). Pure: values in, values out.

    p_scenario = origin + Rz(yaw) p_local,   v_scenario = Rz(yaw) v_local,
    R_scenario = Rz(yaw) R_local             (a body-to-NED attitude: q_scenario = q_z ⊗ q_local)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class LocalFrame:
    """``origin_ned_m``: the local frame's origin in the scenario frame (m); ``yaw_deg``: its
    north's heading there (deg, positive from north toward east)."""

    origin_ned_m: Vec3 = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0

    def __post_init__(self) -> None:
        values = (*self.origin_ned_m, self.yaw_deg)
        if len(self.origin_ned_m) != 3 or not all(math.isfinite(float(x)) for x in values):
            raise ValueError(f"a local frame needs a finite 3-D origin and heading, got {self}")

    @property
    def is_identity(self) -> bool:
        return self.yaw_deg == 0.0 and self.origin_ned_m == (0.0, 0.0, 0.0)

    def _cs(self) -> tuple[float, float]:
        h = math.radians(self.yaw_deg)
        return math.cos(h), math.sin(h)

    def vector_out(self, v: Sequence[float]) -> Vec3:
        """A local NED vector (a velocity) in the scenario frame."""
        c, s = self._cs()
        return (c * v[0] - s * v[1], s * v[0] + c * v[1], float(v[2]))

    def vector_in(self, v: Sequence[float]) -> Vec3:
        """A scenario-frame vector in the local frame."""
        c, s = self._cs()
        return (c * v[0] + s * v[1], -s * v[0] + c * v[1], float(v[2]))

    def point_out(self, p: Sequence[float]) -> Vec3:
        """A local NED point in the scenario frame."""
        r, o = self.vector_out(p), self.origin_ned_m
        return (o[0] + r[0], o[1] + r[1], o[2] + r[2])

    def point_in(self, p: Sequence[float]) -> Vec3:
        """A scenario-frame point in the local frame."""
        o = self.origin_ned_m
        return self.vector_in((p[0] - o[0], p[1] - o[1], p[2] - o[2]))

    def quat_out(self, q: Sequence[float]) -> Quat:
        """A body-to-local-NED attitude (w, x, y, z) as body-to-scenario."""
        return _turned_about_down(math.radians(self.yaw_deg), q)

    def quat_in(self, q: Sequence[float]) -> Quat:
        """A body-to-scenario attitude as body-to-local-NED."""
        return _turned_about_down(-math.radians(self.yaw_deg), q)

    def as_json(self) -> dict[str, object]:
        return {"origin_ned_m": list(self.origin_ned_m), "yaw_deg": self.yaw_deg}


IDENTITY = LocalFrame()


def _turned_about_down(h: float, q: Sequence[float]) -> Quat:
    """q_z(h) ⊗ q, with q_z(h) = (cos h/2, 0, 0, sin h/2)."""
    cw, sz = math.cos(h / 2.0), math.sin(h / 2.0)
    w, x, y, z = (float(a) for a in q)
    return (cw * w - sz * z, cw * x - sz * y, cw * y + sz * x, cw * z + sz * w)
