"""The simulated multirotor's physical parameters (defaults: PX4's SIH quadrotor).

Geometry is PX4's quad-X (``ROTOR_QUAD_X`` / SIH), body frame FRD (x forward, y right, z down).
Rotor ``i`` (0-based; PX4 motor ``i + 1``) sits at ``arm_length_m`` from the centre on a diagonal:

====== ============ ===================== ====================================
index  PX4 motor    position (x, y) / d   spin seen from above -> yaw torque
====== ============ ===================== ====================================
0      1            (+1, +1) front right  counter-clockwise -> +k T (yaw right)
1      2            (-1, -1) rear left    counter-clockwise -> +k T
2      3            (+1, -1) front left   clockwise         -> -k T (yaw left)
3      4            (-1, +1) rear right   clockwise         -> -k T
====== ============ ===================== ====================================

with ``d = arm_length_m / sqrt(2)`` and ``k = yaw_torque_per_thrust_m``. A rotor's drag torque on
the body is opposite to its spin: a rotor spinning counter-clockwise seen from above (about -z)
pushes the body clockwise, i.e. positive yaw about FRD +z. The thrust of rotor i acts along body
-z, so its roll torque is ``-y_i T_i`` and its pitch torque ``+x_i T_i``.

``yaw_torque_per_thrust_m`` (0.0125 m) is the ratio rotor drag torque / rotor thrust: at full thrust
(5 N) a rotor gives 0.0625 N m, so the yaw authority is a quarter of the roll authority per rotor
pair, which is typical of small propellers (C_Q / C_T * D ~ 0.01..0.02 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields


@dataclass(frozen=True)
class Airframe:
    """A quad-X multirotor. Units SI; thrust per rotor is linear in the normalised command."""

    mass_kg: float = 1.0
    max_thrust_per_rotor_n: float = 5.0
    arm_length_m: float = 0.2
    inertia_kg_m2: tuple[float, float, float] = (0.025, 0.025, 0.03)
    motor_time_constant_s: float = 0.05
    linear_drag_n_s_m: float = 1.0
    angular_drag_n_m_s_rad: float = 0.025
    yaw_torque_per_thrust_m: float = 0.0125
    gravity_m_s2: float = 9.80665

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "inertia_kg_m2":
                if not isinstance(value, tuple) or len(value) != 3:
                    raise ValueError(
                        f"Airframe.inertia_kg_m2 must be a tuple of 3 floats (Ixx, Iyy, Izz), "
                        f"got {value!r}"
                    )
                for axis, v in zip("xyz", value, strict=False):
                    _check_positive(f"inertia_kg_m2[{axis}]", v)
            elif f.name in _MAY_BE_ZERO:
                _check_positive(f.name, value, allow_zero=True)
            else:
                _check_positive(f.name, value)

    @property
    def hover_thrust_norm(self) -> float:
        """The normalised collective thrust that hovers in still air: m g / (4 T_max)."""
        return self.mass_kg * self.gravity_m_s2 / (4.0 * self.max_thrust_per_rotor_n)

    @property
    def thrust_to_weight(self) -> float:
        """Maximum total thrust / weight; > 1 is needed to fly."""
        return 4.0 * self.max_thrust_per_rotor_n / (self.mass_kg * self.gravity_m_s2)

    @property
    def rotor_offset_m(self) -> float:
        """The x and y distance of every rotor from the centre: arm_length / sqrt(2)."""
        return self.arm_length_m / math.sqrt(2.0)


#: Drag may be switched off (a drag-free plant is what the companion's model predicts exactly).
_MAY_BE_ZERO = ("linear_drag_n_s_m", "angular_drag_n_m_s_rad")


def _check_positive(name: str, value: object, *, allow_zero: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"Airframe.{name} must be a number, got {value!r}")  # noqa: TRY004
    if allow_zero:
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"Airframe.{name} must be finite and >= 0, got {value!r}")
    elif not math.isfinite(value) or not value > 0:
        raise ValueError(f"Airframe.{name} must be finite and > 0, got {value!r}")
