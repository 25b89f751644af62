"""Fixtures that start the simulator on loopback ports and talk to it with pymavlink.

Ports: every simulator gets a PX4-style port offset held by :func:`etmav.core.ports.reserve_offset`
(a flock, kept until the test ends), so no two tests or etmav processes pick the same ports and
nothing is probed and released.

``sim_process(...)`` runs ``python -m sim`` as a child process (robust: the test's own Python
work cannot starve the simulator of the GIL); the in-process API (``SimServer(...).start()``) is
used where a test needs to look inside.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from etmav.core.ports import PortReservation, reserve_offset
from sim.config import GCS_SEND_PORT, ONBOARD_SEND_PORT
from sim.processes import start_subprocess

REPO = Path(__file__).resolve().parents[2]
GCS_SYSID, GCS_COMPID = 245, 190  # MAVSDK's ground-station identity
NAN = math.nan

# PX4's "onboard" profile (its mavlink module's defaults), plus the simulated GNSS at 5 Hz and
# the fixed 1 Hz heartbeat
ONBOARD_HZ = {
    "ATTITUDE": 100,
    "ATTITUDE_QUATERNION": 50,
    "HIGHRES_IMU": 50,
    "GLOBAL_POSITION_INT": 50,
    "LOCAL_POSITION_NED": 30,
    "ODOMETRY": 30,
    "ALTITUDE": 10,
    "ATTITUDE_TARGET": 10,
    "VFR_HUD": 10,
    "TIMESYNC": 10,
    "EXTENDED_SYS_STATE": 5,
    "SYS_STATUS": 5,
    "GPS_RAW_INT": 5,
    "SYSTEM_TIME": 1,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "MISSION_CURRENT": 1,
    "HEARTBEAT": 1,
}


GCS_HZ = {
    "ATTITUDE": 15,
    "GLOBAL_POSITION_INT": 5,
    "VFR_HUD": 4,
    "ATTITUDE_TARGET": 2,
    "LOCAL_POSITION_NED": 1,
    "ALTITUDE": 1,
    "TIMESYNC": 10,
    "EXTENDED_SYS_STATE": 1,
    "SYS_STATUS": 1,
    "GPS_RAW_INT": 1,
    "SYSTEM_TIME": 1,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "MISSION_CURRENT": 1,
    "HEARTBEAT": 1,
    "ATTITUDE_QUATERNION": 0,
    "HIGHRES_IMU": 0,
    "ODOMETRY": 0,
}


@dataclass
class SimProcess:
    """A running ``python -m sim``; ports of vehicle i are the PX4 SITL ones + offset + i."""

    proc: subprocess.Popen[bytes]
    offset: int
    vehicles: int
    speed: float
    log_path: Path
    clients: list[Any] = field(default_factory=list)

    def onboard_port(self, i: int = 0) -> int:
        """The port a client listens on for vehicle i's onboard link (14540 + i in SITL)."""
        return ONBOARD_SEND_PORT + self.offset + i

    def gcs_port(self, i: int = 0) -> int:
        return GCS_SEND_PORT + self.offset + i

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def stop(self) -> int:
        for c in self.clients:
            with contextlib.suppress(OSError):
                c.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def client(self, port: int | None = None, *, wait_heartbeat: bool = True) -> MavClient:
        c = MavClient(port if port is not None else self.onboard_port(), self)
        self.clients.append(c)
        if wait_heartbeat:
            c.wait_heartbeat()
        return c


class MavClient:
    """A pymavlink client that listens where the simulator sends (udpin) and answers from there."""

    def __init__(self, port: int, sim: SimProcess | None = None) -> None:
        self.sim = sim
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="common",
        )
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.mav = self.conn.mav
        self.target_system = 1
        self.last_time_boot_ms = 0

    def close(self) -> None:
        self.conn.close()

    def recv(self, timeout: float = 1.0) -> Any:
        msg = self.conn.recv_match(blocking=True, timeout=timeout)
        if msg is not None and msg.get_type() != "BAD_DATA":
            tb = getattr(msg, "time_boot_ms", None)
            if tb is not None and msg.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
                self.last_time_boot_ms = tb
        return msg

    def wait(
        self, pred: Callable[[Any], bool] | str, timeout: float = 10.0, *, what: str = ""
    ) -> Any:
        """The first message satisfying ``pred`` (or of that type) within ``timeout`` wall s."""
        if isinstance(pred, str):
            name = pred

            def pred(m: Any) -> bool:
                return bool(m.get_type() == name)

            what = what or name
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            msg = self.recv(timeout=max(0.01, end - time.monotonic()))
            if msg is not None and msg.get_type() != "BAD_DATA" and pred(msg):
                return msg
        log = self.sim.log_text()[-3000:] if self.sim else ""
        raise AssertionError(f"timed out waiting for {what or pred}\nsimulator log:\n{log}")

    def wait_heartbeat(self, timeout: float = 15.0) -> Any:
        hb = self.wait(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1, timeout)
        self.target_system = hb.get_srcSystem()
        return hb

    # -- sending ---------------------------------------------------------------------------------
    def command(
        self,
        command: int,
        *params: float,
        target_system: int | None = None,
        target_component: int = 1,
    ) -> None:
        p = list(params) + [NAN] * (7 - len(params))
        self.mav.command_long_send(
            self.target_system if target_system is None else target_system,
            target_component,
            command,
            0,
            *p,
        )

    def command_ack(self, command: int, *params: float, timeout: float = 5.0, **kw: Any) -> Any:
        """Send a COMMAND_LONG and return its COMMAND_ACK."""
        self.command(command, *params, **kw)
        return self.wait(
            lambda m: m.get_type() == "COMMAND_ACK" and m.command == command,
            timeout,
            what=f"COMMAND_ACK {command}",
        )

    def set_mode(self, main: int, sub: int = 0) -> Any:
        return self.command_ack(176, 1, main, sub)

    def arm(self) -> Any:
        return self.command_ack(400, 1, 0)

    def disarm(self, force: bool = False) -> Any:
        return self.command_ack(400, 0, 21196 if force else 0)

    def setpoint_rates(
        self,
        rates: tuple[float, float, float],
        thrust: float,
        type_mask: int = 128,
        q: tuple[float, ...] = (1, 0, 0, 0),
    ) -> None:
        self.mav.set_attitude_target_send(
            0, self.target_system, 1, type_mask, list(q), rates[0], rates[1], rates[2], thrust
        )


@pytest.fixture
def sim_process(tmp_path: Path) -> Iterator[Callable[..., SimProcess]]:
    """``sim_process(vehicles=1, speed=10, args=[...])`` starts a simulator; all stop at the
    test's end."""
    started: list[SimProcess] = []
    held: list[PortReservation] = []

    def start(vehicles: int = 1, speed: float = 10.0, args: list[str] | None = None) -> SimProcess:
        reservation = reserve_offset(vehicles)
        held.append(reservation)
        offset = reservation.offset
        log_path = tmp_path / f"sim{len(started)}.log"
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        argv = [
            "--vehicles",
            str(vehicles),
            "--speed",
            str(speed),
            "--port-offset",
            str(offset),
            "--seed",
            "1",
            *(args or []),
        ]
        with open(log_path, "wb") as log:
            proc = start_subprocess(argv, stdout=log, stderr=subprocess.STDOUT, cwd=REPO, env=env)
        sp = SimProcess(proc, offset, vehicles, speed, log_path)
        started.append(sp)
        return sp

    yield start
    for sp in started:
        sp.stop()
    for r in held:
        r.close()


def pack(msg: Any, seq: int = 0, sysid: int = GCS_SYSID, compid: int = GCS_COMPID) -> bytes:
    """A message as MAVLink 2 bytes from pymavlink (the reference encoder)."""
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return bytes(msg.pack(mav))
