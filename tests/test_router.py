"""The daemon behind a MAVLink router: MAVProxy (PyPI ``mavproxy``, run non-interactively) holds
the simulator's onboard link (``--master``) and routes it to the daemon and to a second client
(``--out`` twice), a ground station that sends heartbeats, parameter requests and reads, TIMESYNC
requests and commands of its own (SET_MESSAGE_INTERVAL, GET_MESSAGE_INTERVAL, REQUEST_MESSAGE,
GET_HOME_POSITION: the ids the daemon's own commands use among them). The daemon shares the link
with all of it: the docking within 3 cm, no failsafe, and its log names what it ignored (the
COMMAND_ACKs and TIMESYNC replies addressed to the other client), while the other client got
its answers (so the meddling really crossed the router)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import pytest
import yaml
from pymavlink import mavutil

from etmav.core.ports import reserve_offset
from etmav.core.scenario import load_scenario
from etmav.tools.sitl_run import sim_config

pytestmark = [pytest.mark.sitl]

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"
#: the vehicles' own pace: MAVProxy forwards every frame in Python, and at twice the pace, beside
#: another test's flight on 2 cores, it lost half of them (measured)
SPEED = 1.0
GCS = (250, 190)  # the other client: a ground station's component id, a system id of its own
OWN = (1, 191)  # the daemon: the vehicle's system id and MAV_COMP_ID_ONBOARD_COMPUTER
#: COMMAND_LONGs of the other client, in turn (SET_MESSAGE_INTERVAL of a stream the daemon turns
#: off: VFR_HUD, so that the shared link's rates the daemon needs stay its own)
COMMANDS = (
    (511, (74.0, 1e6, 0, 0, 0, 0, 0)),  # SET_MESSAGE_INTERVAL VFR_HUD 1 Hz
    (510, (32.0, 0, 0, 0, 0, 0, 0)),  # GET_MESSAGE_INTERVAL LOCAL_POSITION_NED
    (512, (148.0, 0, 0, 0, 0, 0, 0)),  # REQUEST_MESSAGE AUTOPILOT_VERSION
    (410, (0.0, 0, 0, 0, 0, 0, 0)),  # GET_HOME_POSITION
)


class GroundStation:
    """The second client behind the router: its own heartbeats, parameters, commands."""

    def __init__(self, port: int) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=GCS[0],
            source_component=GCS[1],
            dialect="common",
        )
        self.acks: dict[int, int] = {}
        self.params: set[str] = set()
        self.timesync_replies = 0
        self._next = 0.0
        self._k = 0

    def meddle(self) -> None:
        """Answer what came in; every 0.1 s one more request of its own (a heartbeat each s)."""
        while (m := self.conn.recv_match(blocking=False)) is not None:
            kind = m.get_type()
            if kind == "COMMAND_ACK" and (m.target_system, m.target_component) == GCS:
                self.acks[m.command] = self.acks.get(m.command, 0) + 1
            elif kind == "PARAM_VALUE":
                self.params.add(m.param_id)
            elif kind == "TIMESYNC" and m.tc1 != 0:
                self.timesync_replies += 1
        now = time.monotonic()
        if now < self._next:
            return
        self._next = now + 0.1
        mav, k = self.conn.mav, self._k
        self._k += 1
        if k % 10 == 0:
            mav.heartbeat_send(6, 8, 0, 0, 4)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        if k % 30 == 0:
            mav.param_request_list_send(1, 1)
        elif k % 3 == 0:
            name = (b"MPC_THR_HOVER", b"COM_OF_LOSS_T")[k % 2]
            mav.param_request_read_send(1, 1, name, -1)
        elif k % 3 == 1:
            mav.timesync_send(0, int(now * 1e9))
        else:
            command, params = COMMANDS[k % len(COMMANDS)]
            mav.command_long_send(1, 1, command, 0, *params)

    def close(self) -> None:
        self.conn.close()


class RoutedFlight:
    """Simulator -> MAVProxy -> (daemon, ground station), one vehicle of the docking."""

    def __init__(self, tmp: Path) -> None:
        self.out = tmp
        self._logs: list[IO[bytes]] = []
        self._ports = reserve_offset(3)  # 14540+K MAVProxy's master, +1 the daemon, +2 the GCS
        k = self._ports.offset
        scenario = load_scenario(DOCKING).with_seed(5)
        scenario = type(scenario)(**{**scenario.__dict__, "vehicles": scenario.vehicles[:1]})
        self.name = scenario.vehicles[0].name
        (tmp / "sim.yaml").write_text(
            yaml.safe_dump(sim_config(scenario, speed=SPEED, ideal_rates=False))
        )
        # MAVProxy forwards every frame in Python: on a loaded 2-core machine its hop alone has
        # added 150 ms one way (the latency failsafe in the prestream, measured in a CI run);
        # the meddling is this test's subject, so its daemon tolerates 0.3 s
        doc = yaml.safe_load(DOCKING.read_text())
        doc["failsafes"]["max_latency_s"] = 0.3
        config = tmp / "docking.yaml"
        config.write_text(yaml.safe_dump(doc))
        self.procs: list[subprocess.Popen[bytes]] = []
        self.daemon = self._start(
            "daemon.out",
            [sys.executable, "-m", "etmav", "fly", "--connect", f"udpin:127.0.0.1:{14541 + k}"]
            + ["--system-id", "1", "--source-system", str(OWN[0])]
            + ["--source-component", str(OWN[1]), "--config", str(config)]
            + ["--vehicle", self.name, "--out", str(tmp), "--speed", str(SPEED), "--seed", "5"]
            + ["--duration", "12", "--verbose"],
        )
        self.gcs = GroundStation(14542 + k)
        self._start(
            "mavproxy.out",
            ["mavproxy.py", f"--master=udpin:127.0.0.1:{14540 + k}"]
            + [f"--out=udpout:127.0.0.1:{14541 + k}", f"--out=udpout:127.0.0.1:{14542 + k}"]
            + ["--daemon", "--streamrate=-1", f"--state-basedir={tmp}"]
            + [f"--logfile={tmp / 'mavproxy.tlog'}"],
        )
        self._start(
            "sim.out",
            [sys.executable, "-m", "sim", "--config", str(tmp / "sim.yaml"), "--no-gcs"]
            + ["--port-offset", str(k), "--log-level", "WARNING"],
        )

    def _start(self, log: str, cmd: list[str]) -> subprocess.Popen[bytes]:
        f = open(self.out / log, "wb")  # noqa: SIM115 - closed in close()
        self._logs.append(f)
        p = subprocess.Popen(cmd, cwd=REPO, stdout=f, stderr=subprocess.STDOUT)
        self.procs.append(p)
        return p

    def fly(self, timeout_s: float) -> tuple[int, dict[str, Any]]:
        """Meddle until the daemon is done; its exit code and result."""
        end = time.monotonic() + timeout_s
        while self.daemon.poll() is None:
            assert time.monotonic() < end, "the daemon did not finish"
            self.gcs.meddle()
            time.sleep(0.01)  # the ground station's own pace, not a synchronisation
        return self.daemon.returncode, json.loads((self.out / f"{self.name}.json").read_text())

    def log(self) -> str:
        return (self.out / "daemon.out").read_text(errors="replace")

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.gcs.close()
        for f in self._logs:
            f.close()
        self._ports.close()


@pytest.fixture
def routed(tmp_path: Path) -> Iterator[RoutedFlight]:
    if shutil.which("mavproxy.py") is None:
        pytest.fail("MAVProxy is part of the test extra: pip install -e '.[test]'")
    f = RoutedFlight(tmp_path)
    try:
        yield f
    finally:
        f.close()


def test_docking_behind_mavproxy_with_a_meddling_ground_station(routed: RoutedFlight) -> None:
    code, res = routed.fly(timeout_s=120)
    log = routed.log()
    assert code == 0, log[-4000:]
    assert res["failsafes"] == [] and res["final_t_s"] >= 12.0 - 1e-6
    assert res["final_position_error_m"] < 0.03 and res["final_speed_m_s"] < 0.03
    gcs = routed.gcs
    # the meddling crossed the router: the other client was answered, by command id
    assert {511, 510, 512, 410} <= set(gcs.acks), gcs.acks
    assert {"MPC_THR_HOVER", "COM_OF_LOSS_T"} <= gcs.params and gcs.timesync_replies > 0
    # ... and the daemon saw the answers meant for it and ignored them, by name
    acks_for_others = "ignored COMMAND_ACK from 1/1: addressed to 250/190"
    assert acks_for_others in log
    assert "ignored TIMESYNC from 1/1: a reply to someone else's request" in log
    assert ": failsafe " not in log
    brief = json.loads(log.strip().splitlines()[-1])
    assert brief["ignored"] >= sum(gcs.acks.values()) // 2  # (some were answered before it ran)
    # it spoke with its own ids, and the autopilot answered them
    tlog = mavutil.mavlink_connection(str(routed.out / f"{routed.name}.tlog"), dialect="common")
    own = 0
    while (m := tlog.recv_match()) is not None:
        if (m.get_srcSystem(), m.get_srcComponent()) == OWN:
            own += 1
        if m.get_type() == "COMMAND_ACK" and (m.target_system, m.target_component) == OWN:
            assert m.result == 0, m
    assert own > 500
