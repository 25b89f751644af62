"""The companion daemon's configuration: the ``controller``, ``vehicle``, ``setpoint``,
``limits``, ``estimation``, ``telemetry`` and ``session`` sections of a scenario file, read into
one frozen :class:`DaemonConfig`. Each rule is checked once, by the dataclass that owns the value
(this one, or the estimator's, transformation's and limits' configs it builds); the reader maps
a broken rule onto its YAML path."""

from __future__ import annotations

import math
from dataclasses import InitVar, dataclass, field

from etmav.control.controller import ControllerConfig, dual_mode_triple_integrator
from etmav.core.config_reader import Reader
from etmav.core.controller_config import controller_paths, read_controller
from etmav.core.errors import AssumptionError, ParameterError, check_choice, check_number
from etmav.vehicle.estimation import EstimatorConfig
from etmav.vehicle.flatness import SetpointLimits, TransformConfig
from etmav.vehicle.kalman import KalmanConfig

#: PX4's offboard signal timeout COM_OF_LOSS_T (s) and the docs' minimum stream rate (Hz).
PX4_OFFBOARD_LOSS_S = 1.0
PX4_MIN_SETPOINT_RATE_HZ = 2.0
END_ACTIONS = ("hold", "land")
#: PX4's own command sender (mavlink_command_sender.h: TIMEOUT_US 0.5 s, RETRIES 3) and MAVSDK's:
#: 4 tries in all, 0.5 s apart.
PX4_COMMAND_TRIES = 4
#: ``per_axis``: three independent event-triggered controllers (the paper); ``full``: the 9-state
#: vehicle, one trigger on |x - x*|_W over all nine components (and the first timer of the three),
#: so that every event re-plans the three axes together (three plan messages, one per axis).
VEHICLE_MODELS = ("per_axis", "full")
#: SET_ATTITUDE_TARGET's content: ``rates`` (body rates + thrust: the daemon closes the attitude
#: loop over the link) or ``attitude`` (quaternion + thrust: PX4 closes it onboard); see
#: :mod:`etmav.companion.setpoint` for what each costs.
SETPOINT_MODES = ("rates", "attitude")
#: The acceleration a sample's state carries into the trigger and the plans
#: (``estimation.plan_acceleration``): ``commanded``, the reference's own (what the setpoints ask
#: the rotors for; p and v are measured), or ``modelled``, the thrust model's from the measured
#: attitude and thrust (see :mod:`etmav.companion.executor`).
PLAN_ACCELERATIONS = ("commanded", "modelled")
#: Where the autopilot's position estimate must come from (``estimation.position_source``): the
#: preflight reads EKF2's aiding parameters for it (any: it reads none and checks the accuracy).
POSITION_SOURCES = ("any", "vision", "gps")
#: Telemetry the daemon asks for, at these rates by default (Hz).
DEFAULT_RATES_HZ = {
    "LOCAL_POSITION_NED": 50.0,
    "ATTITUDE_QUATERNION": 50.0,
    "HIGHRES_IMU": 50.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ESTIMATOR_STATUS": 5.0,
}


#: Upper bounds of the session's and the failsafes' durations (s): a failsafe's window or a
#: heartbeat time-out of a minute is already no failsafe; a wait of ten minutes for an autopilot,
#: a take-off or a reconnection is the longest any flight asks for.
MAX_WINDOW_S = 60.0
MAX_WAIT_S = 600.0


@dataclass(frozen=True)
class FailsafeConfig:
    """When the daemon ends a flight for its quality (the ``failsafes`` section), and how.

    ``action``: what to command (hold | land). ``tilt_margin_deg``: tilt beyond
    ``limits.max_tilt_deg`` plus this. ``divergence_m`` / ``divergence_s``: the position farther
    than this from the plan for longer than that. ``max_latency_s``: the measured one-way delay
    of the link (half the TIMESYNC round trip, or the telemetry's queueing) beyond this.
    ``floor_m``: the least height above the take-off point (armed once the vehicle is above
    it). ``max_descent_m_s`` / ``max_ascent_m_s``: the vertical speed's bounds.
    ``oscillation_growth``: swings of one axis' velocity that each grow by this factor, four in
    a row, the last faster than ``oscillation_min_m_s``. ``envelope_s``: the air asks for more
    tilt or thrust than the limits allow, just to hold station, for this long.
    """

    action: str = "hold"
    tilt_margin_deg: float = 15.0
    divergence_m: float = 0.5
    divergence_s: float = 0.5
    max_latency_s: float = 0.15
    floor_m: float = 1.0
    max_descent_m_s: float = 3.0
    max_ascent_m_s: float = 4.0
    oscillation_growth: float = 1.25
    oscillation_min_m_s: float = 0.5
    envelope_s: float = 0.3

    def __post_init__(self) -> None:
        check_choice("action", self.action, END_ACTIONS)
        check_number("tilt_margin_deg", self.tilt_margin_deg, ge=0, le=60, unit="deg")
        check_number("divergence_m", self.divergence_m, gt=0, unit="m")
        check_number("divergence_s", self.divergence_s, ge=0, le=MAX_WINDOW_S, unit="s")
        check_number("max_latency_s", self.max_latency_s, gt=0, le=PX4_OFFBOARD_LOSS_S, unit="s")
        check_number("floor_m", self.floor_m, ge=0, unit="m")
        check_number("max_descent_m_s", self.max_descent_m_s, gt=0, unit="m/s")
        check_number("max_ascent_m_s", self.max_ascent_m_s, gt=0, unit="m/s")
        check_number("oscillation_growth", self.oscillation_growth, gt=1)
        check_number("oscillation_min_m_s", self.oscillation_min_m_s, gt=0, unit="m/s")
        check_number("envelope_s", self.envelope_s, ge=0, le=MAX_WINDOW_S, unit="s")


FAILSAFE_KEYS = (
    "action",
    "tilt_margin_deg",
    "divergence_m",
    "divergence_s",
    "max_latency_s",
    "floor_m",
    "max_descent_m_s",
    "max_ascent_m_s",
    "oscillation_growth",
    "oscillation_min_m_s",
    "envelope_s",
)


@dataclass(frozen=True)
class SigningConfig:
    """MAVLink 2 signing on the autopilot link (``session.signing``): the key file (64 hex
    digits, mode 0600: ``etmav keygen``; a relative path is from the working directory) and
    this end's link id."""

    key_file: str
    link_id: int = 1

    def __post_init__(self) -> None:
        if not self.key_file:
            raise ParameterError("key_file", "must name a file")
        if not (isinstance(self.link_id, int) and 0 <= self.link_id <= 255):
            raise ParameterError("link_id", f"must be in 0..255, got {self.link_id!r}")


@dataclass(frozen=True)
class DaemonConfig:
    """Everything the daemon needs besides the vehicle's target and spawn."""

    controller: ControllerConfig = field(default_factory=ControllerConfig)
    vehicle_model: str = "per_axis"
    max_jerk_m_s3: tuple[float, float, float] = (1.0, 1.0, 1.0)
    setpoint_rate_hz: float = 50.0
    setpoint_mode: str = "rates"
    hover_thrust: float | None = None  # None: read MPC_THR_HOVER from the autopilot
    attitude_gain_1_s: float = 8.0
    yaw_gain_1_s: float = 2.0
    rate_lead_s: float = 0.0
    thrust_lead_s: float = 0.0
    #: attitude mode: the attitude taken this far ahead (the onboard attitude loop's lag)
    attitude_lead_s: float = 0.0
    linear_drag_1_s: float = 0.0
    limits: SetpointLimits = field(default_factory=SetpointLimits)
    acc_source: str = "complementary"
    plan_acceleration: str = "commanded"
    position_source: str = "any"
    acc_filter_tau_s: float = 0.3
    #: how fast the disturbance observer's d follows (s): etmav.vehicle.disturbance
    disturbance_tau_s: float = 0.2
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
    failsafes: FailsafeConfig = field(default_factory=FailsafeConfig)
    #: how long an autopilot that went quiet is waited for before it is a failsafe (0: never)
    reconnect_window_s: float = 10.0
    #: the position/velocity filter (``estimation.filter: kalman``); None: raw samples
    kalman: KalmanConfig | None = field(default_factory=KalmanConfig)
    #: MAVLink 2 signing on the autopilot link; None: unsigned
    signing: SigningConfig | None = None
    #: a report the planner has not answered for this long (vehicle s) makes the executor hold
    #: the target with its own LQR law once the current plan ends (a planner elsewhere)
    planner_timeout_s: float = 0.5
    #: tries of a command (0.5 s apart, PX4's timing) before it times out: a lossy link needs
    #: more than PX4's 4 (at 40 % loss each way a try is answered with p = 0.36)
    command_tries: int = PX4_COMMAND_TRIES

    #: the paper's conditions checked at once (else by :meth:`check_plant`, later: they build
    #: the LQR gains, the one slow rule, so that a config reader can tell every other error first)
    check_plant_now: InitVar[bool] = True

    def __post_init__(self, check_plant_now: bool) -> None:
        check_choice("vehicle_model", self.vehicle_model, VEHICLE_MODELS)
        check_choice("setpoint_mode", self.setpoint_mode, SETPOINT_MODES)
        check_choice("plan_acceleration", self.plan_acceleration, PLAN_ACCELERATIONS)
        check_choice("position_source", self.position_source, POSITION_SOURCES)
        for axis, jerk in enumerate(self.max_jerk_m_s3):
            check_number(f"max_jerk_m_s3[{axis}]", jerk, gt=0)
        check_number("setpoint_rate_hz", self.setpoint_rate_hz, ge=PX4_MIN_SETPOINT_RATE_HZ, le=500)
        for name in ("rate_lead_s", "thrust_lead_s", "attitude_lead_s"):
            check_number(name, getattr(self, name), ge=0, le=0.5)
        # the estimator's and the transformation's own rules, with any hover thrust
        hover = 0.5 if self.hover_thrust is None else self.hover_thrust
        self.estimator_config(hover)
        self.transform_config(hover)
        for name, hz in self.telemetry_rates_hz:
            check_choice("telemetry_rates_hz", name, tuple(DEFAULT_RATES_HZ))
            check_number("telemetry_rates_hz", hz, gt=0, le=1000, unit="Hz")
        # PX4 gives up on the offboard signal after COM_OF_LOSS_T: the daemon must stop first
        check_number("stale_after_s", self.stale_after_s, le=PX4_OFFBOARD_LOSS_S, unit="s")
        hb = self.heartbeat_timeout_s
        check_number("heartbeat_timeout_s", hb, gt=0, le=MAX_WINDOW_S, unit="s")
        check_number("takeoff_tolerance_m", self.takeoff_tolerance_m, gt=0)
        for name in ("connect_timeout_s", "takeoff_timeout_s"):
            check_number(name, getattr(self, name), gt=0, le=MAX_WAIT_S, unit="s")
        check_number("reconnect_window_s", self.reconnect_window_s, ge=0, le=MAX_WAIT_S, unit="s")
        check_number("planner_timeout_s", self.planner_timeout_s, gt=0, le=10, unit="s")
        check_number("prestream_s", self.prestream_s, ge=1.0, le=MAX_WINDOW_S, unit="s")  # PX4: 1 s
        if not (isinstance(self.command_tries, int) and 1 <= self.command_tries <= 100):
            raise ParameterError("command_tries", f"must be in 1..100, got {self.command_tries!r}")
        check_choice("end_action", self.end_action, END_ACTIONS)
        check_choice("signal_action", self.signal_action, END_ACTIONS)
        if check_plant_now:
            self.check_plant()

    def check_plant(self) -> None:
        """The paper's conditions with each axis' max jerk (the LQR gains are built for it)."""
        for axis, jerk in enumerate(self.max_jerk_m_s3):
            try:
                dual_mode_triple_integrator(self.controller, jerk)
            except AssumptionError as exc:
                if exc.param != "max_jerk":
                    raise
                raise ParameterError(f"max_jerk_m_s3[{axis}]", str(exc)) from None

    def transform_config(self, hover_thrust: float) -> TransformConfig:
        return TransformConfig(hover_thrust, self.attitude_gain_1_s, self.yaw_gain_1_s, self.limits)

    @property
    def telemetry_rates(self) -> dict[str, float]:
        """Every stream's rate (Hz): the configured ones, the defaults for the others."""
        return DEFAULT_RATES_HZ | dict(self.telemetry_rates_hz)

    def estimator_config(self, hover_thrust: float) -> EstimatorConfig:
        return EstimatorConfig(
            acc_source=self.acc_source,
            acc_filter_tau_s=self.acc_filter_tau_s,
            hover_thrust=hover_thrust,
            linear_drag_1_s=self.linear_drag_1_s,
            stale_after_s=self.stale_after_s,
            thrust_time_constant_s=self.thrust_time_constant_s,
            kalman=self.kalman,
            disturbance_tau_s=self.disturbance_tau_s,
        )


def read_daemon_config(r: Reader, *, check_plant: bool = True) -> DaemonConfig:
    """The daemon's sections of a scenario file (``controller``, ``vehicle``, ``setpoint``,
    ``limits``, ``estimation``, ``telemetry``, ``session``); the rules are the dataclasses'.
    ``check_plant`` False: all but the paper's conditions (:func:`check_daemon_plant`)."""
    d = DaemonConfig()
    ctl = r.sub("controller", optional=True)
    controller = read_controller(ctl)
    veh, sp, lim = (r.sub(k, optional=True) for k in ("vehicle", "setpoint", "limits"))
    est, tel, ses = (r.sub(k, optional=True) for k in ("estimation", "telemetry", "session"))
    limits = _read_limits(lim, d.limits)
    kalman = _read_kalman(est)
    signing = _read_signing(ses)
    failsafes = _read_failsafes(r.sub("failsafes", optional=True), d.failsafes)
    hover_raw = sp.raw("hover_thrust", "autopilot")
    rates = _read_rates(tel.sub("rates_hz", optional=True))
    paths = {
        **controller_paths(ctl),
        "vehicle_model": (veh, "model"),
        "max_jerk_m_s3": (veh, "max_jerk_m_s3"),
        **{f: (sp, f) for f in _SETPOINT_KEYS},
        "setpoint_rate_hz": (sp, "rate_hz"),
        "setpoint_mode": (sp, "mode"),
        **{f: (est, f) for f in _ESTIMATION_KEYS},
        "stale_after_s": (tel, "stale_after_s"),
        **{f: (ses, f) for f in (*_SESSION_KEYS, "command_tries")},
    }
    with r.rules(paths):
        jerk = veh.vector("max_jerk_m_s3", 3, d.max_jerk_m_s3)
        return DaemonConfig(
            check_plant_now=check_plant,
            controller=controller,
            vehicle_model=veh.str("model", d.vehicle_model),
            max_jerk_m_s3=(jerk[0], jerk[1], jerk[2]),
            setpoint_rate_hz=sp.float("rate_hz", d.setpoint_rate_hz),
            setpoint_mode=sp.str("mode", d.setpoint_mode),
            hover_thrust=None if hover_raw == "autopilot" else sp.float("hover_thrust"),
            limits=limits,
            failsafes=failsafes,
            kalman=kalman,
            signing=signing,
            telemetry_rates_hz=tuple(rates.items()),
            stale_after_s=tel.float("stale_after_s", d.stale_after_s),
            unused_streams_off=tel.bool("unused_streams_off", d.unused_streams_off),
            end_action=ses.str("end_action", d.end_action),
            signal_action=ses.str("signal_action", d.signal_action),
            command_tries=ses.int("command_tries", d.command_tries),
            acc_source=est.str("acc_source", d.acc_source),
            plan_acceleration=est.str("plan_acceleration", d.plan_acceleration),
            position_source=est.str("position_source", d.position_source),
            **{f: sp.float(f, getattr(d, f)) for f in _SETPOINT_KEYS if f != "hover_thrust"},
            **{f: est.float(f, getattr(d, f)) for f in _ESTIMATION_KEYS if f not in _CHOICES},
            **{f: ses.float(f, getattr(d, f)) for f in _SESSION_KEYS if not f.endswith("action")},
        )


def check_daemon_plant(r: Reader, cfg: DaemonConfig) -> None:
    """:meth:`DaemonConfig.check_plant` of the config read from ``r``, its errors named by their
    keys there (``vehicle.max_jerk_m_s3[0]``, ``controller.delta``)."""
    ctl, veh = r.sub("controller", optional=True), r.sub("vehicle", optional=True)
    with r.rules({**controller_paths(ctl), "max_jerk_m_s3": (veh, "max_jerk_m_s3")}):
        cfg.check_plant()


_ESTIMATION_KEYS = (
    "acc_source",
    "plan_acceleration",
    "position_source",
    "acc_filter_tau_s",
    "thrust_time_constant_s",
    "disturbance_tau_s",
)
_CHOICES = ("acc_source", "plan_acceleration", "position_source")


def _read_signing(ses: Reader) -> SigningConfig | None:
    if not ses.has("signing"):
        return None
    sg = ses.sub("signing")
    with sg.rules({"key_file": (sg, "key_file"), "link_id": (sg, "link_id")}):
        return SigningConfig(sg.str("key_file"), sg.int("link_id", 1))


def _read_failsafes(fs: Reader, df: FailsafeConfig) -> FailsafeConfig:
    with fs.rules({k: (fs, k) for k in FAILSAFE_KEYS}):
        return FailsafeConfig(
            action=fs.str("action", df.action),
            **{k: fs.float(k, getattr(df, k)) for k in FAILSAFE_KEYS if k != "action"},
        )


def _read_rates(rates_r: Reader) -> dict[str, float]:
    """``telemetry.rates_hz``: the daemon's streams, each a rate in (0, 1000] Hz."""
    rates = dict(DEFAULT_RATES_HZ)
    for key in rates_r.keys():  # noqa: SIM118 - a Reader is not iterable
        if key not in rates:
            raise rates_r.error(key, f"unknown message; the daemon uses {', '.join(rates)}")
        with rates_r.rules({"telemetry_rates_hz": (rates_r, key)}):
            check_number("telemetry_rates_hz", rates_r.float(key), gt=0, le=1000, unit="Hz")
        rates[key] = rates_r.float(key)
    return rates


_SETPOINT_KEYS = (
    "hover_thrust",
    "attitude_gain_1_s",
    "yaw_gain_1_s",
    "rate_lead_s",
    "thrust_lead_s",
    "attitude_lead_s",
    "linear_drag_1_s",
)
_SESSION_KEYS = (
    "heartbeat_timeout_s",
    "connect_timeout_s",
    "prestream_s",
    "end_action",
    "signal_action",
    "takeoff_tolerance_m",
    "takeoff_timeout_s",
    "reconnect_window_s",
    "planner_timeout_s",
)
#: SetpointLimits' fields by YAML key of ``limits`` (angles in degrees there)
_LIMIT_KEYS = {
    "max_tilt_rad": "max_tilt_deg",
    "max_roll_pitch_rate_rad_s": "max_roll_pitch_rate_deg_s",
    "max_yaw_rate_rad_s": "max_yaw_rate_deg_s",
    "thrust_norm_min": "thrust_min",
    "thrust_norm_max": "thrust_max",
}


KALMAN_KEYS = ("position_std_m", "velocity_std_m_s", "acceleration_std_m_s2", "jerk_psd_m2_s5")
FILTERS = ("kalman", "none")


def _read_kalman(est: Reader) -> KalmanConfig | None:
    with est.rules({"filter": (est, "filter")}):
        kind = check_choice("filter", est.str("filter", "kalman"), FILTERS)
    d = KalmanConfig()
    if kind == "none":
        for k in KALMAN_KEYS:
            if est.has(k):
                raise est.error(k, "is a Kalman filter's: set estimation.filter: kalman")
        return None
    with est.rules({k: (est, k) for k in KALMAN_KEYS}):
        return KalmanConfig(**{k: est.float(k, getattr(d, k)) for k in KALMAN_KEYS})


def _read_limits(lim: Reader, d: SetpointLimits) -> SetpointLimits:
    def deg(key: str, default_rad: float) -> float:
        return math.radians(lim.float(key, math.degrees(default_rad)))

    with lim.rules({f: (lim, k) for f, k in _LIMIT_KEYS.items()}):
        return SetpointLimits(
            max_tilt_rad=deg("max_tilt_deg", d.max_tilt_rad),
            max_roll_pitch_rate_rad_s=deg("max_roll_pitch_rate_deg_s", d.max_roll_pitch_rate_rad_s),
            max_yaw_rate_rad_s=deg("max_yaw_rate_deg_s", d.max_yaw_rate_rad_s),
            thrust_norm_min=lim.float("thrust_min", d.thrust_norm_min),
            thrust_norm_max=lim.float("thrust_max", d.thrust_norm_max),
        )
