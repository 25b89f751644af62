"""The planner's plan links, signed per vehicle (``etmav planner --plan-key NAME=FILE``), against
a second process that holds one vehicle's plan key and attacks over loopback: it reports as the
other vehicle, reports the other vehicle's state under its own id, replays a genuine frame,
sends unsigned frames and frames of a system the planner has no key for. None is accepted; the
genuine reports of both vehicles are, each answered with a plan signed with that vehicle's own
key, which the other vehicle's key does not verify."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from etmav.control.controller import EventReport
from etmav.core.clock import MonotonicClock
from etmav.core.daemon_config import DaemonConfig
from etmav.mav.signing import derive_key, write_key
from etmav.scheduler.messages import GainBook, PlanDecodeError, PlanLinkCodec, ReportMessage
from etmav.scheduler.remote_link import EXECUTOR_COMPONENT_ID
from etmav.tools.planner import plan_keys
from etmav.tools.planner_server import PlannerServer
from tests.conditions import wait_for

pytestmark = pytest.mark.sitl

SECRET = bytes(range(1, 33))
NAMES = {1: "left", 2: "right"}
#: What the attacker sends, and the reason the planner refuses each (its frames' count).
ATTACKS = {
    "as_right": "bad_signature",  # right's system id, signed with left's key
    "for_right": "not_its_own",  # left's system id and key, right's vehicle in the report
    "replay": "replayed",  # left's genuine frame again (taken off the air)
    "unsigned": "unsigned",
    "stranger": "unknown_vehicle",  # a system id the planner has no key for
}
PER_ATTACK = 200

ATTACKER = str(Path(__file__).with_name("plan_attacker.py"))


def _keys(tmp: Path) -> dict[str, Path]:
    out = {}
    for name in NAMES.values():
        out[name] = tmp / f"{name}.plan.key"
        write_key(out[name], derive_key(SECRET, name, role="plan"))
    return out


def _client(key_file: Path, sysid: int) -> PlanLinkCodec:
    from etmav.mav.signing import read_key

    gains = GainBook.for_controller(DaemonConfig().controller)
    key = read_key(key_file, "key")
    return PlanLinkCodec(
        gains, sysid, EXECUTOR_COMPONENT_ID, key=key, link_id=1, now_unix_s=time.time()
    )


def test_only_each_vehicles_own_signed_reports_reach_the_planner(tmp_path: Path) -> None:
    keys = _keys(tmp_path)
    signing = plan_keys([f"{n}={p}" for n, p in keys.items()], NAMES)
    server = PlannerServer(
        DaemonConfig(),
        "udpin:127.0.0.1:0",
        MonotonicClock(),
        tmp_path / "planner",
        signing=signing,
        names=NAMES,
    )
    left, right = _client(keys["left"], 1), _client(keys["right"], 2)
    socks = {v: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for v in (1, 2)}
    for s in socks.values():
        s.bind(("127.0.0.1", 0))
        s.settimeout(5.0)
    report = EventReport(0, 1.0, (0.5, 0.0, 0.0), "delta")
    try:
        first = {v: c.pack(ReportMessage(v, 0, report)) for v, c in ((1, left), (2, right))}
        for sysid, frame in first.items():  # both vehicles first: their addresses are learned
            socks[sysid].sendto(frame, ("127.0.0.1", server.port))
        wait_for(lambda: server.step() or len(server.vehicles) == 2, 10.0, "both vehicles known")
        args = [str(server.port), str(keys["left"]), str(PER_ATTACK), first[1].hex()]
        attacker = subprocess.Popen(
            [sys.executable, ATTACKER, *args],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            total = len(ATTACKS) * PER_ATTACK
            wait_for(
                lambda: server.step() or sum(server.rejected.values()) >= total,
                timeout_s=60.0,
                what="the attacker's frames refused",
            )
            assert attacker.wait(30) == 0
        finally:
            attacker.kill()
            attacker.wait()
        assert dict(server.rejected) == {reason: PER_ATTACK for reason in ATTACKS.values()}
        for sysid, codec in ((1, left), (2, right)):  # genuine reports still go through
            frame = codec.pack(ReportMessage(sysid, 1, report))
            socks[sysid].sendto(frame, ("127.0.0.1", server.port))
        plans: dict[int, list[bytes]] = {1: [], 2: []}
        wait_for(
            lambda: server.step() or _drain(socks, plans) >= 4,
            timeout_s=10.0,
            what="two plans for each vehicle",
        )
        assert dict(server.rejected) == {reason: PER_ATTACK for reason in ATTACKS.values()}
        for sysid, codec, other in ((1, left, right), (2, right, left)):
            assert len(plans[sysid]) == 2
            for frame in plans[sysid]:
                assert codec.unpack(frame).vehicle == sysid  # signed with its own key
                with pytest.raises(PlanDecodeError, match="bad_signature"):
                    other.unpack(frame)  # a plan for one vehicle fails at the other
        assert {v: server.vehicles[v].address[1] for v in (1, 2)} == {
            v: s.getsockname()[1] for v, s in socks.items()
        }
    finally:
        server.close()
        for s in socks.values():
            s.close()


def _drain(socks: dict[int, socket.socket], plans: dict[int, list[bytes]]) -> int:
    for sysid, s in socks.items():
        s.setblocking(False)
        try:
            while True:
                plans[sysid].append(s.recv(4096))
        except BlockingIOError:
            pass
    return sum(len(p) for p in plans.values())


def test_plan_keys_name_a_bad_option_value(tmp_path: Path) -> None:
    from etmav.core.errors import ConfigError

    keys = _keys(tmp_path)
    with pytest.raises(ConfigError, match="must be NAME=FILE"):
        plan_keys(["left"], NAMES)
    with pytest.raises(ConfigError, match="'middle' is no vehicle of the scenario"):
        plan_keys([f"middle={keys['left']}"], NAMES)
    with pytest.raises(ConfigError, match="'left' given twice"):
        plan_keys([f"left={keys['left']}"] * 2, NAMES)
    assert plan_keys([], NAMES) is None
