"""Where the simulated world is on the Earth: the global position of the NED origin, and the
flat-earth projection between the world's NED metres and WGS84 latitude, longitude and altitude.

A tangent-plane projection is good to centimetres over the few kilometres a simulated flight
covers (PX4's own ``map_projection`` is an azimuthal equidistant one; the two agree to millimetres
there).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

EARTH_RADIUS_M = 6371000.0  # PX4's CONSTANTS_RADIUS_OF_EARTH


@dataclass(frozen=True)
class GeoReference:
    """Latitude, longitude and AMSL altitude of the world NED origin (the ground at (0, 0))."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_amsl_m: float = 488.0

    def to_global(self, pos_ned_m: Sequence[float]) -> tuple[float, float, float]:
        """World NED (m) -> (lat deg, lon deg, alt AMSL m)."""
        lat0 = math.radians(self.lat_deg)
        lat = self.lat_deg + math.degrees(pos_ned_m[0] / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(pos_ned_m[1] / (EARTH_RADIUS_M * math.cos(lat0)))
        return lat, lon, self.alt_amsl_m - pos_ned_m[2]

    def to_ned(
        self, lat_deg: float, lon_deg: float, alt_amsl_m: float
    ) -> tuple[float, float, float]:
        """(lat deg, lon deg, alt AMSL m) -> world NED (m): the inverse of :meth:`to_global`."""
        lat0 = math.radians(self.lat_deg)
        north = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        east = math.radians(lon_deg - self.lon_deg) * EARTH_RADIUS_M * math.cos(lat0)
        return north, east, self.alt_amsl_m - alt_amsl_m

    def to_ned_e7(self, lat_e7: int, lon_e7: int, alt_amsl_m: float) -> tuple[float, float, float]:
        """The same for MAVLink's degrees * 1e7 integers."""
        return self.to_ned(lat_e7 * 1e-7, lon_e7 * 1e-7, alt_amsl_m)


@dataclass(frozen=True)
class Home:
    """The home position: world NED (m) and its AMSL altitude."""

    pos_ned_m: tuple[float, float, float]
    alt_amsl_m: float
