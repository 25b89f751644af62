"""The companion daemon's configuration: the ``controller``, ``vehicle``, ``setpoint``,
``limits``, ``estimation``, ``telemetry`` and ``session`` sections of a scenario file, read into
one frozen :class:`DaemonConfig`. Every rule is checked here, with its YAML path."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from etmav.control.controller import ControllerConfig
from etmav.core.config_reader import Reader
from etmav.core.controller_config import read_controller
from etmav.vehicle.estimation import ACC_SOURCES, EstimatorConfig
from etmav.vehicle.flatness import SetpointLimits, TransformConfig

#: PX4's offboard signal timeout COM_OF_LOSS_T (s) and the docs' minimum stream rate (Hz).
PX4_OFFBOARD_LOSS_S = 1.0
PX4_MIN_SETPOINT_RATE_HZ = 2.0
END_ACTIONS = ("hold", "land")
#: ``per_axis``: three independent event-triggered controllers (the paper); ``full``: the 9-state
#: vehicle, one trigger on |x - x*|_W over all nine components (and the first timer of the three),
#: so that every event re-plans the three axes together (three plan messages, one per axis).
VEHICLE_MODELS = ("per_axis", "full")
#: Telemetry the daemon asks for, at these rates by default (Hz).
DEFAULT_RATES_HZ = {
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "HIGHRES_IMU": 50.0,
    "EXTENDED_SYS_STATE": 5.0,
}


@dataclass(frozen=True)
class DaemonConfig:
    """Everything the daemon needs besides the vehicle's target and spawn."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    vehicle_model: str = "per_axis"
    max_jerk_m_s3: tuple[float, float, float] = (1.0, 1.0, 1.0)
    setpoint_rate_hz: float = 50.0
    hover_thrust: float | None = None  # None: read MPC_THR_HOVER from the autopilot
    attitude_gain_1_s: float = 8.0
    yaw_gain_1_s: float = 2.0
    rate_lead_s: float = 0.0
    thrust_lead_s: float = 0.0
    linear_drag_1_s: float = 0.0
    limits: SetpointLimits = field(default_factory=SetpointLimits)
    acc_source: str = "complementary"
    acc_filter_tau_s: float = 0.3
    thrust_time_constant_s: float = 0.0
    telemetry_rates_hz: tuple[tuple[str, float], ...] = tuple(DEFAULT_RATES_HZ.items())
    stale_after_s: float = 0.5
    heartbeat_timeout_s: float = 3.0
    connect_timeout_s: float = 30.0
    prestream_s: float = 1.0
    end_action: str = "hold"
    signal_action: str = "hold"
    takeoff_tolerance_m: float = 0.1
    takeoff_timeout_s: float = 30.0
    unused_streams_off: bool = True

    def __post_init__(self) -> None:
        if not self.setpoint_rate_hz >= PX4_MIN_SETPOINT_RATE_HZ:
            raise ValueError(
                f"setpoint_rate_hz must be >= {PX4_MIN_SETPOINT_RATE_HZ} (PX4's offboard keep-alive), "
                f"got {self.setpoint_rate_hz!r}"
            )
        if not self.prestream_s >= 1.0:
            raise ValueError(f"prestream_s must be >= 1 s (PX4's docs), got {self.prestream_s!r}")

    def transform_config(self, hover_thrust: float) -> TransformConfig:
        return TransformConfig(hover_thrust, self.attitude_gain_1_s, self.yaw_gain_1_s, self.limits)

    def estimator_config(self, hover_thrust: float) -> EstimatorConfig:
        return EstimatorConfig(
            acc_source=self.acc_source,
            acc_filter_tau_s=self.acc_filter_tau_s,
            hover_thrust=hover_thrust,
            linear_drag_1_s=self.linear_drag_1_s,
            stale_after_s=self.stale_after_s,
            thrust_time_constant_s=self.thrust_time_constant_s,
        )


def read_daemon_config(r: Reader) -> DaemonConfig:
    """The daemon's sections of a scenario file (``controller``, ``vehicle``, ``setpoint``,
    ``limits``, ``estimation``, ``telemetry``, ``session``); every rule checked with its path."""
    d = DaemonConfig()
    controller = read_controller(r.sub("controller", optional=True))
    veh = r.sub("vehicle", optional=True)
    model = veh.str("model", d.vehicle_model, choices=VEHICLE_MODELS)
    jerk = veh.vector("max_jerk_m_s3", 3, list(d.max_jerk_m_s3), gt=0)
    sp = r.sub("setpoint", optional=True)
    rate = sp.float("rate_hz", d.setpoint_rate_hz, ge=PX4_MIN_SETPOINT_RATE_HZ, le=500)
    hover_raw = sp.raw("hover_thrust", "autopilot")
    if hover_raw == "autopilot":
        hover: float | None = None
    else:
        hover = sp.float("hover_thrust", gt=0, lt=1)
    lim = r.sub("limits", optional=True)
    dl = d.limits
    tmin = lim.float("thrust_min", dl.thrust_norm_min, ge=0, lt=1)
    tmax = lim.float("thrust_max", dl.thrust_norm_max, gt=0, le=1)
    if not tmin < tmax:
        raise lim.error("thrust_min", f"must be < thrust_max = {tmax:g}, got {tmin:g}")
    limits = SetpointLimits(
        max_tilt_rad=math.radians(
            lim.float("max_tilt_deg", math.degrees(dl.max_tilt_rad), gt=0, lt=90)
        ),
        max_roll_pitch_rate_rad_s=math.radians(
            lim.float("max_roll_pitch_rate_deg_s", math.degrees(dl.max_roll_pitch_rate_rad_s), gt=0)
        ),
        max_yaw_rate_rad_s=math.radians(
            lim.float("max_yaw_rate_deg_s", math.degrees(dl.max_yaw_rate_rad_s), gt=0)
        ),
        thrust_norm_min=tmin,
        thrust_norm_max=tmax,
    )
    est = r.sub("estimation", optional=True)
    tel = r.sub("telemetry", optional=True)
    rates_r = tel.sub("rates_hz", optional=True)
    rates = dict(DEFAULT_RATES_HZ)
    for key in rates_r.keys():  # noqa: SIM118 - a Reader is not iterable
        if key not in rates:
            raise rates_r.error(key, f"unknown message; the daemon uses {', '.join(rates)}")
        rates[key] = rates_r.float(key, gt=0, le=1000)
    ses = r.sub("session", optional=True)
    cfg = DaemonConfig(
        controller=controller,
        vehicle_model=model,
        max_jerk_m_s3=(jerk[0], jerk[1], jerk[2]),
        setpoint_rate_hz=rate,
        hover_thrust=hover,
        attitude_gain_1_s=sp.float("attitude_gain_1_s", d.attitude_gain_1_s, ge=0),
        yaw_gain_1_s=sp.float("yaw_gain_1_s", d.yaw_gain_1_s, ge=0),
        rate_lead_s=sp.float("rate_lead_s", d.rate_lead_s, ge=0, le=0.5),
        thrust_lead_s=sp.float("thrust_lead_s", d.thrust_lead_s, ge=0, le=0.5),
        linear_drag_1_s=sp.float("linear_drag_1_s", d.linear_drag_1_s, ge=0),
        limits=limits,
        acc_source=est.str("acc_source", d.acc_source, choices=ACC_SOURCES),
        acc_filter_tau_s=est.float("acc_filter_tau_s", d.acc_filter_tau_s, gt=0),
        thrust_time_constant_s=est.float("thrust_time_constant_s", d.thrust_time_constant_s, ge=0),
        telemetry_rates_hz=tuple(rates.items()),
        stale_after_s=tel.float("stale_after_s", d.stale_after_s, gt=0, le=PX4_OFFBOARD_LOSS_S),
        heartbeat_timeout_s=ses.float("heartbeat_timeout_s", d.heartbeat_timeout_s, gt=0),
        connect_timeout_s=ses.float("connect_timeout_s", d.connect_timeout_s, gt=0),
        prestream_s=ses.float("prestream_s", d.prestream_s, ge=1.0),
        end_action=ses.str("end_action", d.end_action, choices=END_ACTIONS),
        signal_action=ses.str("signal_action", d.signal_action, choices=END_ACTIONS),
        takeoff_tolerance_m=ses.float("takeoff_tolerance_m", d.takeoff_tolerance_m, gt=0),
        takeoff_timeout_s=ses.float("takeoff_timeout_s", d.takeoff_timeout_s, gt=0),
        unused_streams_off=tel.bool("unused_streams_off", d.unused_streams_off),
    )
    return cfg
