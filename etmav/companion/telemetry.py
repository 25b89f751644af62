"""The vehicle as the daemon sees it: the telemetry it asks for, the state estimate fed from
the lean sample values, the setpoint composer (both made once the hover thrust is known), the
landed state and the heading to hold. Pure: samples in with their local arrival time, no clock
read."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from etmav.companion.setpoint import SetpointComposer
from etmav.companion.timebase import TimeBaseMonitor
from etmav.core.daemon_config import DaemonConfig
from etmav.core.frames import IDENTITY, LocalFrame
from etmav.mav import wire
from etmav.vehicle.estimation import StateEstimator

#: MAV_LANDED_STATE_ON_GROUND
LANDED_ON_GROUND = 1
#: Telemetry the daemon asks for (message id: name, rates from ``telemetry.rates_hz``).
TELEMETRY = {32: "LOCAL_POSITION_NED", 31: "ATTITUDE_QUATERNION", 105: "HIGHRES_IMU"}
TELEMETRY |= {245: "EXTENDED_SYS_STATE", 230: "ESTIMATOR_STATUS"}
#: Streams of PX4's onboard profile the daemon does not use: turned off to spare the link.
UNUSED_STREAMS = (30, 33, 331, 141, 74, 83, 24)  # ATTITUDE .. GPS_RAW_INT
#: Decoded by pymavlink besides the lean samples (HEARTBEAT, PARAM_VALUE, COMMAND_ACK,
#: TIMESYNC, AUTOPILOT_VERSION, ESTIMATOR_STATUS, EXTENDED_SYS_STATE, STATUSTEXT); everything else
#: is logged, not parsed.
WANTED_IDS = frozenset({0, 22, 77, 111, 148, 230, 245, 253})
#: The samples decoded lean (:mod:`etmav.mav.wire`), their message ids and names.
SAMPLES = (wire.LocalPositionNed, wire.AttitudeQuaternion, wire.HighresImu)
SAMPLE_IDS = dict(zip(SAMPLES, (32, 31, 105), strict=True))
SAMPLE_NAMES = {s: TELEMETRY[i] for s, i in SAMPLE_IDS.items()}


def stream_requests(
    cfg: DaemonConfig, msg_ids: tuple[int, ...] | None = None
) -> list[tuple[int, float]]:
    """(message id, rate in Hz) of each SET_MESSAGE_INTERVAL to send: the telemetry at
    ``telemetry.rates_hz`` (``msg_ids``: only these, asked again), and at the start the unused
    streams off (0 Hz) when ``unused_streams_off``."""
    rates = cfg.telemetry_rates
    ids = tuple(TELEMETRY) if msg_ids is None else msg_ids
    out = [(i, rates[TELEMETRY[i]]) for i in ids]
    if msg_ids is None and cfg.unused_streams_off:
        out += [(i, 0.0) for i in UNUSED_STREAMS]
    return out


#: The samples compared with a TIMESYNC round trip: those received during it and this long
#: before it (local s; about two 50 Hz periods).
EXCHANGE_MARGIN_S = 0.05


class VehicleTelemetry:
    def __init__(
        self,
        cfg: DaemonConfig,
        target_ned_m: tuple[float, float, float],
        frame: LocalFrame = IDENTITY,
    ) -> None:
        """``frame``: the autopilot's local frame in the scenario's (each sample is taken out
        of it; the attitude targets sent are put back into it)."""
        self.cfg = cfg
        self.frame = frame
        self._target = target_ned_m
        self.hover_thrust: float | None = cfg.hover_thrust
        self.estimator: StateEstimator | None = None
        self.composer: SetpointComposer | None = None
        self.landed_state = 0
        self.yaw_ref_rad: float | None = None
        self._alarms_seen = 0
        if self.hover_thrust is not None:
            self.set_hover_thrust(self.hover_thrust)

    def set_hover_thrust(self, hover_thrust: float) -> None:
        """The airframe's hover thrust (MPC_THR_HOVER): the estimator's and composer's scale."""
        self.hover_thrust = hover_thrust
        self.estimator = StateEstimator(
            self.cfg.estimator_config(hover_thrust), np.asarray(self._target, dtype=float)
        )
        self.composer = SetpointComposer(self.cfg, hover_thrust, self.frame)

    def take_hover_thrust(self, params: Mapping[str, float]) -> bool:
        """MPC_THR_HOVER from the autopilot's parameters, once it is there (and no hover thrust
        was configured): True when taken now."""
        if self.hover_thrust is not None or "MPC_THR_HOVER" not in params:
            return False
        self.set_hover_thrust(float(params["MPC_THR_HOVER"]))
        return True

    def new_alarms(self) -> list[tuple[str, str]]:
        """The estimator's plausibility alarms (kind, detail) since the last call: to log."""
        if self.estimator is None:
            return []
        alarms = self.estimator.plausibility.alarms
        new, self._alarms_seen = alarms[self._alarms_seen :], len(alarms)
        return new

    def on_timesync_reply(
        self, timebase: TimeBaseMonitor, ts1_ns: int, remote_s: float, now: float, vt: float
    ) -> None:
        """A reply to one of our TIMESYNC requests (sent at ``ts1_ns``, the autopilot's clock
        ``remote_s``) at local ``now``, vehicle time ``vt``: the time-base monitor compares it
        with the samples' offset, and a reply on the vehicle's boot clock feeds the aligner."""
        est = self.estimator
        if est is None:
            return
        # the samples' offset over the round trip (and a sample period before it): the offset
        # as it was during the exchange, not a window's ago
        window = max(0.0, now - ts1_ns * 1e-9) + EXCHANGE_MARGIN_S
        recent = est.aligner.recent_offset_s(now, window)
        offset = recent if recent is not None else est.aligner.offset_s
        same = timebase.on_reply(ts1_ns, remote_s, now, offset, vt)
        if same is not None:
            est.on_timesync(same[0], same[1], now)

    def vehicle_now(self, now: float) -> float:
        """The vehicle's clock at local ``now`` (the controller's time base; local ``now``
        itself before the first sample)."""
        est = self.estimator
        if est is None or est.newest_sample_t_s is None:
            return now
        return est.vehicle_now(now)

    @property
    def ready(self) -> bool:
        return self.estimator is not None and self.estimator.ready

    @property
    def on_ground(self) -> bool:
        return self.landed_state == LANDED_ON_GROUND

    def hold_heading(self) -> None:
        """Hold the heading the vehicle has now."""
        if self.estimator is not None:
            self.yaw_ref_rad = self.estimator.yaw_rad

    def on_sample(self, m: wire.Sample, now: float) -> bool:
        """Feed one sample (received at local ``now``); True if the estimator took it."""
        est = self.estimator
        if est is None:
            return False
        f = self.frame
        if isinstance(m, wire.LocalPositionNed):
            p, v = (m.x, m.y, m.z), (m.vx, m.vy, m.vz)
            if not f.is_identity:
                p, v = f.point_out(p), f.vector_out(v)
            return est.on_position(m.time_boot_ms * 1e-3, now, p, v)
        if isinstance(m, wire.AttitudeQuaternion):
            q, rates = (m.q1, m.q2, m.q3, m.q4), (m.rollspeed, m.pitchspeed, m.yawspeed)
            if not f.is_identity:
                q = f.quat_out(q)  # body rates: the body's, in any frame
            return est.on_attitude(m.time_boot_ms * 1e-3, now, q, rates)
        return est.on_imu(m.time_usec * 1e-6, now, (m.xacc, m.yacc, m.zacc))
