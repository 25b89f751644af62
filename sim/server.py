"""Running the simulator: vehicles, their links, and the loop that keeps simulated time at ``speed``
times wall time.

One thread drives all vehicles of a process with a ``selectors`` loop over non-blocking sockets. The
loop advances each vehicle in physics steps to the next thing that must happen on vehicle time (a
stream message due, a commander tick at 100 Hz, a delayed packet), never further than ``speed`` x wall
time, and sleeps in ``select`` until then. Every vehicle-side timer therefore runs on simulated time
and stamps (time_boot_ms, time_usec) come from it. If the machine cannot keep up, the simulation
runs flat out and slips (it never bursts to catch up by more than :data:`MAX_LAG_S`).

Entry points:

- :class:`SimServer` - in-process; ``start()`` runs it on a thread, ``stop()`` ends it.
- :func:`run_processes` - ``--vehicles N`` spread over worker processes (both cores busy).
- :func:`start_subprocess` - ``python -m sim ...`` as a child process, for tests.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import os
import selectors
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Self

from etmav.core import clock
from sim.commander import COMMANDER_TICK_S, Commander
from sim.config import SimConfig
from sim.mav.endpoint import VehicleEndpoint
from sim.mav.link import UdpLink
from sim.params import ParamStore
from sim.vehicle import SimVehicle

log = logging.getLogger("sim")

MAX_CHUNK_S = 0.02  # simulated seconds advanced between socket polls
MAX_LAG_S = 0.5  # behind by more than this (simulated s): drop the backlog instead of bursting
MAX_SLEEP_S = 0.05  # wall seconds; bounds the reaction time to stop()
_RX_OK = {"rx_messages", "rx_commands", "rx_setpoints", "rx_heartbeats"}


class VehicleRuntime:
    """One vehicle: physics, commander, parameters and its MAVLink endpoint with two links."""

    def __init__(self, config: SimConfig, index: int, *, boot_unix_s: float) -> None:
        self.index = index
        self.system_id = index + 1
        self.name = f"vehicle {self.system_id}"
        cfg = config
        spawn = cfg.spawn_for(index)
        self.vehicle = SimVehicle(
            cfg.airframe,
            physics_hz=cfg.physics_hz,
            wind=cfg.wind,
            noise=cfg.noise,
            seed=cfg.seed * 1000 + index,
            rate_loop_ideal=cfg.rate_loop_ideal,
        )
        yaw = math.radians(spawn.yaw_deg)
        ground = (spawn.pos_ned_m[0], spawn.pos_ned_m[1], 0.0)
        if spawn.airborne:
            self.vehicle.spawn_airborne(
                spawn.pos_ned_m, spawn.vel_ned_m_s, spawn.accel_ned_m_s2, yaw
            )
        else:
            self.vehicle.spawn_on_ground(ground, yaw)
        values = dict(cfg.params)
        values["MPC_THR_HOVER"] = round(cfg.airframe.hover_thrust_norm, 6)
        values["MAV_SYS_ID"] = self.system_id
        self.params = ParamStore(values=values)
        origin = ground if cfg.local_origin == "vehicle" else (0.0, 0.0, 0.0)
        self.commander = Commander(
            self.params,
            self.vehicle,
            home_ned_m=ground,
            home_alt_amsl_m=cfg.geo.alt_amsl_m,
            name=self.name,
        )
        self.links: list[UdpLink] = []
        try:
            for lc in (cfg.onboard, cfg.gcs):
                if not lc.enabled:
                    continue
                self.links.append(
                    UdpLink(
                        name=lc.name,
                        host=cfg.host,
                        bind_port=lc.bind_port + index,
                        send_port=lc.send_port + index,
                        system_id=self.system_id,
                        rates_hz=lc.rates_by_id(),
                        uplink=lc.uplink,
                        downlink=lc.downlink,
                        seed=cfg.seed * 1000 + index,
                    )
                )
        except OSError:
            self.close()
            raise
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
        )
        if spawn.airborne:
            st = self.vehicle.state
            self.commander.arm(0.0, st, "Armed by spawn (airborne)", in_air=True)
            self.commander.outbox.clear()
        self.next_tick_s = 0.0

    @property
    def time_s(self) -> float:
        return float(self.vehicle.time_s)

    def next_event_s(self) -> float:
        return min(self.next_tick_s, self.endpoint.next_event_s())

    def advance_to(self, target_s: float) -> None:
        """Step physics to ``target_s`` (within one step), serving every event on the way."""
        v = self.vehicle
        dt = v.dt_s
        ep = self.endpoint
        cm = self.commander
        while True:
            t = v.time_s
            ev = self.next_tick_s
            e2 = ep.next_event_s()
            ev = min(ev, e2)
            if ev > target_s:
                n = int((target_s - t) / dt + 1e-9)
                if n > 0:
                    v.step(n)
                return
            n = math.ceil((ev - t) / dt - 1e-9)
            if n > 0:
                v.step(n)
                t = v.time_s
            if t + 1e-9 >= self.next_tick_s:
                cm.tick(t, ep.state())
                self.next_tick_s += COMMANDER_TICK_S
                if cm.outbox:
                    ep.flush_statustexts(t)
            ep.emit_due(t)

    def receive(self, link: UdpLink) -> None:
        now = self.time_s
        for data, addr in link.receive(now):
            self.endpoint.handle_datagram(link, data, addr, now)

    def close(self) -> None:
        for link in self.links:
            link.close()

    def summary(self) -> dict[str, Any]:
        return {
            "system_id": self.system_id,
            "time_s": self.time_s,
            "mode": self.commander.mode.name,
            "armed": self.commander.armed,
            "counters": dict(self.endpoint.counters),
            "links": {lk.name: vars(lk.counters) for lk in self.links},
        }


@dataclass
class RunStats:
    wall_s: float = 0.0
    sim_s: float = 0.0
    slips: int = 0
    per_vehicle: list[dict[str, Any]] = field(default_factory=list)

    @property
    def realtime_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0


class SimServer:
    """Vehicles of one process and the loop that runs them. Sockets are bound in the constructor."""

    def __init__(
        self,
        config: SimConfig,
        *,
        vehicle_indices: Sequence[int] | None = None,
        speed: float | None = None,
    ) -> None:
        self.config = config
        self.speed = float(config.speed if speed is None else speed)
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, got {self.speed!r}")
        indices = list(range(config.vehicles)) if vehicle_indices is None else list(vehicle_indices)
        boot_unix = clock.wall_time()
        self.runtimes: list[VehicleRuntime] = []
        try:
            for i in indices:
                self.runtimes.append(VehicleRuntime(config, i, boot_unix_s=boot_unix))
        except OSError:
            self.close()
            raise
        self._selector = selectors.DefaultSelector()
        for rt in self.runtimes:
            for link in rt.links:
                self._selector.register(link.sock, selectors.EVENT_READ, (rt, link))
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = RunStats()
        self.error: BaseException | None = None

    # -- lifecycle -----------------------------------------------------------------------------
    def start(self) -> Self:
        """Run the loop on a daemon thread; returns at once (sockets are already bound)."""
        self._thread = threading.Thread(target=self._run_guarded, name="sim", daemon=True)
        self._thread.start()
        return self

    def _run_guarded(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # reported by stop(); a thread cannot raise to its owner
            self.error = exc
            log.exception("simulator loop died")

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self.close()
        if self.error is not None:
            raise RuntimeError("the simulator loop failed") from self.error

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop.set()

    def close(self) -> None:
        for rt in self.runtimes:
            rt.close()
        sel = getattr(self, "_selector", None)
        if sel is not None:
            try:
                sel.close()
            except (OSError, RuntimeError):
                pass

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- the loop ------------------------------------------------------------------------------
    def run(self, duration_wall_s: float | None = None) -> RunStats:
        """Run until :meth:`request_stop` (or ``duration_wall_s`` of wall time)."""
        speed = self.speed
        rts = self.runtimes
        sel = self._selector
        mono = clock.MonotonicClock().now  # wall seconds (speed 1)
        wall0 = mono()
        offset = 0.0  # simulated seconds given up when the machine could not keep up
        stop = self._stop
        end = math.inf if duration_wall_s is None else wall0 + duration_wall_s
        while not stop.is_set():
            now_w = mono()
            if now_w >= end:
                break
            target = (now_w - wall0) * speed - offset
            behind = False
            for rt in rts:
                t = rt.time_s
                if target - t > MAX_LAG_S:
                    offset += target - t - MAX_LAG_S
                    target = t + MAX_LAG_S
                    self.stats.slips += 1
                goal = min(target, t + MAX_CHUNK_S)
                rt.advance_to(goal)
                if goal < target:
                    behind = True
            if behind:
                timeout = 0.0
            else:
                nxt = min((rt.next_event_s() for rt in rts), default=math.inf)
                timeout = max(0.0, min(MAX_SLEEP_S, (nxt - target) / speed))
            for key, _ in sel.select(timeout):
                rt, link = key.data
                # bring the vehicle to "now" first so the message is handled at the right time
                now_target = (mono() - wall0) * speed - offset
                rt.advance_to(min(now_target, rt.time_s + MAX_CHUNK_S))
                rt.receive(link)
        self.stats.wall_s = mono() - wall0
        self.stats.sim_s = min((rt.time_s for rt in rts), default=0.0)
        self.stats.per_vehicle = [rt.summary() for rt in rts]
        for v in self.stats.per_vehicle:
            dropped = {k: n for k, n in v["counters"].items() if k not in _RX_OK}
            log.info(
                "vehicle %d: stopped at t=%.2f s in %s (%s); received %d messages, dropped or ignored %s",
                v["system_id"],
                v["time_s"],
                v["mode"],
                "armed" if v["armed"] else "disarmed",
                v["counters"].get("rx_messages", 0),
                dropped or "none",
            )
        return self.stats


# ------------------------------------------------------------------------------------------------
# banner, processes


def banner(config: SimConfig, speed: float) -> str:
    n = config.vehicles
    head = (
        f"sim: {n} vehicle{'s' if n != 1 else ''}, speed {speed:g}x, seed {config.seed}, "
        f"physics {config.physics_hz:g} Hz"
    )
    parts = [head]
    for lc in (config.onboard, config.gcs):
        if not lc.enabled:
            continue
        if n == 1:
            parts.append(f"{lc.name} udp {config.host}:{lc.bind_port} -> {lc.send_port}")
        else:
            parts.append(
                f"{lc.name} udp {config.host}:{lc.bind_port}..{lc.bind_port + n - 1} -> "
                f"{lc.send_port}..{lc.send_port + n - 1}"
            )
    parts.append(f"system ids 1..{n}" if n > 1 else "system id 1")
    return "; ".join(parts)


def default_processes(vehicles: int) -> int:
    return max(1, min(vehicles, os.cpu_count() or 1))


def _worker(config: SimConfig, indices: list[int], speed: float, log_level: int) -> None:
    logging.basicConfig(level=log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    server = SimServer(config, vehicle_indices=indices, speed=speed)
    signal.signal(signal.SIGTERM, lambda *_: server.request_stop())
    signal.signal(signal.SIGINT, lambda *_: server.request_stop())
    try:
        server.run()
    finally:
        server.close()


def run_processes(config: SimConfig, speed: float, processes: int, stop: threading.Event) -> int:
    """Run the vehicles spread over ``processes`` worker processes until ``stop`` is set."""
    ctx = multiprocessing.get_context("spawn")
    chunks = [list(range(config.vehicles))[k::processes] for k in range(processes)]
    level = logging.getLogger().getEffectiveLevel()
    procs = [
        ctx.Process(target=_worker, args=(config, c, speed, level), name=f"sim-worker-{k}")
        for k, c in enumerate(chunks)
        if c
    ]
    for p in procs:
        p.start()
    rc = 0
    try:
        while not stop.is_set():
            if any(not p.is_alive() for p in procs):
                rc = 1 if any(p.exitcode not in (0, None) for p in procs) else 0
                break
            stop.wait(0.2)
    finally:
        for p in procs:
            if p.is_alive() and p.pid is not None:
                os.kill(p.pid, signal.SIGTERM)
        for p in procs:
            p.join(5.0)
            if p.is_alive():
                p.kill()
                p.join(1.0)
    return rc


def start_subprocess(args: Sequence[str], **popen: Any) -> subprocess.Popen[bytes]:
    """Start ``python -m sim ARGS`` with this interpreter (stop it with SIGTERM or SIGINT)."""
    return subprocess.Popen([sys.executable, "-m", "sim", *args], **popen)
