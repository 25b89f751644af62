"""Scenario configuration (``configs/docking.yaml``): the daemon's settings plus the vehicles, each
with a spawn and a target (NED), and the scenario's length.

Top-level keys: ``controller`` (see :mod:`etmav.core.controller_config`), ``vehicle`` (axes model
and max jerk),
``setpoint``, ``limits``, ``estimation``, ``telemetry``, ``session`` (see
:func:`etmav.companion.daemon.read_daemon_config`), ``scenario`` and ``vehicles``::

    scenario:
      duration_s: 12.0            # flown time from the start of the manoeuvre
      seed: 1                     # draws every `spawn: random`
      center_ned_m: [0, 0, -5]    # the common point the random spawns are drawn around
      spawn_half_width: 1.0       # p - center, v and a uniform in [-w, w] per component
      launch_s: 3.0               # a random initial state is flown into along a quintic
    vehicles:
      - name: left
        spawn: random             # or {position_ned_m, velocity_ned_m_s, acceleration_ned_m_s2}
                                  # or {ground_ne_m: [n, e], start_ned_m: [n, e, d]}
        target_ned_m: [0, -0.0866, -5]

Every key is checked; a bad value is a :class:`etmav.core.errors.ConfigError` naming its YAML path.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from etmav.control.quintic import launch_start_ned_m
from etmav.core.config_reader import Reader, merge_mappings
from etmav.core.daemon_config import DaemonConfig, check_daemon_plant, read_daemon_config
from etmav.core.defaults import resolve
from etmav.core.errors import ConfigError, ParameterError, check_choice, check_number
from etmav.core.frames import IDENTITY, LocalFrame

SPAWN_KINDS = ("airborne", "ground")
#: The sections of the simulator's config that make a scenario's ``world:``.
WORLD_SECTIONS = ("airframe", "physics", "estimator", "params")
#: The longest flight a scenario may ask for (s): a multirotor's battery lasts well under it.
MAX_DURATION_S = 3600.0
#: A launch into the initial state longer than this is no launch (s).
MAX_LAUNCH_S = 60.0


@dataclass(frozen=True)
class Spawn:
    """Where a vehicle starts. ``ground``: on the ground at ``position_ned_m`` (its down value is
    the ground), taking off to ``start_ned_m``; ``airborne``: flying with the given p, v, a."""

    kind: str
    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    acceleration_ned_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_ned_m: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        check_choice("kind", self.kind, SPAWN_KINDS)
        if self.kind == "airborne" and not self.position_ned_m[2] < 0:
            raise ParameterError(
                "position_ned_m",
                f"an airborne spawn must be above the ground (d < 0), got {self.position_ned_m[2]}",
            )
        if self.kind == "ground" and (self.start_ned_m is None or not self.start_ned_m[2] < 0):
            d = None if self.start_ned_m is None else self.start_ned_m[2]
            raise ParameterError(
                "start_ned_m", f"the start point must be above the ground (d < 0), got {d}"
            )


@dataclass(frozen=True)
class VehicleSpec:
    name: str
    spawn: Spawn
    target_ned_m: tuple[float, float, float]
    random_spawn: bool = False
    initial_state: tuple[tuple[float, float, float], ...] | None = None
    #: where this vehicle's autopilot's local frame lies in the scenario's (``frame:``)
    frame: LocalFrame = IDENTITY

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ParameterError(
                "name", f"must be a simple name (letters, digits, _), got {self.name!r}"
            )
        if not self.target_ned_m[2] < 0:
            raise ParameterError(
                "target_ned_m",
                f"the target must be above the ground (d < 0), got {self.target_ned_m[2]}",
            )


@dataclass(frozen=True)
class DaemonTarget:
    """What one daemon flies: the vehicle's name and target (NED), the scenario's length and how
    it starts.

    ``start_ned_m``: a ground spawn takes off to this point first. ``initial_state``: the
    scenario starts at this (p, v, a) NED (rows p, v, a), reached by a launch of ``launch_s``
    along a quintic from wherever the vehicle is when OFFBOARD engages (PX4 keeps a vehicle in
    HOLD until then, so a moving initial state must be flown into).
    """

    name: str
    target_ned_m: tuple[float, float, float]
    start_ned_m: tuple[float, float, float] | None = None
    duration_s: float = 12.0
    initial_state: tuple[tuple[float, float, float], ...] | None = None
    launch_s: float = 3.0
    #: the vehicle must be this close to its target (m, m/s) at the end, or the flight failed
    tolerance_m: float = 0.03
    tolerance_m_s: float = 0.03
    #: a target farther than this from the vehicle when it engages is refused (m)
    max_range_m: float = 50.0
    #: a flight of this daemon's was in progress: join it from the current state
    resume: bool = False
    #: join a flight in progress out of any mode but PX4's RETURN and LAND (else only HOLD)
    take_over: bool = False
    #: where the launch into ``initial_state`` starts from rest (NED; None: from wherever the
    #: vehicle is); a vehicle on the ground climbs there before the launch
    launch_from_ned_m: tuple[float, float, float] | None = None
    #: a vehicle on the ground without a ``start_ned_m`` first climbs this far straight up
    #: above the take-off point (m), then flies to the launch's start
    takeoff_height_m: float = 2.0
    #: the autopilot's local frame in the scenario's: every state in is taken out of it, every
    #: attitude out is put into it (everything else here is in the scenario's frame)
    frame: LocalFrame = IDENTITY

    def __post_init__(self) -> None:
        check_number("duration_s", self.duration_s, gt=0, le=MAX_DURATION_S, unit="s")
        check_number("takeoff_height_m", self.takeoff_height_m, gt=0, unit="m")
        _check_launch(self.launch_s)
        _check_tolerances(self.tolerance_m, self.tolerance_m_s, self.max_range_m)


@dataclass(frozen=True)
class Scenario:
    daemon: DaemonConfig
    vehicles: tuple[VehicleSpec, ...]
    duration_s: float
    seed: int
    center_ned_m: tuple[float, float, float]
    spawn_half_width: float
    launch_s: float = 3.0
    source: str = ""
    tolerance_m: float = 0.03
    tolerance_m_s: float = 0.03
    max_range_m: float = 50.0
    #: a vehicle on the ground without a start point climbs this far first (m)
    takeoff_height_m: float = 2.0
    #: the simulated world for `etmav sitl`, in the simulator config's own sections: ``world``
    #: (``airframe``, ``physics`` with its ``wind`` and ``noise``, ``params``), merged key by key
    #: over the simulator's defaults; ``faults`` (its ``network.onboard.faults``) and ``noise``
    #: (a short form of ``world.physics.noise``). The simulator's own config reader checks
    #: them when the run starts; the daemon never reads them (it estimates the world)
    faults: Mapping[str, Any] | None = None
    noise: Mapping[str, Any] | None = None
    world: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        check_number("duration_s", self.duration_s, gt=0, le=MAX_DURATION_S, unit="s")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ParameterError("seed", f"must be an integer >= 0, got {self.seed!r}")
        check_number("spawn_half_width", self.spawn_half_width, ge=0)
        _check_launch(self.launch_s)
        check_number("takeoff_height_m", self.takeoff_height_m, gt=0, unit="m")
        if not self.vehicles:
            raise ParameterError("vehicles", "must list at least one vehicle")
        names = [v.name for v in self.vehicles]
        for i, name in enumerate(names):
            if name in names[:i]:
                raise ParameterError(f"vehicles[{i}]", f"duplicate vehicle name {name!r}")
        _check_tolerances(self.tolerance_m, self.tolerance_m_s, self.max_range_m)
        for i, v in enumerate(self.vehicles):
            far = float(np.linalg.norm(np.subtract(v.target_ned_m, self.center_ned_m)))
            if far > self.max_range_m:
                raise ParameterError(
                    f"vehicles[{i}]",
                    f"target_ned_m {list(v.target_ned_m)} is {far:.6g} m from center_ned_m, "
                    f"beyond scenario.max_range_m = {self.max_range_m:g} m",
                )

    def vehicle(self, name: str | None) -> VehicleSpec:
        if name is None:
            return self.vehicles[0]
        for v in self.vehicles:
            if v.name == name:
                return v
        names = ", ".join(v.name for v in self.vehicles)
        raise ConfigError("--vehicle", f"no vehicle named {name!r} in the config (have: {names})")

    def target(self, name: str | None, duration_s: float | None = None) -> DaemonTarget:
        """What the daemon of vehicle ``name`` flies (``duration_s`` overrides the scenario's)."""
        v = self.vehicle(name)
        start = v.spawn.start_ned_m if v.spawn.kind == "ground" else None
        duration = self.duration_s if duration_s is None else duration_s
        return DaemonTarget(
            v.name,
            v.target_ned_m,
            start,
            duration,
            v.initial_state,
            self.launch_s,
            self.tolerance_m,
            self.tolerance_m_s,
            self.max_range_m,
            launch_from_ned_m=v.spawn.position_ned_m if v.initial_state is not None else None,
            takeoff_height_m=self.takeoff_height_m,
            frame=v.frame,
        )

    def with_seed(self, seed: int) -> Scenario:
        """The same scenario with every random spawn drawn again from ``seed``."""
        vehicles = draw_spawns(
            self.vehicles, seed, self.center_ned_m, self.spawn_half_width, self.launch_s
        )
        return replace(self, vehicles=vehicles, seed=seed)


SCENARIO_KEYS = (
    "duration_s",
    "seed",
    "spawn_half_width",
    "launch_s",
    "tolerance_m",
    "tolerance_m_s",
    "max_range_m",
    "takeoff_height_m",
)


def _check_tolerances(tolerance_m: float, tolerance_m_s: float, max_range_m: float) -> None:
    check_number("tolerance_m", tolerance_m, gt=0, unit="m")
    check_number("tolerance_m_s", tolerance_m_s, gt=0, unit="m/s")
    check_number("max_range_m", max_range_m, gt=0, unit="m")


def _check_launch(launch_s: float) -> float:
    return check_number("launch_s", launch_s, gt=0, le=MAX_LAUNCH_S, unit="s")


def _vec3(v: tuple[float, ...]) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def draw_spawns(
    vehicles: tuple[VehicleSpec, ...],
    seed: int,
    center_ned_m: tuple[float, float, float],
    half_width: float,
    launch_s: float,
) -> tuple[VehicleSpec, ...]:
    """Position (around the centre), velocity and acceleration uniform in [-w, w] per component,
    drawn in vehicle order from one seeded generator: the state the scenario starts from. The
    vehicle spawns at rest where the launch quintic of ``launch_s`` into that state begins."""
    rng = np.random.default_rng(seed)
    out = []
    for v in vehicles:
        if not v.random_spawn:
            out.append(v)
            continue
        p, vel, acc = (rng.uniform(-half_width, half_width, size=3) for _ in range(3))
        initial = np.vstack([np.asarray(center_ned_m) + p, vel, acc])
        start = launch_start_ned_m(initial, launch_s)
        spawn = Spawn("airborne", _vec3(tuple(start)))
        state = tuple(_vec3(tuple(row)) for row in initial)
        out.append(replace(v, spawn=spawn, initial_state=state))
    return tuple(out)


def _read_spawn(r: Reader, key: str) -> tuple[Spawn | None, bool]:
    raw = r.raw(key)
    if raw == "random":
        return None, True
    s = r.sub(key)
    keys = ("ground_ne_m", "start_ned_m", "position_ned_m")
    with s.rules({"position_ned_m": (s, "position_ned_m"), "start_ned_m": (s, "start_ned_m")}):
        if s.has("ground_ne_m"):
            ne = s.vector(keys[0], 2)
            start = _vec3(s.vector(keys[1], 3))
            return Spawn("ground", (ne[0], ne[1], 0.0), start_ned_m=start), False
        spawn = Spawn(
            "airborne",
            _vec3(s.vector(keys[2], 3)),
            _vec3(s.vector("velocity_ned_m_s", 3, [0.0, 0.0, 0.0])),
            _vec3(s.vector("acceleration_ned_m_s2", 3, [0.0, 0.0, 0.0])),
        )
    return spawn, False


def launched(v: VehicleSpec, launch_s: float) -> VehicleSpec:
    """An airborne spawn's (p, v, a) made the scenario's initial state, flown into along the
    launch like a drawn one: the vehicle spawns at rest where that launch begins."""
    s = v.spawn
    initial = np.array([s.position_ned_m, s.velocity_ned_m_s, s.acceleration_ned_m_s2])
    start = launch_start_ned_m(initial, launch_s)
    state = tuple(_vec3(tuple(row)) for row in initial)
    return replace(v, spawn=Spawn("airborne", _vec3(tuple(start))), initial_state=state)


def read_scenario(r: Reader) -> Scenario:
    """The scenario of the config ``r``: every rule checked, the paper's conditions (the slow
    one: they build the LQR gains) last, so that any other error is told at once."""
    daemon = read_daemon_config(r, check_plant=False)
    sc = r.sub("scenario")
    with sc.rules({"launch_s": (sc, "launch_s")}):
        launch_s = _check_launch(sc.float("launch_s", 3.0))
    center = _vec3(sc.vector("center_ned_m", 3, [0.0, 0.0, -5.0]))
    vehicles: list[VehicleSpec] = []
    readers = r.subs("vehicles")
    for vr in readers:
        spawn, random_spawn = _read_spawn(vr, "spawn")
        with vr.rules({"name": (vr, "name"), "target_ned_m": (vr, "target_ned_m")}):
            spec = VehicleSpec(
                vr.str("name"),
                spawn or Spawn("airborne", center),  # drawn below
                _vec3(vr.vector("target_ned_m", 3)),
                random_spawn,
                frame=_read_frame(vr.sub("frame", optional=True)),
            )
        if spawn is not None and spawn.kind == "airborne":
            spec = launched(spec, launch_s)
        vehicles.append(spec)
    paths = {k: (sc, k) for k in SCENARIO_KEYS} | {"vehicles": (r, "vehicles")}
    with r.rules(paths):
        scenario = Scenario(
            daemon=daemon,
            vehicles=tuple(vehicles),
            duration_s=sc.float("duration_s"),
            seed=sc.int("seed", 0),
            center_ned_m=center,
            spawn_half_width=sc.float("spawn_half_width", 1.0),
            launch_s=launch_s,
            source=r.source or "",
            tolerance_m=sc.float("tolerance_m", 0.03),
            tolerance_m_s=sc.float("tolerance_m_s", 0.03),
            max_range_m=sc.float("max_range_m", 50.0),
            takeoff_height_m=sc.float("takeoff_height_m", 2.0),
            faults=_world(r, "faults"),
            noise=_world(r, "noise"),
            world=_read_world(r),
        )
    r.done()
    check_daemon_plant(r, daemon)
    return scenario.with_seed(scenario.seed)


def _read_frame(fr: Reader) -> LocalFrame:
    """``vehicles[i].frame``: the autopilot's local frame in the scenario's (a surveyed offset:
    ``origin_ned_m``, its north's heading ``yaw_deg``); absent: the same frame."""
    origin = _vec3(fr.vector("origin_ned_m", 3, [0.0, 0.0, 0.0], ge=-1e4, le=1e4))
    return LocalFrame(origin, fr.float("yaw_deg", 0.0, ge=-360.0, le=360.0))


def _world(r: Reader, key: str) -> Mapping[str, Any] | None:
    """A section for the simulated world, passed on whole (the simulator checks it)."""
    value = r.raw(key, None)
    if value is not None and not isinstance(value, Mapping):
        raise r.error(key, f"must be a mapping, got {type(value).__name__}")
    return value


def _read_world(r: Reader) -> Mapping[str, Any] | None:
    """The ``world:`` section: only the simulator's sections a world is made of, each a
    mapping; its noise given once (here or as the short form ``noise:``)."""
    world = _world(r, "world")
    if world is None:
        return None
    sections = check_world(world, "world")
    physics = sections.get("physics") or {}
    if r.has("noise") and "noise" in physics:
        raise r.error("noise", "given twice: here and as world.physics.noise (keep one)")
    return sections


def check_world(world: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``world`` if its keys are world sections and each is a mapping (a ConfigError at
    ``where``.KEY otherwise); the values are the simulator's to check."""
    out: dict[str, Any] = {}
    for key, value in world.items():
        if key not in WORLD_SECTIONS:
            raise ConfigError(
                f"{where}.{key}",
                f"not a section of the world (one of {', '.join(WORLD_SECTIONS)}; network "
                "faults are the scenario's faults:)",
            )
        if value is not None and not isinstance(value, Mapping):
            raise ConfigError(f"{where}.{key}", f"must be a mapping, got {type(value).__name__}")
        out[key] = dict(value or {})
    return out


def with_world(scenario: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """The scenario with ``overrides`` (world sections) merged key by key over its world."""
    merged = merge_mappings(scenario.world or {}, check_world(overrides, "world"))
    physics = merged.get("physics") or {}
    if scenario.noise is not None and "noise" in physics:
        raise ConfigError("world.physics.noise", "the scenario gives its noise: already")
    return replace(scenario, world=merged)


def load_scenario(config: str | Path) -> Scenario:
    """A scenario from a file or a default config by name (``docking``)."""
    return read_scenario(resolve(config).reader())
