"""The vehicle's envelope under a disturbance: what the rotors must do just to hold station
against the estimated unmodelled acceleration, and what that leaves for the plans.

The rotors make a thrust acceleration vector f (NED) of magnitude mu = thrust / hover * g
(the linear thrust model of the input transformation), tilted from the vertical by at most the
tilt limit. Holding station (a = 0, v = 0) against a disturbance d needs f = -g e_d - d: its
tilt and thrust are the air's demand; beyond the limits no plan can be flown. What is left:
the horizontal acceleration the tilt limit still allows on top of the hold, and the vertical
one between the thrust limits. Pure: values in, values out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from etmav.vehicle.flatness import STANDARD_GRAVITY_M_S2


@dataclass(frozen=True)
class Envelope:
    """The hold's demand and the margins it leaves (accelerations in m/s^2)."""

    tilt_deg: float  # the tilt the hold needs
    thrust_norm: float  # the normalised thrust the hold needs
    max_tilt_deg: float
    thrust_min: float
    thrust_max: float
    #: horizontal acceleration still available on top of the hold (tilt limit)
    horizontal_left_m_s2: float
    #: upward and downward acceleration still available (thrust limits)
    up_left_m_s2: float
    down_left_m_s2: float

    @property
    def exceeded(self) -> str:
        """The limit the hold alone breaks ('' if none), said in words."""
        if self.tilt_deg > self.max_tilt_deg:
            return (
                f"holding station needs {self.tilt_deg:.1f} deg of tilt, beyond the tilt limit "
                f"of {self.max_tilt_deg:g} deg"
            )
        if self.thrust_norm > self.thrust_max:
            return (
                f"holding station needs thrust {self.thrust_norm:.2f}, beyond the thrust limit "
                f"of {self.thrust_max:g}"
            )
        if self.thrust_norm < self.thrust_min:
            return (
                f"holding station needs thrust {self.thrust_norm:.2f}, below the least thrust "
                f"of {self.thrust_min:g}"
            )
        return ""


def hold_envelope(
    disturbance_ned_m_s2: tuple[float, float, float],
    hover_thrust: float,
    max_tilt_rad: float,
    thrust_min: float,
    thrust_max: float,
    thrust_gain_error: float = 0.0,
) -> Envelope:
    """The envelope left by holding station against ``disturbance_ned_m_s2``, the rotors
    making (1 + ``thrust_gain_error``) times the modelled thrust."""
    g = STANDARD_GRAVITY_M_S2
    gain = 1.0 + thrust_gain_error
    dn, de, dd = disturbance_ned_m_s2
    fn, fe, fd = -dn, -de, -g - dd  # the thrust acceleration vector the hold needs (NED)
    horiz = math.hypot(fn, fe)
    mu = math.sqrt(horiz * horiz + fd * fd)
    up = -fd  # its upward component
    tilt = math.degrees(math.atan2(horiz, up)) if mu > 0 else 0.0
    mu_max = thrust_max / hover_thrust * g * gain
    mu_min = thrust_min / hover_thrust * g * gain
    # at the tilt limit, with the vertical component kept, the horizontal reach is up tan(max)
    horizontal_left = max(0.0, up * math.tan(max_tilt_rad) - horiz) if up > 0 else 0.0
    up_left = max(0.0, math.sqrt(max(0.0, mu_max * mu_max - horiz * horiz)) - up)
    down_left = max(0.0, up - mu_min)
    return Envelope(
        tilt_deg=tilt,
        thrust_norm=hover_thrust * mu / (g * gain),
        max_tilt_deg=math.degrees(max_tilt_rad),
        thrust_min=thrust_min,
        thrust_max=thrust_max,
        horizontal_left_m_s2=horizontal_left,
        up_left_m_s2=up_left,
        down_left_m_s2=down_left,
    )
