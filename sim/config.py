"""The simulator's configuration: airframe, physics, links and stream rates, faults, parameters and
spawn states, read strictly from YAML (every unknown key is an error naming its path).

Everything has a default equal to PX4 SITL's (SIH airframe, onboard/normal stream profiles, ports,
Zurich home), so an empty file is a valid config; ``configs/sim/quad.yaml`` spells all of it out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from etmav.core.config_reader import Reader
from etmav.core.errors import ConfigError
from etmav.mav.signing import read_key
from etmav.mav.wire import spec
from sim.airframe import Airframe
from sim.environment import SensorNoise, Wind
from sim.estimator_status import EstimatorSpec
from sim.faults import PERFECT, FaultSpec
from sim.geo import GeoReference
from sim.mav.link_signing import MODE_NON_USB, MODES, SigningConfig
from sim.params import ParamError, ParamStore
from sim.px4_params import PX4_PARAMS

# PX4 SITL ports of instance 0 (instance i adds i): mavlink_main / px4-rc.mavlink
ONBOARD_BIND_PORT = 14580
ONBOARD_SEND_PORT = 14540
GCS_BIND_PORT = 18570
GCS_SEND_PORT = 14550

# PX4's "onboard" profile defaults (Hz), as its mavlink module sets them; HEARTBEAT: 1 Hz on every
# link.
ONBOARD_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 100.0,
    "ATTITUDE_QUATERNION": 50.0,
    "HIGHRES_IMU": 50.0,
    "GLOBAL_POSITION_INT": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "ALTITUDE": 10.0,
    "ATTITUDE_TARGET": 10.0,
    "VFR_HUD": 10.0,
    "TIMESYNC": 10.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ESTIMATOR_STATUS": 1.0,
    "SYS_STATUS": 5.0,
    "GPS_RAW_INT": 5.0,  # PX4: "unlimited", i.e. every GNSS fix; the simulated GNSS fixes at 5 Hz
    "SYSTEM_TIME": 1.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "MISSION_CURRENT": 1.0,  # PX4's mission manager; also sent whenever it changes
}
# PX4's "normal" profile (ground station link)
GCS_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 0.0,
    "HIGHRES_IMU": 0.0,
    "GLOBAL_POSITION_INT": 5.0,
    "LOCAL_POSITION_NED": 1.0,
    "ODOMETRY": 0.0,
    "ALTITUDE": 1.0,
    "ATTITUDE_TARGET": 2.0,
    "VFR_HUD": 4.0,
    "TIMESYNC": 10.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ESTIMATOR_STATUS": 0.5,
    "SYS_STATUS": 1.0,
    "GPS_RAW_INT": 1.0,
    "SYSTEM_TIME": 1.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "MISSION_CURRENT": 1.0,
}
STREAMABLE = tuple(ONBOARD_RATES_HZ)
MAX_STREAM_HZ = 1000.0
LOCAL_ORIGINS = ("vehicle", "world")


@dataclass(frozen=True)
class SpawnConfig:
    """Where a vehicle starts. Airborne: armed, in HOLD, with this velocity and acceleration (the
    attitude and thrust that produce that acceleration)."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_deg: float = 0.0
    airborne: bool = False
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: the vehicle's local frame (its LOCAL_POSITION_NED, its attitude) in the world: its origin
    #: (None: ``home.local_origin``'s rule) and its north's heading (deg)
    local_origin_ned_m: tuple[float, float, float] | None = None
    local_yaw_deg: float = 0.0


@dataclass(frozen=True)
class LinkConfig:
    """One MAVLink link per vehicle; ports are instance 0's (instance i adds i)."""

    name: str
    bind_port: int
    send_port: int
    rates_hz: Mapping[str, float]
    enabled: bool = True
    uplink: FaultSpec = PERFECT
    downlink: FaultSpec = PERFECT
    #: streams never sent on this link, whatever is asked (SET_MESSAGE_INTERVAL still accepted):
    #: PX4 sends no LOCAL_POSITION_NED without a local position estimate, and no message of a
    #: topic nobody publishes. A preflight must measure a stream, not trust its ACK.
    silent: frozenset[str] = frozenset()

    def rates_by_id(self) -> dict[int, float]:
        out = {spec(name).msg_id: hz for name, hz in self.rates_hz.items()}
        out[spec("HEARTBEAT").msg_id] = 1.0
        return out


def _default_onboard() -> LinkConfig:
    return LinkConfig("onboard", ONBOARD_BIND_PORT, ONBOARD_SEND_PORT, dict(ONBOARD_RATES_HZ))


def _default_gcs() -> LinkConfig:
    return LinkConfig("gcs", GCS_BIND_PORT, GCS_SEND_PORT, dict(GCS_RATES_HZ))


@dataclass(frozen=True)
class SimConfig:
    """Everything :class:`sim.server.SimServer` needs."""

    airframe: Airframe = field(default_factory=Airframe)
    physics_hz: float = 400.0
    rate_loop_ideal: bool = False
    noise: SensorNoise | None = None
    wind: Wind | None = None
    #: what ESTIMATOR_STATUS reports of the estimate's accuracy (``estimator:``)
    estimator: EstimatorSpec = field(default_factory=EstimatorSpec)
    geo: GeoReference = field(default_factory=GeoReference)
    local_origin: str = "vehicle"
    host: str = "127.0.0.1"
    onboard: LinkConfig = field(default_factory=_default_onboard)
    gcs: LinkConfig = field(default_factory=_default_gcs)
    #: MAVLink 2 signing on every link (``network.signing``, ``--signing-key``); None: off
    signing: SigningConfig | None = None
    params: Mapping[str, float] = field(default_factory=dict)
    spawns: tuple[SpawnConfig, ...] = ()
    spawn_spacing_m: float = 2.0
    vehicles: int = 1
    speed: float = 1.0
    seed: int = 0
    #: the run's own id (56 bits, ``--uid``): every vehicle's AUTOPILOT_VERSION uid carries it
    run_uid: int | None = None

    def spawn_for(self, index: int) -> SpawnConfig:
        """The configured spawn of vehicle ``index``; beyond the list, a row along east."""
        if index < len(self.spawns):
            return self.spawns[index]
        return SpawnConfig(pos_ned_m=(0.0, index * self.spawn_spacing_m, 0.0))

    def with_overrides(self, **changes: Any) -> SimConfig:
        return dataclasses.replace(self, **changes)

    def with_port_offset(self, offset: int) -> SimConfig:
        """All four base ports shifted by ``offset`` (for tests that need free ports)."""
        return dataclasses.replace(
            self,
            onboard=dataclasses.replace(
                self.onboard,
                bind_port=self.onboard.bind_port + offset,
                send_port=self.onboard.send_port + offset,
            ),
            gcs=dataclasses.replace(
                self.gcs,
                bind_port=self.gcs.bind_port + offset,
                send_port=self.gcs.send_port + offset,
            ),
        )

    def ports(self, index: int) -> dict[str, tuple[int, int]]:
        """``{"onboard": (bind, send), "gcs": (bind, send)}`` of vehicle ``index`` (enabled)."""
        out = {}
        for link in (self.onboard, self.gcs):
            if link.enabled:
                out[link.name] = (link.bind_port + index, link.send_port + index)
        return out


# ------------------------------------------------------------------------------------------------
# YAML


def load_config(path: str | Path | None) -> SimConfig:
    """Read a YAML config (None: all defaults); ConfigError names the YAML path of a bad key."""
    if path is None:
        return SimConfig()
    return parse_config(Reader.from_file(path))


def parse_config(r: Reader) -> SimConfig:
    airframe = _airframe(r.sub("airframe", optional=True))
    ph = r.sub("physics", optional=True)
    physics_hz = ph.float("rate_hz", 400.0, ge=100.0, le=2000.0)
    rate_loop_ideal = ph.bool("rate_loop_ideal", False)
    noise = _noise(ph.sub("noise")) if ph.has("noise") else None
    wind = _wind(ph.sub("wind")) if ph.has("wind") else None
    estimator = _estimator(r.sub("estimator", optional=True))

    home = r.sub("home", optional=True)
    geo = GeoReference(
        home.float("lat_deg", GeoReference.lat_deg, ge=-89.0, le=89.0),
        home.float("lon_deg", GeoReference.lon_deg, ge=-180.0, le=180.0),
        home.float("alt_amsl_m", GeoReference.alt_amsl_m, ge=-500.0, le=9000.0),
    )
    local_origin = home.str("local_origin", "vehicle", choices=LOCAL_ORIGINS)

    net = r.sub("network", optional=True)
    host = net.str("host", "127.0.0.1")
    onboard = _link(net, "onboard", _default_onboard())
    gcs = _link(net, "gcs", _default_gcs())
    signing = _signing(net.sub("signing")) if net.has("signing") else None

    params = _params(r.sub("params", optional=True), airframe)

    sp = r.sub("spawn", optional=True)
    spacing = sp.float("spacing_m", 2.0, gt=0.0)
    spawns = tuple(_spawn(v) for v in sp.subs("vehicles")) if sp.has("vehicles") else ()

    run = r.sub("run", optional=True)
    vehicles = run.int("vehicles", 1, ge=1, le=64)
    speed = run.float("speed", 1.0, gt=0.0, le=1000.0)
    seed = run.int("seed", 0, ge=0)
    r.done()
    cfg = SimConfig(
        airframe=airframe,
        physics_hz=physics_hz,
        rate_loop_ideal=rate_loop_ideal,
        noise=noise,
        wind=wind,
        estimator=estimator,
        geo=geo,
        local_origin=local_origin,
        host=host,
        onboard=onboard,
        gcs=gcs,
        signing=signing,
        params=params,
        spawns=spawns,
        spawn_spacing_m=spacing,
        vehicles=vehicles,
        speed=speed,
        seed=seed,
    )
    check_signing(cfg, "network.signing.key_file")
    return cfg


def world_record(cfg: SimConfig) -> dict[str, Any]:
    """The world a run flies, as plain values for a summary: the airframe (and the hover thrust
    it needs in still air), the physics (wind, noise) and the parameters the autopilot boots
    with, MPC_THR_HOVER included (the airframe's unless configured otherwise)."""
    af = cfg.airframe
    airframe: dict[str, Any] = dataclasses.asdict(af)
    airframe["inertia_kg_m2"] = list(af.inertia_kg_m2)
    airframe["hover_thrust_norm"] = af.hover_thrust_norm
    wind = cfg.wind or Wind()
    noise = cfg.noise or SensorNoise()
    params = {"MPC_THR_HOVER": af.hover_thrust_norm, **cfg.params}
    return {
        "airframe": airframe,
        "physics": {
            "rate_hz": cfg.physics_hz,
            "rate_loop_ideal": cfg.rate_loop_ideal,
            "wind": {**dataclasses.asdict(wind), "mean_ned_m_s": list(wind.mean_ned_m_s)},
            "noise": dataclasses.asdict(noise),
        },
        "estimator": dict(
            zip(
                ("horiz_accuracy_m", "vert_accuracy_m"),
                cfg.estimator.accuracies_m(cfg.noise),
                strict=True,
            )
        ),
        "params": params,
    }


def _airframe(r: Reader) -> Airframe:
    d = Airframe()
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(Airframe):
        if f.name == "inertia_kg_m2":
            kwargs[f.name] = r.vector(f.name, 3, d.inertia_kg_m2, gt=0.0)
        else:
            kwargs[f.name] = r.float(f.name, getattr(d, f.name), gt=0.0)
    try:
        af = Airframe(**kwargs)
    except ValueError as exc:
        raise r.error("", str(exc)) from exc
    if af.thrust_to_weight <= 1.0:
        raise r.error(
            "max_thrust_per_rotor_n",
            f"thrust/weight is {af.thrust_to_weight:.2f}: the airframe cannot hover",
        )
    if af.hover_thrust_norm > 0.8 or af.hover_thrust_norm < 0.1:
        raise r.error(
            "mass_kg",
            f"hover thrust {af.hover_thrust_norm:.3f} is outside PX4's "
            "MPC_THR_HOVER range [0.1, 0.8]",
        )
    return af


def _noise(r: Reader) -> SensorNoise:
    kw = {f.name: r.float(f.name, 0.0, ge=0.0) for f in dataclasses.fields(SensorNoise)}
    return SensorNoise(**kw)


def _estimator(r: Reader) -> EstimatorSpec:
    def accuracy(key: str) -> float | None:
        return r.float(key, gt=0.0, le=1000.0) if r.has(key) else None

    return EstimatorSpec(accuracy("horiz_accuracy_m"), accuracy("vert_accuracy_m"))


def _wind(r: Reader) -> Wind:
    return Wind(
        mean_ned_m_s=r.vector("mean_ned_m_s", 3, (0.0, 0.0, 0.0)),  # type: ignore[arg-type]
        gust_std_m_s=r.float("gust_std_m_s", 0.0, ge=0.0),
        gust_time_constant_s=r.float("gust_time_constant_s", 2.0, gt=0.0),
    )


def _faults(r: Reader) -> FaultSpec:
    spec = FaultSpec(
        loss=r.float("loss", 0.0, ge=0.0, le=1.0),
        burst_enter=r.float("burst_enter", 0.0, ge=0.0, le=1.0),
        burst_exit=r.float("burst_exit", 1.0, gt=0.0, le=1.0),
        delay_s=r.float("delay_s", 0.0, ge=0.0, le=10.0),
        jitter_s=r.float("jitter_s", 0.0, ge=0.0, le=10.0),
        duplicate=r.float("duplicate", 0.0, ge=0.0, le=1.0),
    )
    return spec


def _link(net: Reader, name: str, default: LinkConfig) -> LinkConfig:
    r = net.sub(name, optional=True)
    enabled = r.bool("enabled", default.enabled)
    bind_port = r.int("bind_port", default.bind_port, ge=1, le=65535)
    send_port = r.int("send_port", default.send_port, ge=1, le=65535)
    rates = dict(default.rates_hz)
    if r.has("rates_hz"):
        rr = r.sub("rates_hz")
        for key in rr.keys():  # noqa: SIM118 (a Reader, not a dict)
            if key not in STREAMABLE:
                raise rr.error(key, f"not a streamed message (one of {', '.join(STREAMABLE)})")
            rates[key] = rr.float(key, ge=0.0, le=MAX_STREAM_HZ)
    faults = r.sub("faults", optional=True)
    uplink = _faults(faults.sub("uplink")) if faults.has("uplink") else PERFECT
    downlink = _faults(faults.sub("downlink")) if faults.has("downlink") else PERFECT
    silent = r.raw("silent", [])
    if not isinstance(silent, list):
        raise r.error("silent", f"must be a list of message names, got {silent!r}")
    for i, key in enumerate(silent):
        if key not in STREAMABLE:
            known = ", ".join(STREAMABLE)
            raise r.error(f"silent[{i}]", f"not a streamed message (one of {known})")
    quiet = frozenset(silent)
    return LinkConfig(name, bind_port, send_port, rates, enabled, uplink, downlink, quiet)


def _signing(r: Reader) -> SigningConfig:
    """``network.signing``: ``key_file`` (etmav keygen's, mode 0600; relative to the working
    directory), or a list of them, one per vehicle; ``mode``, PX4's MAV_SIGN_CFG (default 1)."""
    raw = r.raw("key_file")
    files = [raw] if isinstance(raw, str) else raw
    if not (isinstance(files, list) and files and all(isinstance(f, str) for f in files)):
        raise r.error("key_file", f"must be a file name or a list of them, got {raw!r}")
    mode = r.int("mode", MODE_NON_USB, ge=0, le=2)
    try:
        keys = tuple(read_key(f, "key_file") for f in files)
    except ConfigError as exc:
        raise r.error("key_file", exc.rule) from None
    return SigningConfig(tuple(files), keys, mode)


def signing_from_files(key_files: list[str], mode: int | None, option: str) -> SigningConfig:
    """The signing of ``--signing-key`` (``mode``: the config's, else MAV_SIGN_CFG 1)."""
    m = MODE_NON_USB if mode is None else mode
    if m not in MODES:
        raise ConfigError(option, f"mode must be one of {MODES}, got {m}")
    return SigningConfig(tuple(key_files), tuple(read_key(f, option) for f in key_files), m)


def check_signing(cfg: SimConfig, where: str) -> None:
    """One key for every vehicle, or one per vehicle."""
    n = 0 if cfg.signing is None else len(cfg.signing.keys)
    if n not in (0, 1, cfg.vehicles):
        raise ConfigError(where, f"{n} keys for {cfg.vehicles} vehicles: give one, or one each")


def _params(r: Reader, airframe: Airframe) -> dict[str, float]:
    out: dict[str, float] = {}
    store = ParamStore()
    for key in r.keys():  # noqa: SIM118 (a Reader, not a dict)
        if key == "MAV_SYS_ID":
            raise r.error(key, "is the vehicle instance + 1; it cannot be configured")
        if key not in store:
            names = ", ".join(s.name for s in PX4_PARAMS)
            raise r.error(key, f"unknown parameter (known: {names})")
        spec = store.spec(key)
        value = r.int(key) if spec.is_int else r.float(key)
        try:
            store.set(key, value)
        except ParamError as exc:
            raise r.error(key, str(exc)) from exc
        out[key] = float(value)
    return out


def _spawn(r: Reader) -> SpawnConfig:
    pos = r.vector("pos_ned_m", 3, (0.0, 0.0, 0.0))
    yaw = r.float("yaw_deg", 0.0, ge=-360.0, le=360.0)
    airborne = r.bool("airborne", False)
    if airborne:
        vel = r.vector("vel_ned_m_s", 3, (0.0, 0.0, 0.0))
        acc = r.vector("accel_ned_m_s2", 3, (0.0, 0.0, 0.0))
        if not pos[2] < 0.0:
            raise r.error(
                "pos_ned_m", f"an airborne spawn needs down < 0 (above ground), got {pos[2]}"
            )
        if math.sqrt(acc[0] ** 2 + acc[1] ** 2 + acc[2] ** 2) > 15.0:
            raise r.error("accel_ned_m_s2", "more than 15 m/s^2 is beyond the airframe")
    else:
        for key in ("vel_ned_m_s", "accel_ned_m_s2"):
            if r.has(key):
                raise r.error(key, "only an airborne spawn has a velocity or acceleration")
        vel = acc = (0.0, 0.0, 0.0)
    frame = r.sub("local_frame", optional=True)
    origin = frame.vector("origin_ned_m", 3) if frame.has("origin_ned_m") else None
    local_yaw = frame.float("yaw_deg", 0.0, ge=-360.0, le=360.0)
    return SpawnConfig(pos, yaw, airborne, vel, acc, origin, local_yaw)  # type: ignore[arg-type]


def parse_param_override(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` from the command line, checked against the parameter table."""
    name, sep, value = text.partition("=")
    name = name.strip().upper()
    if not sep:
        raise ConfigError(f"--param {text}", "must be NAME=VALUE")
    store = ParamStore()
    if name not in store or name == "MAV_SYS_ID":
        raise ConfigError(f"--param {name}", "unknown or not settable parameter")
    try:
        x = float(value)
        store.set(name, x)
    except (ValueError, ParamError) as exc:
        raise ConfigError(f"--param {name}", str(exc)) from exc
    return name, x
