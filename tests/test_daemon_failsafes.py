"""The daemon's failsafe paths without sockets: a fake link records what would go on the wire.

- a non-finite setpoint (a NaN plan) is never sent: counted, and three in a row command HOLD;
- an over-limit one is clipped into the limits before it is sent (the clip is counted);
- the heartbeat lost: the stream stops, HOLD is commanded, exit 1;
- no autopilot at all: a clear message and exit 1, from the command line too.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink

from etmav.companion.daemon import Daemon, DaemonConfig, DaemonTarget
from etmav.core.clock import ManualClock
from etmav.mav import wire
from etmav.mav.link import LinkCounters
from etmav.mav.session import custom_mode_of

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"


class FakeLink:
    """What the daemon needs of a :class:`etmav.mav.link.Link`; every frame sent is kept."""

    url = "fake:"

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=191)
        self.counters = LinkCounters()
        self.frames: list[bytes] = []
        self.tlog = None

    def send(self, msg: Any) -> None:
        self.frames.append(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256

    def send_values(self, spec: wire.MessageSpec, values: tuple[Any, ...]) -> None:
        self.frames.append(wire.encode_v2(spec, values, self.mav.seq, 245, 191))
        self.mav.seq = (self.mav.seq + 1) % 256

    def wait(self, timeout_s: float) -> bool:
        return False

    def recv_one(self) -> list[Any] | None:
        return None

    def decoded(self) -> list[Any]:
        rx = mavlink.MAVLink(None)
        return [rx.parse_buffer(f)[0] for f in self.frames]

    def setpoints(self) -> list[Any]:
        return [m for m in self.decoded() if m.get_type() == "SET_ATTITUDE_TARGET"]

    def mode_commands(self) -> list[tuple[int, int]]:
        return [
            (int(m.param2), int(m.param3))
            for m in self.decoded()
            if m.get_type() == "COMMAND_LONG" and m.command == 176
        ]


def _flying_daemon() -> tuple[Daemon, FakeLink, ManualClock]:
    """A daemon in OFFBOARD, flying, with a fresh estimate: the state after engaging."""
    link = FakeLink()
    clock = ManualClock(10.0)
    d = Daemon(
        DaemonConfig(hover_thrust=0.5),
        DaemonTarget("t", (0.0, 0.0, -3.0), duration_s=100.0),
        link,  # type: ignore[arg-type]
        clock,
    )
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    hb = rx.parse_buffer(ap.heartbeat_encode(2, 12, 157, custom_mode_of("OFFBOARD"), 4).pack(ap))
    d.session.on_message(hb[0], clock.now())
    d._make_estimator()
    est = d.estimator
    assert est is not None
    est.on_position(1.0, clock.now(), (0.0, 0.0, -3.0), (0.0, 0.0, 0.0))
    est.on_attitude(1.0, clock.now(), (1.0, 0.0, 0.0, 0.0))
    d._yaw_ref = 0.0
    d._streaming = True
    d._start_scenario(clock.now())
    assert d.phase == "flying"
    return d, link, clock


def test_a_nan_plan_never_reaches_the_wire_and_three_in_a_row_hold() -> None:
    d, link, clock = _flying_daemon()
    assert d._send_setpoint(clock.now())  # a sane plan: sent
    assert len(link.setpoints()) == 1
    nan = (math.nan, math.nan, math.nan, math.nan)
    d._reference = lambda t: [nan, nan, nan]  # type: ignore[method-assign]
    for k in range(3):
        clock.advance(0.02)
        assert not d._send_setpoint(clock.now())
        assert d.setpoints_rejected == k + 1
    sps = link.setpoints()
    assert len(sps) == 1 and d.setpoints_sent == 1
    for m in sps:
        values = (*m.q, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)
        assert all(math.isfinite(v) for v in values)
    # the configured reaction: HOLD, the stream stopped, exit 1
    assert d.phase == "failed" and d.exit_code == 1
    assert [f["kind"] for f in d.failsafes] == ["bad_setpoint"]
    assert link.mode_commands() == [(4, 3)]
    assert not d._streaming
    n = len(link.frames)
    clock.advance(0.5)
    d.iterate()  # nothing more is streamed (the HOLD may be retried)
    assert len(link.setpoints()) == 1 and len(link.frames) >= n


def test_an_over_limit_plan_is_clipped_into_the_limits_and_counted() -> None:
    d, link, clock = _flying_daemon()
    huge = (0.0, 0.0, 50.0, 1e4)  # 5 g sideways, an enormous jerk
    d._reference = lambda t: [huge, huge, (0.0, 0.0, 0.0, 0.0)]  # type: ignore[method-assign]
    assert d._send_setpoint(clock.now())
    (m,) = link.setpoints()
    lim = d.cfg.limits
    assert abs(m.body_roll_rate) <= lim.max_roll_pitch_rate_rad_s + 1e-6
    assert abs(m.body_pitch_rate) <= lim.max_roll_pitch_rate_rad_s + 1e-6
    assert lim.thrust_norm_min <= m.thrust <= lim.thrust_norm_max
    clips = d.transform.clip_counts  # type: ignore[union-attr]
    assert clips["tilt"] == 1 and clips["roll_rate"] + clips["pitch_rate"] >= 1


def test_heartbeat_lost_stops_the_stream_and_holds() -> None:
    d, link, clock = _flying_daemon()
    d.iterate()
    assert link.setpoints()
    # telemetry keeps coming, the heartbeat does not
    for _ in range(int(3.2 / 0.02)):
        clock.advance(0.02)
        t = clock.now() - 9.0
        d.estimator.on_position(t, clock.now(), (0.0, 0.0, -3.0), (0.0, 0.0, 0.0))  # type: ignore[union-attr]
        d.estimator.on_attitude(t, clock.now(), (1.0, 0.0, 0.0, 0.0))  # type: ignore[union-attr]
        d.iterate()
        if d.phase == "failed":
            break
    assert [f["kind"] for f in d.failsafes] == ["heartbeat_lost"]
    assert d.exit_code == 1 and not d._streaming
    assert link.mode_commands()[-1] == (4, 3)
    n = len(link.setpoints())
    for _ in range(20):
        clock.advance(0.02)
        d.iterate()
    assert len(link.setpoints()) == n


def test_no_autopilot_fails_with_a_clear_message() -> None:
    link = FakeLink()
    clock = ManualClock(0.0)
    d = Daemon(
        DaemonConfig(hover_thrust=0.5, connect_timeout_s=0.5),
        DaemonTarget("t", (0.0, 0.0, -3.0)),
        link,  # type: ignore[arg-type]
        clock,
    )
    while not d.finished:
        clock.advance(0.05)
        d.iterate()
    assert d.exit_code == 1 and [f["kind"] for f in d.failsafes] == ["no_autopilot"]
    assert "no PX4 heartbeat" in d.message and "0.5 s" in d.message
    assert not link.setpoints() and not link.mode_commands()


@pytest.mark.sitl
def test_cli_without_an_autopilot_exits_1_and_says_so(tmp_path: Path) -> None:
    data = yaml.safe_load(DOCKING.read_text())
    data.setdefault("session", {})["connect_timeout_s"] = 0.5
    cfg = tmp_path / "quick.yaml"
    cfg.write_text(yaml.safe_dump(data))
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    url = f"udpin:127.0.0.1:{port}"
    proc = subprocess.run(
        [sys.executable, "-m", "etmav", "fly", "--connect", url, "--config", str(cfg)]
        + ["--out", str(tmp_path)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 1
    assert "no PX4 heartbeat" in proc.stderr and url in proc.stderr
    brief = json.loads(proc.stdout.strip().splitlines()[-1])
    assert brief["failsafes"] == ["no_autopilot"]
    assert brief["final_position_error_m"] is None  # valid JSON: null, never NaN


class _Timesync:
    def __init__(self, tc1_s: float, ts1: int) -> None:
        self.tc1 = round(tc1_s * 1e9)
        self.ts1 = ts1

    def get_type(self) -> str:
        return "TIMESYNC"

    def get_srcSystem(self) -> int:
        return 1


def test_timesync_disagreeing_with_the_time_stamps_raises_an_alarm() -> None:
    d, _link, clock = _flying_daemon()  # samples: vehicle 1.0 s received at local 10.0 s
    for shift, alarms in ((0.0, 0), (0.5, 1), (0.6, 1), (0.0, 1), (0.4, 2)):
        sent = clock.now()
        ts1 = int(sent * 1e9)
        d._timesync_sent[ts1] = sent
        clock.advance(0.002)  # a 2 ms round trip
        # the samples say vehicle = local - 9 s; TIMESYNC's clock is off by ``shift``
        remote = 0.5 * (sent + clock.now()) - 9.0 - shift
        d._on_message(_Timesync(remote, ts1), clock.now(), 0.0)
        assert len(d.time_alarms) == alarms, shift
    assert d.time_alarms[0]["disagreement_s"] == pytest.approx(-0.5, abs=1e-6)
    assert d.result()["timesync"]["alarms"] == d.time_alarms
    assert d.phase == "flying"  # an alarm, not a failsafe
