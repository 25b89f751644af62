"""The setpoint composer: the plan's reference (and, for body rates, the measured attitude) into
one SET_ATTITUDE_TARGET within the limits, or a rejection saying why.

Two modes (``setpoint.mode``), what each costs:

- ``rates`` (type_mask 128, body rates + thrust; the default): the paper's input transformation
  (15) fed forward exactly, and the daemon closes the attitude loop itself (the measured thrust
  axis turned toward the planned one at ``attitude_gain_1_s``), independent of PX4's attitude
  tuning. The loop runs over the link: its feedback is one round trip old (compensated by the
  Smith predictor below, as far as the rate loop follows the rates sent), and a setpoint lost
  holds a rate for one more period.
- ``attitude`` (type_mask 7, attitude quaternion + thrust): PX4's attitude controller closes
  the loop onboard at its own rate, so the link's delay only shifts when a setpoint acts (the
  plan is taken one round trip ahead) and a setpoint lost holds an attitude. PX4 takes no roll
  or pitch rate feed-forward with an attitude target, so the attitude follows the plan one
  attitude-loop time constant late (1 / MC_ROLL_P: 0.15 s at PX4's 6.5); ``attitude_lead_s``
  takes the plan that far ahead, exact for a slowly turning plan only, and tuned to PX4's
  gains. No feedback on the measured attitude: its errors show only through the trigger.

Leads: a setpoint is held for one period, so the rate feed-forward and the thrust magnitude are
taken at the middle of that hold, plus the rate loop's lag (``setpoint.rate_lead_s``) and the
rotors' lag (``thrust_lead_s``); the feedback compares the measured thrust axis with the plan at
the instant the attitude was measured. Drag: the plan's a* is kinematic, the rotors must also
beat c·v (``linear_drag_1_s``). The transformation (15) is
:class:`~etmav.vehicle.flatness.InputTransform` (and :func:`~etmav.vehicle.flatness.
attitude_target` for the attitude mode).
A non-finite or out-of-limit result is never sent. Pure: no I/O, no clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

from etmav.companion.plan_delay import Commitment
from etmav.control.plan_eval import Reference
from etmav.core.daemon_config import DaemonConfig
from etmav.core.frames import IDENTITY, LocalFrame
from etmav.mav import wire
from etmav.vehicle.disturbance import NONE as NO_DISTURBANCE
from etmav.vehicle.disturbance import Disturbance
from etmav.vehicle.flatness import (
    STANDARD_GRAVITY_M_S2,
    InputTransform,
    RateSetpoint,
    attitude_target,
)

#: SET_ATTITUDE_TARGET type_mask: ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE (body rates + thrust).
TYPE_MASK_RATES_THRUST = 128
#: ... BODY_ROLL_RATE_IGNORE | BODY_PITCH_RATE_IGNORE | BODY_YAW_RATE_IGNORE (attitude + thrust).
TYPE_MASK_ATTITUDE_THRUST = 1 | 2 | 4
#: Ignored under type_mask 128, but a valid quaternion (MAVSDK sends zeros).
IDENTITY_Q = (1.0, 0.0, 0.0, 0.0)
SET_ATTITUDE_TARGET = wire.spec("SET_ATTITUDE_TARGET")
#: A round trip shorter than this is not compensated (a loopback's is a fraction of it).
MIN_DELAY_S = 0.005
#: Setpoints remembered for the prediction (1.3 s at 50 Hz: more than a round trip ever is).
RATE_HISTORY = 64


@dataclass
class SetpointCounters:
    sent: int = 0
    bytes: int = 0  # on the wire, MAVLink 2 framing (and signature) included
    rejected: int = 0
    rejected_in_row: int = 0
    last_rejection: str = ""

    def on_sent(self, nbytes: int) -> None:
        self.sent += 1
        self.bytes += nbytes
        self.rejected_in_row = 0

    def on_rejected(self, reason: str) -> None:
        self.rejected += 1
        self.rejected_in_row += 1
        self.last_rejection = reason


class Composed(NamedTuple):
    """A setpoint ready for the wire, the reference it answers (for the trace), and the vehicle
    time it acts at (sent at ``vehicle_t``, it reaches the vehicle one round trip later); a
    named tuple: made for every setpoint, it costs a tuple's making, not a dataclass's."""

    setpoint: RateSetpoint
    reference: tuple[Reference, ...]
    acts_t_s: float = math.nan


@dataclass(frozen=True)
class Rejected:
    reason: str


class SetpointComposer:
    """One vehicle's composer; ``transform`` counts the clips it makes.

    Link delay: a setpoint composed now acts one round trip D later than the attitude it is
    composed from was measured (the sample's trip down, the setpoint's trip up). With D measured
    (TIMESYNC), the measured attitude is carried forward by the body rates this composer has
    sent and that have not acted on the measurement yet (a Smith predictor on the rate loop),
    and the plan is taken at the time the setpoint acts; below ``MIN_DELAY_S`` nothing changes.
    """

    def __init__(
        self, cfg: DaemonConfig, hover_thrust: float, frame: LocalFrame = IDENTITY
    ) -> None:
        """``frame``: the autopilot's local frame in the scenario's, into which an attitude
        target is put (body rates and thrust are the body's in any frame)."""
        self.cfg = cfg
        self.frame = frame
        self.period_s = 1.0 / cfg.setpoint_rate_hz
        self.transform = InputTransform(cfg.transform_config(hover_thrust))
        self._sent: deque[tuple[float, tuple[float, float, float]]] = deque(maxlen=RATE_HISTORY)

    def commitment(self, delay_s: float) -> Commitment:
        """What the setpoints already sent commit the vehicle to (over a link whose round trip
        is ``delay_s``): the plan flown for the round trip, half a setpoint period and the
        largest lead; meanwhile a horizontal acceleration error decays at the attitude
        feedback's rate (``attitude_gain_1_s``; in the attitude mode the onboard loop's,
        1 / ``attitude_lead_s``), a vertical one stays (the thrust magnitude has no feedback)."""
        cfg = self.cfg
        d = delay_s if delay_s >= MIN_DELAY_S else 0.0
        if cfg.setpoint_mode == "attitude":
            lead = cfg.attitude_lead_s
            k = 1.0 / lead if lead > 0 else 0.0
        else:
            lead, k = cfg.rate_lead_s, cfg.attitude_gain_1_s
        return Commitment(d + 0.5 * self.period_s + max(lead, cfg.thrust_lead_s), (k, k, 0.0))

    def sent(self, vehicle_t: float, rates_frd_rad_s: tuple[float, float, float]) -> None:
        """A setpoint with these body rates went out at vehicle time ``vehicle_t``."""
        self._sent.append((vehicle_t, rates_frd_rad_s))

    def predicted(
        self, rot_rows: tuple[tuple[float, ...], ...], since: float, until: float
    ) -> tuple[tuple[float, ...], ...]:
        """``rot_rows`` turned by the rates sent from vehicle time ``since`` to ``until``, each
        held until the next (body-frame rates: R <- R exp(S(w) dt))."""
        rot = rot_rows
        sent = list(self._sent)
        for k, (t, w) in enumerate(sent):
            end = sent[k + 1][0] if k + 1 < len(sent) else until
            dt = min(end, until) - max(t, since)
            if dt > 0:
                rot = _turned(rot, w, dt)
        return rot

    def compose(
        self,
        reference: Callable[[float], Sequence[Reference]],
        vehicle_t: float,
        attitude_t: float | None,
        rot_rows: tuple[tuple[float, ...], ...],
        yaw_ref_rad: float | None,
        delay_s: float = 0.0,
        disturbance: Disturbance = NO_DISTURBANCE,
    ) -> Composed | Rejected:
        """The setpoint sent at vehicle time ``vehicle_t`` for ``reference(t)`` (per axis
        (p, v, a, jerk)), with the attitude ``rot_rows`` measured at ``attitude_t``, over a
        link whose round trip is ``delay_s``; ``disturbance``: the observer's estimate of what
        the model lacks, which the rotors are asked to make up for (:func:`compensated`)."""
        cfg = self.cfg
        d = delay_s if delay_s >= MIN_DELAY_S else 0.0
        try:
            if cfg.setpoint_mode == "attitude":
                ref, sp = self._attitude(
                    reference, vehicle_t + d, rot_rows, yaw_ref_rad, disturbance
                )
            else:
                ref, sp = self._rates(
                    reference, vehicle_t, d, attitude_t, rot_rows, yaw_ref_rad, disturbance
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
        return Composed(sp, tuple(ref), vehicle_t + d)

    def _rates(
        self,
        reference: Callable[[float], Sequence[Reference]],
        vehicle_t: float,
        d: float,
        attitude_t: float | None,
        rot_rows: tuple[tuple[float, ...], ...],
        yaw_ref_rad: float | None,
        dist: Disturbance,
    ) -> tuple[Sequence[Reference], RateSetpoint]:
        """Body rates: the feedback on the measured attitude carried forward over the delay."""
        cfg, hold = self.cfg, 0.5 * self.period_s
        if d > 0.0 and attitude_t is not None:
            rot_rows = self.predicted(rot_rows, attitude_t - d, vehicle_t)
            ref = reference(vehicle_t + d)
        else:
            ref = reference(attitude_t if attitude_t is not None else vehicle_t)
        ref_r = reference(vehicle_t + d + hold + cfg.rate_lead_s)
        ref_t = reference(vehicle_t + d + hold + cfg.thrust_lead_s)
        c = cfg.linear_drag_1_s
        acc, jerk = compensated(ref, c, dist)[0], compensated(ref_r, c, dist)[1]
        thrust_acc = compensated(ref_t, c, dist)[0]
        sp = self.transform(acc, jerk, rot_rows, yaw_ref_rad, thrust_acc_ned_m_s2=thrust_acc)
        return ref, sp

    def _attitude(
        self,
        reference: Callable[[float], Sequence[Reference]],
        acts_t: float,
        rot_rows: tuple[tuple[float, ...], ...],
        yaw_ref_rad: float | None,
        dist: Disturbance,
    ) -> tuple[Sequence[Reference], RateSetpoint]:
        """An attitude target: the plan's, ahead of the onboard loop's lag; the heading held
        (the one measured, before a heading is chosen)."""
        cfg, hold = self.cfg, 0.5 * self.period_s
        ref_a = reference(acts_t + hold + cfg.attitude_lead_s)
        ref_t = reference(acts_t + hold + cfg.thrust_lead_s)
        c = cfg.linear_drag_1_s
        yaw = yaw_ref_rad if yaw_ref_rad is not None else math.atan2(rot_rows[1][0], rot_rows[0][0])
        acc_a, jerk_a = compensated(ref_a, c, dist)
        sp = attitude_target(
            list(acc_a),
            list(jerk_a),
            yaw,
            list(compensated(ref_t, c, dist)[0]),
            self.transform.config,
            self.transform.clip_counts,
        )
        if sp.quat_wxyz is not None and not self.frame.is_identity:
            sp = sp._replace(quat_wxyz=self.frame.quat_in(sp.quat_wxyz))
        return reference(acts_t), sp


def compensated(
    ref: Sequence[Reference], c: float, dist: Disturbance
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The acceleration and jerk to hand the transformation (15) for the reference ``ref``
    (per axis (p, v, a, jerk)) so that the vehicle flies the reference's a* and j*: the rotors
    also beat the drag, nominal and estimated ((c + b) v, and its rate (c + b) a), and the
    estimated disturbance d, and make 1 / (1 + k) of the thrust the model asks for when they
    make (1 + k) times the modelled one. The transformation adds gravity itself (its thrust
    vector is ``acc - g``), so the scaling keeps gravity out of it:
    ``acc - g = s (a* - g + (c + b) v - d)`` with s = 1 / (1 + k). Of what this adds to the
    nominal drag's acceleration, the part above the noise floor is fed forward (:func:`shrunk`;
    the jerk's whole: it carries no d, only b a and k j)."""
    cd = c + dist.b
    s = 1.0 / (1.0 + dist.k)
    d = dist.d
    (_, v0, a0, j0), (_, v1, a1, j1), (_, v2, a2, j2) = ref
    g_part = (1.0 - s) * STANDARD_GRAVITY_M_S2
    acc = (
        s * (a0 + cd * v0 - d[0]),
        s * (a1 + cd * v1 - d[1]),
        s * (a2 + cd * v2 - d[2]) + g_part,
    )
    jerk = (s * (j0 + cd * a0), s * (j1 + cd * a1), s * (j2 + cd * a2))
    return shrunk(acc, (a0 + c * v0, a1 + c * v1, a2 + c * v2)), jerk


#: The observer's compensation is fed forward by e^2 / (e^2 + floor^2) of itself, per axis: by
#: half at the floor, nearly whole well above it, barely below it. An estimate from the IMU
#: carries the IMU's noise at every frequency the vehicle can follow (a low-pass keeps its
#: low-frequency part whole: its gain at zero is 1), and fed forward whole it is a random
#: acceleration of a few cm/s^2 that the plans, flown open loop, pay for in position: under
#: motion-capture noise (accelerometer 0.05 m/s^2 a sample) the docking ended 2-4 cm off, 0.5 cm
#: without the observer (measured, seed 1). A real disturbance is far above the floor (a 2 m/s
#: wind on PX4 SIH's airframe is 2 m/s^2, 20 % of mass 2 m/s^2).
COMPENSATION_FLOOR_M_S2 = 0.05


def shrunk(
    full: tuple[float, float, float],
    nominal: tuple[float, float, float],
    floor: float = COMPENSATION_FLOOR_M_S2,
) -> tuple[float, float, float]:
    """``nominal`` plus the part of the compensation ``full - nominal`` fed forward (see
    :data:`COMPENSATION_FLOOR_M_S2`); ``floor`` 0 feeds it whole."""
    out = []
    for f, n in zip(full, nominal, strict=True):
        e = f - n
        out.append(n + (e * e * e / (e * e + floor * floor) if e != 0.0 else 0.0))
    return (out[0], out[1], out[2])


def _turned(
    rot: tuple[tuple[float, ...], ...], w: tuple[float, float, float], dt: float
) -> tuple[tuple[float, ...], ...]:
    """R exp(S(w) dt) by Rodrigues' formula, in plain floats."""
    wx, wy, wz = w[0] * dt, w[1] * dt, w[2] * dt
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-24:
        return rot
    th = math.sqrt(th2)
    a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # E = I + a S + b S^2 with S = S(wx, wy, wz)
    e = (
        (1.0 - b * (wy * wy + wz * wz), -a * wz + b * wx * wy, a * wy + b * wx * wz),
        (a * wz + b * wx * wy, 1.0 - b * (wx * wx + wz * wz), -a * wx + b * wy * wz),
        (-a * wy + b * wx * wz, a * wx + b * wy * wz, 1.0 - b * (wx * wx + wy * wy)),
    )
    return tuple(tuple(sum(r[k] * e[k][j] for k in range(3)) for j in range(3)) for r in rot)


def wire_values(
    sp: RateSetpoint, time_boot_ms: int, target_system: int, target_component: int
) -> tuple[float | int, ...]:
    """SET_ATTITUDE_TARGET's fields in wire order (pymavlink 2.4.50's common dialect: no
    thrust_body), for :meth:`etmav.mav.link.Link.send_values`."""
    if sp.quat_wxyz is not None:  # an attitude target: PX4 ignores the rates (type_mask 7)
        q, rates, mask = sp.quat_wxyz, (0.0, 0.0, 0.0), TYPE_MASK_ATTITUDE_THRUST
    else:
        q, rates, mask = IDENTITY_Q, sp.rates_frd_rad_s, TYPE_MASK_RATES_THRUST
    return (
        time_boot_ms & 0xFFFFFFFF,
        *q,
        *rates,
        sp.thrust_norm,
        target_system,
        target_component,
        mask,
    )
