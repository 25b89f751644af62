"""The daemon's link: the lean codec against pymavlink byte for byte, datagram splitting (hot
messages decoded, unwanted ones only logged, bad checksums counted), kernel arrival stamps."""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from etmav.companion.telemetry import WANTED_IDS
from etmav.mav import wire
from etmav.mav.link import Link
from etmav.mav.tlog import TlogWriter

pytestmark = pytest.mark.sitl  # every test here starts the simulator or binds a socket


def _pair(tmp_path: Path) -> tuple[Link, socket.socket, mavlink.MAVLink]:
    link = Link(
        "udpin:127.0.0.1:0",
        tlog=TlogWriter(tmp_path / "x.tlog"),
        wanted_ids=WANTED_IDS,
    )
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.connect(("127.0.0.1", link.local_port))
    return link, tx, mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def _recv(link: Link) -> list[object]:
    assert link.wait(2.0)
    msgs = link.recv_one()
    assert msgs is not None
    return msgs


def test_datagram_split_decodes_hot_skips_unused_and_logs_all(tmp_path: Path) -> None:
    link, tx, ap = _pair(tmp_path)
    frames = [
        ap.local_position_ned_encode(1234, 1.0, -2.0, -3.5, 0.1, 0.0, -0.2).pack(ap),
        ap.vfr_hud_encode(1.0, 2.0, 90, 50, -3.0, 0.1).pack(ap),  # unused: logged only
        ap.attitude_quaternion_encode(1235, 0.9, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0).pack(ap),
        ap.highres_imu_encode(1236000, 0.1, 0.2, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(ap),
        ap.heartbeat_encode(2, 12, 29, 50593792, 3).pack(ap),  # wanted: pymavlink
    ]
    before = time.time()
    tx.send(b"".join(frames))
    msgs = _recv(link)
    after = time.time()
    pos, att, imu, hb = msgs
    assert isinstance(pos, wire.LocalPositionNed) and isinstance(att, wire.AttitudeQuaternion)
    assert isinstance(imu, wire.HighresImu) and hb.get_type() == "HEARTBEAT"
    ref = mavlink.MAVLink(None)
    for m, f in zip((pos, att, imu), (frames[0], frames[2], frames[3]), strict=True):
        r = ref.parse_buffer(f)[0]
        for name in type(m)._fields[2:]:
            assert getattr(m, name) == getattr(r, name), name
        assert (m.system_id, m.component_id) == (1, 1)
    assert hb.custom_mode == 50593792
    c = link.counters
    assert c.frames_in == 4 and c.wire.lean == 3 and c.skipped_in == 1
    if sys.platform.startswith("linux"):
        assert link.kernel_stamps and link.rx_stamp_s is not None
        assert before - 0.01 <= link.rx_stamp_s <= after + 0.01
    link.close()
    conn = mavutil.mavlink_connection(str(tmp_path / "x.tlog"), dialect="common")
    logged = []
    while (m := conn.recv_match()) is not None:
        logged.append(m.get_type())
    assert logged == [
        "LOCAL_POSITION_NED",
        "VFR_HUD",
        "ATTITUDE_QUATERNION",
        "HIGHRES_IMU",
        "HEARTBEAT",
    ]


def test_bad_checksum_and_truncated_frames_are_counted(tmp_path: Path) -> None:
    link, tx, ap = _pair(tmp_path)
    good = ap.local_position_ned_encode(1, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0).pack(ap)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    tx.send(bytes(bad))
    assert _recv(link) == []
    assert link.counters.wire.bad_crc == 1
    tx.send(good[:-5])  # truncated: dropped (a datagram holds whole frames)
    assert _recv(link) == []
    assert link.counters.wire.truncated == 1
    tx.send(good)
    assert [type(m) for m in _recv(link)] == [wire.LocalPositionNed]
    link.close()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="SO_TIMESTAMPNS is Linux's")
def test_kernel_stamp_counts_the_time_queued(tmp_path: Path) -> None:
    link, tx, ap = _pair(tmp_path)
    tx.send(ap.heartbeat_encode(2, 12, 29, 0, 3).pack(ap))
    time.sleep(0.05)  # the datagram waits in the socket
    _recv(link)
    assert link.rx_stamp_s is not None and time.time() - link.rx_stamp_s >= 0.045
    link.close()


def test_url_carries_the_system_id() -> None:
    from etmav.core.errors import ConfigError
    from etmav.mav.link import parse_url

    ep = parse_url("udpin:127.0.0.1:14541?sysid=2")
    assert (ep.kind, ep.host, ep.port, ep.system_id) == ("udpin", "127.0.0.1", 14541, 2)
    assert parse_url("/dev/ttyACM0:921600?sysid=1").system_id == 1
    assert parse_url("udpin:127.0.0.1:14540").system_id is None
    for bad in ("udpin:127.0.0.1:14540?sysid=x", "udpin:h:1?sysid=0", "udpin:h:1?foo=1"):
        with pytest.raises(ConfigError):
            parse_url(bad)


def test_a_missing_serial_device_is_named(tmp_path: Path) -> None:
    from etmav.core.errors import ProtocolError

    with pytest.raises(ProtocolError, match=r"serial device /dev/ttyETMAV_NONE is missing"):
        Link("/dev/ttyETMAV_NONE:57600")


def test_cli_missing_serial_device_exits_1_and_says_so(tmp_path: Path) -> None:
    import subprocess

    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run(
        [sys.executable, "-m", "etmav", "fly", "--connect", "/dev/ttyETMAV_NONE"]
        + ["--config", str(repo / "configs" / "docking.yaml"), "--out", str(tmp_path)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=repo,
    )
    assert proc.returncode == 1 and "/dev/ttyETMAV_NONE is missing" in proc.stderr


def test_session_heeds_only_the_autopilot_component() -> None:
    from etmav.mav.session import Px4Session, custom_mode_of

    sent: list[object] = []
    s = Px4Session(mavlink.MAVLink(None, srcSystem=245, srcComponent=191), sent.append)
    rx = mavlink.MAVLink(None)
    other = mavlink.MAVLink(None, srcSystem=1, srcComponent=100)  # e.g. a second flight stack
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    hold, posctl = custom_mode_of("HOLD"), custom_mode_of("POSCTL")
    s.on_message(rx.parse_buffer(other.heartbeat_encode(2, 12, 29, posctl, 3).pack(other))[0], 0.0)
    assert s.vehicle is None
    s.on_message(rx.parse_buffer(ap.heartbeat_encode(2, 12, 29, hold, 3).pack(ap))[0], 0.1)
    assert s.vehicle is not None and s.vehicle.component_id == 1 and s.vehicle.mode == "HOLD"
    s.on_message(rx.parse_buffer(other.heartbeat_encode(2, 12, 29, posctl, 3).pack(other))[0], 0.2)
    assert s.vehicle.mode == "HOLD" and s.vehicle.heartbeat_t == 0.1
