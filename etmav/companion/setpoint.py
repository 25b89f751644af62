"""The setpoint composer: the plan's reference and the measured attitude into one body-rate and
thrust setpoint (SET_ATTITUDE_TARGET) within the limits, or a rejection saying why.

Leads: a setpoint is held for one period, so the rate feed-forward and the thrust magnitude are
taken at the middle of that hold, plus the rate loop's lag (``setpoint.rate_lead_s``) and the
rotors' lag (``thrust_lead_s``); the feedback compares the measured thrust axis with the plan at
the instant the attitude was measured. Drag: the plan's a* is kinematic, the rotors must also
beat c·v (``linear_drag_1_s``). The transformation (15) is
:class:`~etmav.vehicle.flatness.InputTransform`.
A non-finite or out-of-limit result is never sent. Pure: no I/O, no clock.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from etmav.control.plan_eval import Reference
from etmav.core.daemon_config import DaemonConfig
from etmav.mav import wire
from etmav.vehicle.flatness import InputTransform, RateSetpoint

#: SET_ATTITUDE_TARGET type_mask: ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE (body rates + thrust).
TYPE_MASK_RATES_THRUST = 128
#: Ignored under type_mask 128, but a valid quaternion (MAVSDK sends zeros).
IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
SET_ATTITUDE_TARGET = wire.spec("SET_ATTITUDE_TARGET")


@dataclass
class SetpointCounters:
    sent: int = 0
    rejected: int = 0
    rejected_in_row: int = 0
    last_rejection: str = ""


@dataclass(frozen=True)
class Composed:
    """A setpoint ready for the wire, and the reference it answers (for the trace)."""

    setpoint: RateSetpoint
    reference: tuple[Reference, ...]


@dataclass(frozen=True)
class Rejected:
    reason: str


class SetpointComposer:
    """One vehicle's composer; ``transform`` counts the clips it makes."""

    def __init__(self, cfg: DaemonConfig, hover_thrust: float) -> None:
        self.cfg = cfg
        self.period_s = 1.0 / cfg.setpoint_rate_hz
        self.transform = InputTransform(cfg.transform_config(hover_thrust))

    def compose(
        self,
        reference: Callable[[float], Sequence[Reference]],
        vehicle_t: float,
        attitude_t: float | None,
        rot_rows: tuple[tuple[float, ...], ...],
        yaw_ref_rad: float | None,
    ) -> Composed | Rejected:
        """The setpoint sent at vehicle time ``vehicle_t`` for ``reference(t)`` (per axis
        (p, v, a, jerk)), with the attitude ``rot_rows`` measured at ``attitude_t``."""
        cfg = self.cfg
        hold = 0.5 * self.period_s
        ref = reference(attitude_t if attitude_t is not None else vehicle_t)
        ref_r = reference(vehicle_t + hold + cfg.rate_lead_s)
        ref_t = reference(vehicle_t + hold + cfg.thrust_lead_s)
        c = cfg.linear_drag_1_s
        try:
            sp = self.transform(
                [r[2] + c * r[1] for r in ref],
                [r[3] + c * r[2] for r in ref_r],
                rot_rows,
                yaw_ref_rad,
                thrust_acc_ned_m_s2=[r[2] + c * r[1] for r in ref_t],
            )
        except ValueError as exc:
            return Rejected(f"transformation failed: {exc}")
        lim = cfg.limits
        rx, ry, rz = sp.rates_frd_rad_s
        ok = (
            sp.is_finite()
            and lim.thrust_norm_min <= sp.thrust_norm <= lim.thrust_norm_max
            and abs(rx) <= lim.max_roll_pitch_rate_rad_s
            and abs(ry) <= lim.max_roll_pitch_rate_rad_s
            and abs(rz) <= lim.max_yaw_rate_rad_s
        )
        if not ok:
            return Rejected(f"setpoint out of limits or not finite: {sp}")
        return Composed(sp, tuple(ref))


def wire_values(
    sp: RateSetpoint, time_boot_ms: int, target_system: int, target_component: int
) -> tuple[float | int, ...]:
    """SET_ATTITUDE_TARGET's fields in wire order (pymavlink 2.4.50's common dialect: no
    thrust_body), for :meth:`etmav.mav.link.Link.send_values`."""
    rx, ry, rz = sp.rates_frd_rad_s
    return (
        time_boot_ms & 0xFFFFFFFF,
        *IDENTITY_Q,
        rx,
        ry,
        rz,
        sp.thrust_norm,
        target_system,
        target_component,
        TYPE_MASK_RATES_THRUST,
    )
