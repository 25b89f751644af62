"""One simulated vehicle put together: physics, parameters, mission store, commander (with its
navigator) and the MAVLink endpoint with its links, stepped event by event on the vehicle's time.

:meth:`VehicleRuntime.advance_to` steps the physics to the next thing that must happen on vehicle
time (a stream message due, a commander tick at 100 Hz, a delayed packet), serves it, and goes on
until the target time. Every event time is compared with the vehicle's time through
:func:`sim.sim_time.is_due`, so an event at a multiple of the physics step is served at that step;
and a step that serves nothing and advances nothing is an error that names the event, never a
silent livelock.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from typing import Any

from etmav.core import clock
from etmav.mav.wire import spec
from sim.commander import COMMANDER_TICK_S, Commander
from sim.config import LinkConfig, SimConfig
from sim.geo import Home
from sim.mav.endpoint import VehicleEndpoint
from sim.mav.link import Link, Transport, UdpTransport
from sim.mav.link_signing import VehicleSigning
from sim.mav.serial_link import stream_rate_scale
from sim.mav.telemetry import autopilot_uid
from sim.mission import MissionStore
from sim.params import ParamStore
from sim.sim_time import TIME_TOLERANCE_S, is_due
from sim.vehicle import SimVehicle

#: ``transport_for(link config, vehicle index)``: how a link reaches the world (UDP by default).
TransportFactory = Callable[[LinkConfig, int], Transport]
#: Iterations of :meth:`VehicleRuntime.advance_to` that may pass without the vehicle's time moving
#: (each serves at least one event); more means an event that is never consumed.
MAX_IDLE_ITERATIONS = 10000
FRAME_OVERHEAD_BYTES = 12  # MAVLink 2 header and checksum (payloads are trimmed: an upper bound)
log = logging.getLogger("sim")


def _fit_line(link: Link, lc: LinkConfig, transport: Transport, speed: float) -> None:
    """On a line with a byte rate (serial), slow the streams to fit it, as PX4 does."""
    line = getattr(transport, "bytes_per_s", None)
    if not isinstance(line, float):
        return
    rates = lc.rates_by_id()
    sizes = {m: spec(m).size + FRAME_OVERHEAD_BYTES for m in rates}
    factor = stream_rate_scale(rates, sizes, line, speed)
    if factor < 1.0:
        link.streams.slow_down(factor, keep=frozenset({spec("HEARTBEAT").msg_id}))
        log.info("%s link: streams slowed to %.0f%% to fit the line", link.name, factor * 100)


def udp_transports(config: SimConfig) -> TransportFactory:
    return lambda lc, index: UdpTransport(config.host, lc.bind_port + index)


class VehicleRuntime:
    """One vehicle: physics, commander, parameters and its MAVLink endpoint with two links."""

    def __init__(
        self,
        config: SimConfig,
        index: int,
        *,
        boot_unix_s: float,
        transport_for: TransportFactory | None = None,
        wall_time: Callable[[], float] = clock.wall_time,
    ) -> None:
        """``wall_time``: Unix seconds, for the signing timestamps (signing on)."""
        self.index = index
        self.config_signing = config.signing
        self.system_id = index + 1
        self.name = f"vehicle {self.system_id}"
        cfg = config
        spawn = cfg.spawn_for(index)
        self.vehicle = self._spawn(cfg, index)
        ground = (spawn.pos_ned_m[0], spawn.pos_ned_m[1], 0.0)
        values = dict(cfg.params)
        values.setdefault("MPC_THR_HOVER", round(cfg.airframe.hover_thrust_norm, 6))
        values["MAV_SYS_ID"] = self.system_id
        self.params = ParamStore(values=values)
        origin = ground if cfg.local_origin == "vehicle" else (0.0, 0.0, 0.0)
        if spawn.local_origin_ned_m is not None:
            origin = spawn.local_origin_ned_m
        self.mission = MissionStore()
        self.commander = Commander(
            self.params,
            self.vehicle,
            home=Home(ground, cfg.geo.alt_amsl_m - ground[2]),
            geo=cfg.geo,
            mission=self.mission,
            name=self.name,
        )
        self.signing = (
            None if cfg.signing is None else VehicleSigning(cfg.signing, self.system_id, wall_time)
        )
        self.links = self._open_links(cfg, index, transport_for or udp_transports(cfg))
        self.endpoint = VehicleEndpoint(
            vehicle=self.vehicle,
            commander=self.commander,
            params=self.params,
            links=self.links,
            system_id=self.system_id,
            geo=cfg.geo,
            local_origin_ned_m=origin,
            home_ned_m=ground,
            boot_unix_s=boot_unix_s,
            name=self.name,
            mission=self.mission,
            signing=self.signing,
            uid=autopilot_uid(cfg.run_uid, self.system_id),
            estimator_accuracy_m=cfg.estimator.accuracies_m(cfg.noise),
            local_yaw_deg=spawn.local_yaw_deg,
        )
        if spawn.airborne:
            st = self.vehicle.state
            self.commander.arm(0.0, st, "Armed by spawn (airborne)", in_air=True)
            self.commander.outbox.clear()
        self.next_tick_s = 0.0

    @staticmethod
    def _spawn(cfg: SimConfig, index: int) -> SimVehicle:
        spawn = cfg.spawn_for(index)
        vehicle = SimVehicle(
            cfg.airframe,
            physics_hz=cfg.physics_hz,
            wind=cfg.wind,
            noise=cfg.noise,
            seed=cfg.seed * 1000 + index,
            rate_loop_ideal=cfg.rate_loop_ideal,
            hover_thrust_norm=cfg.params.get("MPC_THR_HOVER"),
        )
        yaw = math.radians(spawn.yaw_deg)
        if spawn.airborne:
            vehicle.spawn_airborne(spawn.pos_ned_m, spawn.vel_ned_m_s, spawn.accel_ned_m_s2, yaw)
        else:
            vehicle.spawn_on_ground((spawn.pos_ned_m[0], spawn.pos_ned_m[1], 0.0), yaw)
        return vehicle

    def _open_links(
        self, cfg: SimConfig, index: int, transport_for: TransportFactory
    ) -> list[Link]:
        links: list[Link] = []
        try:
            for lc in (cfg.onboard, cfg.gcs):
                if not lc.enabled:
                    continue
                transport = transport_for(lc, index)
                links.append(
                    Link(
                        name=lc.name,
                        transport=transport,
                        default_peer=(cfg.host, lc.send_port + index),
                        system_id=self.system_id,
                        rates_hz=lc.rates_by_id(),
                        uplink=lc.uplink,
                        downlink=lc.downlink,
                        seed=cfg.seed * 1000 + index,
                        encoder=None if self.signing is None else self.signing.encoder(lc.name),
                    )
                )
                _fit_line(links[-1], lc, transport, cfg.speed)
                links[-1].streams.silence(frozenset(spec(n).msg_id for n in lc.silent))
        except OSError:
            for link in links:
                link.close()
            raise
        return links

    @property
    def time_s(self) -> float:
        return float(self.vehicle.time_s)

    def next_event_s(self) -> float:
        return min(self.next_tick_s, self.endpoint.next_event_s())

    def advance_to(self, target_s: float) -> None:
        """Step physics to ``target_s`` (within one step), serving every event on the way."""
        v = self.vehicle
        dt = v.dt_s
        idle = 0
        while True:
            t = v.time_s
            ev = self.next_event_s()
            if ev > target_s + TIME_TOLERANCE_S:
                n = int((target_s - t) / dt + 1e-9)
                if n > 0:
                    v.step(n)
                return
            n = 0 if is_due(ev, t) else max(1, math.ceil((ev - t) / dt - 1e-9))
            if n > 0:
                v.step(n)
                idle = 0
            else:
                idle += 1
                if idle > MAX_IDLE_ITERATIONS:
                    raise RuntimeError(
                        f"{self.name}: the event at t={ev!r} s is due at t={v.time_s!r} s but "
                        "nothing consumes it (simulation would livelock)"
                    )
            self._serve(v.time_s)

    def _serve(self, t: float) -> None:
        cm, ep = self.commander, self.endpoint
        if is_due(self.next_tick_s, t):
            cm.tick(t, ep.state())
            self.next_tick_s += COMMANDER_TICK_S
            ep.tick(t)
        ep.emit_due(t)

    def receive(self, link: Link) -> None:
        now = self.time_s
        for data, addr in link.receive(now):
            self.endpoint.handle_datagram(link, data, addr, now)

    def close(self) -> None:
        for link in getattr(self, "links", []):
            link.close()

    def summary(self) -> dict[str, Any]:
        return {
            "system_id": self.system_id,
            "time_s": self.time_s,
            "mode": self.commander.mode.name,
            "armed": self.commander.armed,
            "counters": dict(self.endpoint.counters),
            "links": {lk.name: dict(lk.counters) for lk in self.links},
            "signing": None if self.config_signing is None else self.config_signing.summary(),
        }
