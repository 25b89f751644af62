"""What the navigator and the mission runner fly by (one value, shared)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sim.geo import GeoReference, Home
from sim.params import ParamStore


@dataclass(frozen=True)
class FlightContext:
    """The parameters, where on Earth the world is, home, and how to say something to the ground
    (``say(severity, text)``: a STATUSTEXT in PX4's words)."""

    params: ParamStore
    geo: GeoReference
    home: Home
    say: Callable[[int, str], None]
