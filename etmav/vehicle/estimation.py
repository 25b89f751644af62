"""State from telemetry: per axis x = (p, v, a) relative to the vehicle's target, NED.

Pure: samples come in with the vehicle's time stamps and the local receive time (both in
seconds); nothing here reads a clock. Position and velocity come from LOCAL_POSITION_NED, the
attitude from ATTITUDE_QUATERNION, the acceleration from a thrust model corrected by HIGHRES_IMU
(a complementary filter: the model has no lag and no noise, the IMU removes its bias slowly), so
that sensor noise alone does not fire the send-on-delta trigger.

Sample times stay on the vehicle's clock (time_boot_ms / time_usec): the controller runs on it
(:meth:`StateEstimator.vehicle_now`), so the autopilot's timers and the plans agree whatever the
companion's clock does. :class:`TimeAligner` maps vehicle time onto the local clock through the
least-latency offset of the samples; TIMESYNC round trips are measured too, as a cross-check
(the daemon raises an alarm when they disagree), not as the time base. Samples older than the
newest of their kind are rejected and counted (seconds older: the autopilot restarted); the
state is *stale* when the newest position arrived over ``stale_after_s`` ago (local time).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from etmav.core.errors import check_choice, check_number
from etmav.vehicle.clock_restart import ClockRestart
from etmav.vehicle.disturbance import NONE, Disturbance, DisturbanceObserver
from etmav.vehicle.flatness import STANDARD_GRAVITY_M_S2
from etmav.vehicle.kalman import AxisKalman, KalmanConfig
from etmav.vehicle.plausibility import PlausibilityCheck
from etmav.vehicle.thrust_history import ThrustHistory
from etmav.vehicle.time_aligner import TimeAligner

AXES = ("n", "e", "d")
ACC_SOURCES = ("imu", "thrust_model", "complementary")


@dataclass(frozen=True)
class EstimatorConfig:
    """How telemetry becomes the controller's state.

    ``acc_source``: ``imu`` (low-passed R f + g), ``thrust_model`` (R r mu_cmd + g - drag v) or
    ``complementary`` (the model plus the low-passed IMU residual). ``acc_filter_tau_s`` is the
    low-pass time constant. ``linear_drag_1_s`` is the airframe's drag per unit mass (PX4's SIH:
    1 N/(m/s) on 1 kg). ``thrust_time_constant_s`` models the rotors' first-order lag between
    the thrust command and the thrust (0: none). ``stale_after_s`` bounds the age of the newest
    position sample. ``disturbance_tau_s``: how fast the disturbance observer's d follows
    (:mod:`etmav.vehicle.disturbance`; with ``complementary`` only).
    """

    acc_source: str = "complementary"
    acc_filter_tau_s: float = 0.3
    hover_thrust: float = 0.5
    linear_drag_1_s: float = 0.0
    stale_after_s: float = 0.5
    extrapolate: bool = True
    thrust_time_constant_s: float = 0.0
    #: filter position and velocity (and fuse the acceleration) per axis; None: raw samples
    kalman: KalmanConfig | None = None
    disturbance_tau_s: float = 0.2

    def __post_init__(self) -> None:
        check_choice("acc_source", self.acc_source, ACC_SOURCES)
        check_number("acc_filter_tau_s", self.acc_filter_tau_s, gt=0)
        check_number("hover_thrust", self.hover_thrust, gt=0, lt=1)
        check_number("linear_drag_1_s", self.linear_drag_1_s, ge=0)
        check_number("thrust_time_constant_s", self.thrust_time_constant_s, ge=0)
        check_number("disturbance_tau_s", self.disturbance_tau_s, gt=0)
        check_number("stale_after_s", self.stale_after_s, gt=0)


@dataclass(frozen=True)
class StateSample:
    """The controller's view at vehicle time ``t_s``: ``x[i] = (p, v, a)`` of axis i (n, e, d)."""

    t_s: float
    x: np.ndarray  # shape (3 axes, 3): position error (m), velocity (m/s), acceleration (m/s^2)
    rot_ned_frd: np.ndarray
    pos_ned_m: np.ndarray
    vel_ned_m_s: np.ndarray
    acc_ned_m_s2: np.ndarray
    rot_t_s: float = math.nan  # vehicle time of the attitude sample behind rot_ned_frd


@dataclass
class EstimatorCounters:
    out_of_order: int = 0
    non_finite: int = 0
    clock_went_back: tuple[float, float] | None = None
    samples: dict[str, int] = field(
        default_factory=lambda: {"position": 0, "attitude": 0, "imu": 0}
    )


class StateEstimator:
    """Telemetry samples in, :class:`StateSample` out. Sample times are vehicle seconds; receive
    times (for staleness) local seconds."""

    def __init__(
        self, config: EstimatorConfig, target_ned_m: np.ndarray, aligner: TimeAligner | None = None
    ) -> None:
        self.config = config
        self.target_ned_m = np.asarray(target_ned_m, dtype=float).copy()
        self.aligner = aligner or TimeAligner()
        self.counters = EstimatorCounters()
        self._last_vehicle: dict[str, tuple[float, float]] = {}  # (vehicle, local rx)
        self.restart = ClockRestart()  # the autopilot's clock begun again (it restarted)
        # sample times on the vehicle's clock (the controller's time base) and local receive
        # times (for staleness)
        self._pos_t: float | None = None
        self._pos_rx: float | None = None
        self._att_rx: float | None = None
        self._newest_rx: float | None = None
        self._pos = [0.0, 0.0, 0.0]
        self._vel = [0.0, 0.0, 0.0]
        self._att_t: float | None = None
        self._rot: np.ndarray | None = None  # R as an array, made from _rot_t when first asked
        self._rot_t: tuple[tuple[float, ...], ...] = (
            (1.0, 0.0, 0.0),
            (0.0, 1.0, 0.0),
            (0.0, 0.0, 1.0),
        )
        self._imu_acc: list[float] | None = None  # low-passed R f + g
        self._residual = [0.0, 0.0, 0.0]  # low-passed (IMU - model), before we fly it
        self.observer = DisturbanceObserver(config.disturbance_tau_s, config.linear_drag_1_s)
        self._dist = NONE  # the observer's newest estimate
        # the disturbance is estimated only while the commands the thrust model is fed are the
        # ones the rotors follow (our setpoints in control) and the vehicle is in the air (on
        # the ground the IMU feels the ground's push; the acceleration is then the IMU's)
        self._in_control = False
        self._grounded = False
        self._imu_t: float | None = None
        self.thrust = ThrustHistory(config.thrust_time_constant_s, config.hover_thrust)
        self._newest_t: float | None = None
        self._kf: list[AxisKalman] | None = None
        self._kf_pending = False  # a position sample not yet in the filter
        self.plausibility = PlausibilityCheck()
        self._q: tuple[float, float, float, float] | None = None  # the newest attitude
        self._rate = 0.0  # |body rates| with it (rad/s)
        # state() is asked several times per sample (the setpoint, the trigger, the trace, the
        # flight state machine): the newest answer, keyed by the inputs' version and the time
        self._version = 0
        self._memo: tuple[tuple[int, float, bytes], StateSample] | None = None

    # -- inputs ---------------------------------------------------------------------------------
    def _admissible(self, kind: str, vehicle_s: float, local_rx_s: float, *values: float) -> bool:
        """Finite, in order, and on a believable clock (:mod:`etmav.vehicle.plausibility`)."""
        # a finite sum means every term is (NaN and inf propagate); only an overflow or a
        # non-finite value takes the exact test
        if not math.isfinite(vehicle_s + sum(values)) and not all(
            math.isfinite(v) for v in (vehicle_s, *values)
        ):
            self.counters.non_finite += 1
            return False
        last = self._last_vehicle.get(kind)
        if last is not None and vehicle_s <= last[0]:
            self.counters.out_of_order += 1
            self.restart.older(kind, last[0], vehicle_s)
            self.counters.clock_went_back = self.restart.went_back
            return False
        self.restart.in_order(kind)
        return last is None or self.plausibility.timing(vehicle_s - last[0], local_rx_s - last[1])

    def _commit(self, kind: str, vehicle_s: float, local_rx_s: float) -> float:
        self._last_vehicle[kind] = (vehicle_s, local_rx_s)
        self.counters.samples[kind] += 1
        self.aligner.observe_sample(vehicle_s, local_rx_s)
        if self._newest_t is None or vehicle_s > self._newest_t:
            self._newest_t = vehicle_s
            self._newest_rx = local_rx_s
        return vehicle_s

    def on_position(
        self,
        vehicle_s: float,
        local_rx_s: float,
        pos_ned_m: Sequence[float],
        vel_ned_m_s: Sequence[float],
    ) -> bool:
        self._version += 1
        if not self._admissible("position", vehicle_s, local_rx_s, *pos_ned_m, *vel_ned_m_s):
            return False
        if not self.plausibility.position(pos_ned_m, vel_ned_m_s, self._predicted(vehicle_s)):
            return False
        t = self._commit("position", vehicle_s, local_rx_s)
        self._pos_t = t
        self._pos_rx = local_rx_s
        self._pos = [float(v) for v in pos_ned_m]
        self._vel = [float(v) for v in vel_ned_m_s]
        self._kf_pending = self.config.kalman is not None  # filtered in state(), off the hot path
        return True

    def on_attitude(
        self,
        vehicle_s: float,
        local_rx_s: float,
        q_wxyz: Sequence[float],
        rates_frd_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
    ) -> bool:
        """An attitude (body FRD to NED) and the body rates measured with it."""
        self._version += 1
        if not self._admissible("attitude", vehicle_s, local_rx_s, *q_wxyz, *rates_frd_rad_s):
            return False
        w, x, y, z = float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3])
        n2 = w * w + x * x + y * y + z * z
        if not n2 > 0 or not math.isfinite(n2):
            self.counters.non_finite += 1
            return False
        wr, wp, wy = rates_frd_rad_s  # roll, pitch, yaw rates
        rate_now = math.sqrt(wr * wr + wp * wp + wy * wy)
        dt = 0.0 if self._att_t is None else vehicle_s - self._att_t
        if not self.plausibility.attitude((w, x, y, z), self._q, max(rate_now, self._rate), dt):
            return False
        self._q = (w, x, y, z)
        self._rate = rate_now
        t = self._commit("attitude", vehicle_s, local_rx_s)
        if abs(n2 - 1.0) > 1e-12:
            inv = 1.0 / math.sqrt(n2)
            w, x, y, z = w * inv, x * inv, y * inv, z * inv
        # quat_to_rot in plain floats (the hot path: numpy's per-call cost would dominate)
        rows = (
            (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
        )
        self._rot_t = rows
        self._rot = None  # the array is made when asked for, off the hot path
        self._att_t = t
        self._att_rx = local_rx_s
        return True

    def on_imu(
        self, vehicle_s: float, local_rx_s: float, specific_force_frd_m_s2: Sequence[float]
    ) -> bool:
        self._version += 1
        f = specific_force_frd_m_s2
        if not self._admissible("imu", vehicle_s, local_rx_s, *f):
            return False
        if not self.plausibility.specific_force(f):
            return False
        t = self._commit("imu", vehicle_s, local_rx_s)
        fx, fy, fz = (float(v) for v in specific_force_frd_m_s2)
        g = STANDARD_GRAVITY_M_S2
        acc = [r[0] * fx + r[1] * fy + r[2] * fz for r in self._rot_t]
        acc[2] += g
        dt = 0.0 if self._imu_t is None else max(0.0, t - self._imu_t)
        alpha = (
            1.0 - math.exp(-dt / self.config.acc_filter_tau_s) if self._imu_t is not None else 1.0
        )
        self._imu_t = t
        prev = self._imu_acc
        self._imu_acc = (
            acc if prev is None else [p + alpha * (a - p) for p, a in zip(prev, acc, strict=True)]
        )
        if self.thrust.newest is not None and not self._grounded:
            f = self._thrust_acc(t)
            c, v = self.config.linear_drag_1_s, self._model_vel(t)
            y = [acc[0] - f[0] + c * v[0], acc[1] - f[1] + c * v[1], acc[2] - f[2] + c * v[2]]
            y[2] -= STANDARD_GRAVITY_M_S2
            self._residual = [r + alpha * (e - r) for r, e in zip(self._residual, y, strict=True)]
            if self._observing:
                self.observer.update(t, y, v, f)
                self._dist = self.observer.estimate()
        return True

    def on_thrust_command(self, thrust_norm: float, t_s: float | None = None) -> None:
        """The normalised thrust sent at vehicle time ``t_s`` (default: the newest sample's time):
        the thrust model's input."""
        self._version += 1
        t = t_s if t_s is not None else (self._newest_t if self._newest_t is not None else 0.0)
        self.thrust.record(t, thrust_norm)

    def thrust_at(self, t: float) -> float:
        """The rotors' normalised thrust at vehicle time t (:class:`ThrustHistory`)."""
        return self.thrust.at(t)

    def on_timesync(self, local_sent_s: float, remote_s: float, local_rx_s: float) -> None:
        self.aligner.observe_timesync(local_sent_s, remote_s, local_rx_s)

    # -- outputs --------------------------------------------------------------------------------
    def _thrust_acc(self, t: float) -> list[float]:
        """f = R r mu at vehicle time t, with r = (0, 0, -1) and mu from the thrust then."""
        mu = self.thrust_at(t) / self.config.hover_thrust * STANDARD_GRAVITY_M_S2
        r = self._rot_t
        return [-r[0][2] * mu, -r[1][2] * mu, -r[2][2] * mu]

    def _model_acc(self, t: float) -> list[float]:
        """f + g - c v at vehicle time t, plus, while the observer runs, the unmodelled
        acceleration it found (not low-passed: a plan must start from the acceleration the
        vehicle has; one that started from a lagging estimate would carry the lag into the
        plan, and the vehicle, which flies the plan, with it: tried, the plans ran away in
        gusts). Before: nothing (the complementary filter adds the IMU's residual)."""
        f = self._thrust_acc(t)
        c = self.config.linear_drag_1_s
        v = self._model_vel(t)
        out = [f[0] - c * v[0], f[1] - c * v[1], f[2] + STANDARD_GRAVITY_M_S2 - c * v[2]]
        if self._observing:
            u = self._dist.acceleration(v, f)
            out = [o + x for o, x in zip(out, u, strict=True)]
        return out

    def _model_vel(self, t: float) -> list[float]:
        """The velocity the thrust model's drag and the observer's drag regressor take: the
        Kalman filter's (its newest update carried to t), else the sample's. Not the raw sample:
        its noise would be in both the residual (through c v) and the regressor, and such a
        regression is biased (errors in variables: b went to -0.2/s in still air under 1 cm/s
        of velocity noise, measured); a Kalman estimate is uncorrelated with its own error."""
        if self._kf is None:
            return self._vel
        return [kf.state_at(t)[1] for kf in self._kf]

    def set_control(self, in_control: bool, grounded: bool) -> None:
        """Whether the setpoints sent (the thrust model's input) are the ones the rotors follow,
        and whether the vehicle is on the ground. The disturbance estimate starts afresh when
        both begin to hold: before, the residual measures the autopilot's own thrust against
        commands it ignored."""
        before = self._observing
        self._in_control, self._grounded = in_control, grounded
        if self._observing and not before:
            self.observer.restart()
            self._dist = NONE

    @property
    def _observing(self) -> bool:
        return self.config.acc_source == "complementary" and self._in_control and not self._grounded

    @property
    def disturbance(self) -> Disturbance:
        """The disturbance observer's estimate (:mod:`etmav.vehicle.disturbance`): what the
        rotors must also make, fed forward by the setpoint composer. None (all zero) unless
        the acceleration is ``complementary`` (the only source that compares the IMU with the
        model), our setpoints in control and the vehicle in the air."""
        return self._dist if self._observing else NONE

    @property
    def disturbance_ned_m_s2(self) -> tuple[float, float, float]:
        """The observer's d (NED, m/s^2): the wind's force and whatever else is steady."""
        return self.disturbance.d

    def _acc(self, t: float | None = None) -> list[float]:
        src = self.config.acc_source
        if (
            src == "imu"
            or (src == "complementary" and self.thrust.newest is None)
            or (src == "complementary" and self._grounded)
        ):
            return list(self._imu_acc) if self._imu_acc is not None else [0.0, 0.0, 0.0]
        if t is None:
            t = self._newest_t if self._newest_t is not None else 0.0
        if src == "thrust_model":
            return self._model_acc(t)
        if self._observing:  # the observer explains the IMU: no low-pass lag
            return self._model_acc(t)
        return [m + r for m, r in zip(self._model_acc(t), self._residual, strict=True)]

    def acceleration_ned_m_s2(self, t_s: float | None = None) -> np.ndarray:
        return np.array(self._acc(t_s))

    @property
    def ready(self) -> bool:
        return self._pos_t is not None and self._att_t is not None

    @property
    def attitude_t_s(self) -> float | None:
        """Vehicle time of the newest attitude sample."""
        return self._att_t

    @property
    def newest_sample_t_s(self) -> float | None:
        return self._newest_t

    def position_age_s(self, now_local_s: float) -> float:
        return math.inf if self._pos_rx is None else now_local_s - self._pos_rx

    def telemetry_age_s(self, now_local_s: float) -> float:
        """Since the older of the newest position and the newest attitude (inf before both):
        what :meth:`is_stale` compares."""
        if self._pos_rx is None or self._att_rx is None:
            return math.inf
        return now_local_s - min(self._pos_rx, self._att_rx)

    def is_stale(self, now_local_s: float) -> bool:
        """True when the newest position or attitude sample is older than ``stale_after_s``."""
        limit = self.config.stale_after_s
        if self._pos_rx is None or self._att_rx is None:
            return True
        return now_local_s - self._pos_rx > limit or now_local_s - self._att_rx > limit

    def vehicle_now(self, now_local_s: float) -> float:
        """The vehicle's clock now, through the aligner's least-latency offset (never before the
        newest sample). The controller runs on this clock, so that a drifting or sped-up
        autopilot clock stretches nothing."""
        off = self.aligner.offset_s
        if self._newest_t is None or off is None:
            raise ValueError("no sample yet: the vehicle's clock is unknown")
        return max(self._newest_t, now_local_s - off)

    @property
    def rot_ned_frd(self) -> np.ndarray:
        """R as a read-only array (one per attitude sample, made on first use)."""
        if self._rot is None:
            self._rot = np.array(self._rot_t)
            self._rot.setflags(write=False)
        return self._rot

    @property
    def rot_rows(self) -> tuple[tuple[float, ...], ...]:
        """R as plain floats, row by row."""
        return self._rot_t

    @property
    def yaw_rad(self) -> float:
        rows = self._rot_t
        return math.atan2(rows[1][0], rows[0][0])

    def _predicted(self, t: float) -> tuple[list[float], list[float]] | None:
        """Where the newest position sample, its velocity and the acceleration put the vehicle
        at vehicle time t (None before the first)."""
        if self._pos_t is None:
            return None
        dt = t - self._pos_t
        acc = self._acc(self._pos_t)
        pos = [
            p + v * dt + 0.5 * a * dt * dt
            for p, v, a in zip(self._pos, self._vel, acc, strict=True)
        ]
        return pos, [v + a * dt for v, a in zip(self._vel, acc, strict=True)]

    def _filter(self) -> None:
        """The newest position sample into the Kalman filters (with the acceleration then)."""
        self._kf_pending = False
        cfg, t = self.config.kalman, self._pos_t
        assert cfg is not None and t is not None
        acc = self._acc(t)
        if self._kf is None:
            self._kf = [AxisKalman(cfg, (self._pos[i], self._vel[i], acc[i]), t) for i in range(3)]
            return
        for i, kf in enumerate(self._kf):
            kf.predict(t)
            kf.update(0, self._pos[i])
            kf.update(1, self._vel[i])
            kf.update(2, acc[i])

    def state(self, t_s: float | None = None) -> StateSample:
        """The state at vehicle time ``t_s`` (default: the newest sample's time).

        Position and velocity are carried from their sample time with the current acceleration
        (constant-acceleration extrapolation), so every telemetry sample gives a consistent x.
        """
        if self._pos_t is None:
            raise ValueError("no position sample yet")
        t = self._newest_t if t_s is None else t_s
        assert t is not None
        key = (self._version, t, self.target_ned_m.tobytes())
        if self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        st = self._state(t)
        self._memo = (key, st)
        return st

    def _state(self, t: float) -> StateSample:
        acc = self._acc(t)
        if self._kf_pending:
            self._filter()
        if self._kf is not None:
            pv = [kf.state_at(t) for kf in self._kf]
            pos, vel = [x[0] for x in pv], [x[1] for x in pv]
        else:
            assert self._pos_t is not None
            dt = t - self._pos_t if self.config.extrapolate else 0.0
            h = 0.5 * dt * dt
            pos = [p + v * dt + a * h for p, v, a in zip(self._pos, self._vel, acc, strict=True)]
            vel = [v + a * dt for v, a in zip(self._vel, acc, strict=True)]
        tgt = self.target_ned_m
        x = np.array([[pos[i] - float(tgt[i]), vel[i], acc[i]] for i in range(3)])
        arrays = (x, np.array(pos), np.array(vel), np.array(acc))
        for arr in arrays:  # one sample serves every caller (memoised): nobody may change it
            arr.setflags(write=False)
        return StateSample(
            t_s=t,
            x=x,
            rot_ned_frd=self.rot_ned_frd,  # replaced, never modified in place: no copy needed
            pos_ned_m=arrays[1],
            vel_ned_m_s=arrays[2],
            acc_ned_m_s2=arrays[3],
            rot_t_s=self._att_t if self._att_t is not None else math.nan,
        )
