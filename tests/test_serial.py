"""Serial links: the URLs each tool writes, the daemon's link on a real pseudo-terminal (frames
split across reads, noise between them, a corrupted frame skipped and counted, sequence gaps
counted, a dead port neither crashes nor spins), the simulator's noisy line (seeded, every
corrupted frame counted), and the docking flown through ptys at 921,600 baud, clean and with 1 %
of the bytes corrupted both ways."""

from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from pymavlink.dialects.v20 import common as mavlink

from etmav.core.errors import ConfigError
from etmav.core.ports import reserve_offset
from etmav.mav import wire
from etmav.mav.link import Link
from etmav.mav.url import parse_url
from sim.mav.serial_link import ByteCorrupter, LineNoise, SerialTransport, open_pty

REPO = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------------------------
# URLs


@pytest.mark.parametrize(
    ("url", "device", "baud"),
    [
        ("/dev/ttyACM0:921600", "/dev/ttyACM0", 921600),
        ("/dev/ttyACM0,921600", "/dev/ttyACM0", 921600),  # MAVProxy's --master, pymavlink tools
        ("serial:/dev/ttyTHS1:921600", "/dev/ttyTHS1", 921600),
        ("serial:///dev/ttyUSB0:57600", "/dev/ttyUSB0", 57600),  # MAVSDK
        ("/dev/ttyAMA0", "/dev/ttyAMA0", 57600),  # PX4's SER_TEL2_BAUD default
        ("COM3:115200", "COM3", 115200),
        (
            "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:921600",
            "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0",
            921600,
        ),
        (
            "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0",
            "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0",
            57600,
        ),
    ],
)
def test_serial_urls_as_each_tool_writes_them(url: str, device: str, baud: int) -> None:
    ep = parse_url(url + "?sysid=3")
    assert (ep.kind, ep.device, ep.baud, ep.system_id) == ("serial", device, baud, 3)


@pytest.mark.parametrize(
    ("url", "rule"),
    [
        ("/dev/ttyACM0,fast", "must be an integer"),
        ("/dev/ttyACM0:0", "must be in 1200..12000000"),
        ("/dev/ttyACM0:99999999", "must be in 1200..12000000"),
        ("serial:", "needs a device"),
        ("serial::57600", "needs a device"),
    ],
)
def test_bad_serial_urls_name_the_rule(url: str, rule: str) -> None:
    with pytest.raises(ConfigError, match=rule) as info:
        parse_url(url)
    assert info.value.path == "--connect"


# ----------------------------------------------------------------------------------------------
# the daemon's link on a pty


@pytest.fixture
def pty_link() -> Iterator[tuple[Link, int]]:
    """The daemon's link on the client end of a pty; the autopilot's end (the master)."""
    master, path = open_pty()
    link = Link(f"{path}:921600", wanted_ids=frozenset({0, 77}))
    try:
        yield link, master
    finally:
        link.close()
        os.close(master)


def _autopilot_frames(n: int, first_seq: int = 0) -> list[bytes]:
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        ap.seq = (first_seq + k) % 256  # (pack() numbers a frame, send() would count on)
        out.append(bytes(ap.local_position_ned_encode(k, 1.0 * k, 2.0, -5.0, 0, 0, 0).pack(ap)))
    return out


def _read_all(link: Link) -> list[Any]:
    got: list[Any] = []
    while link.wait(0.2):
        msgs = link.recv_one()
        if msgs is None:
            break
        got.extend(msgs)
    return got


def test_frames_split_across_reads_with_noise_and_a_corrupted_frame(
    pty_link: tuple[Link, int],
) -> None:
    link, master = pty_link
    frames = _autopilot_frames(6)
    bad = bytearray(frames[2])
    bad[12] ^= 0x5A  # a payload byte: the checksum fails
    stream = b"\x00\xfd\x07noise" + frames[0] + frames[1] + bytes(bad) + b"".join(frames[3:])
    for i in range(0, len(stream), 5):  # in pieces of 5 bytes, read as they come
        os.write(master, stream[i : i + 5])
    got = _read_all(link)
    assert [m.time_boot_ms for m in got] == [0, 1, 3, 4, 5]  # whole, in order, the bad one out
    c = link.counters
    assert c.wire.bad_crc >= 1  # the corrupted frame's candidate (and any false start)
    assert c.junk_bytes_in >= len(b"\x00\xfd\x07noise") + len(bad) - 1
    assert c.lost_in == 1  # the sequence numbers show the one frame missing
    assert c.frames_in == 5 and c.bytes_in == len(stream)


def test_lost_frames_are_counted_per_sender(pty_link: tuple[Link, int]) -> None:
    link, master = pty_link
    a = _autopilot_frames(3)  # seq 0, 1, 2
    b = _autopilot_frames(2, first_seq=10)  # the same sender, 7 missing between
    gcs = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    gcs.seq = 200
    other = bytes(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs))  # another sender's own numbers
    os.write(master, a[0] + other + a[1] + a[2] + a[2] + b[0] + b[1])  # a duplicate, a gap
    got = _read_all(link)
    assert len(got) == 7
    assert link.counters.lost_in == 7


def test_a_port_that_goes_away_neither_crashes_nor_spins() -> None:
    master, path = open_pty()
    link = Link(f"{path}:921600", wanted_ids=frozenset({0}))
    try:
        os.write(master, _autopilot_frames(1)[0])
        assert len(_read_all(link)) == 1
        os.close(master)  # the autopilot's end is gone: the next read fails (EIO)
        assert link.recv_one() is None
        assert link.transport.errors == 1  # type: ignore[union-attr]
        t0 = time.monotonic()
        assert not link.wait(0.2)  # the stand-in descriptor is never readable: a real wait
        assert time.monotonic() - t0 >= 0.19
        assert link.recv_one() is None  # it tried to open the pty again: gone, no exception
        assert not link.transport.write(b"x")  # type: ignore[union-attr]
    finally:
        link.close()


def test_a_second_opener_of_the_port_is_refused(pty_link: tuple[Link, int]) -> None:
    from etmav.core.errors import ProtocolError

    link, _ = pty_link
    with pytest.raises(ProtocolError, match="cannot open"):
        Link(link.url)


# ----------------------------------------------------------------------------------------------
# the simulator's noisy line


def test_byte_corruption_hits_the_rate_and_always_changes_the_byte() -> None:
    p, n = 0.01, 200_000
    data = bytes(random.Random(1).randrange(256) for _ in range(n))
    noise = ByteCorrupter(p, random.Random(7))
    out = b"".join(noise.apply(data[i : i + 37])[0] for i in range(0, n, 37))
    changed = sum(a != b for a, b in zip(data, out, strict=True))
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(changed - n * p) < 4 * sigma  # binomial within 4 sigma
    again = ByteCorrupter(p, random.Random(7))
    assert b"".join(again.apply(data[i : i + 37])[0] for i in range(0, n, 37)) == out  # seeded


def test_the_noisy_line_counts_every_corrupted_frame_it_sends() -> None:
    master, path = open_pty()
    client = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    t = [0.0]
    line = SerialTransport(master, 921600, lambda: t[0], noise=LineNoise(0.02, seed=4))
    frames = _autopilot_frames(200)
    received = b""
    try:
        for f in frames:
            line.sendto(f, ("serial", 0))
            t[0] += 0.01  # the line has long sent each frame before the next
            line.flush()
            received += os.read(client, 4096)
    finally:
        line.close()
        os.close(client)
    assert len(received) == sum(map(len, frames))  # nothing lost, only changed
    hit = 0
    pos = 0
    for f in frames:
        hit += received[pos : pos + len(f)] != f
        pos += len(f)
    c = line.counters
    assert c["tx_line_frames"] == 200 and c["tx_corrupted_frames"] == hit > 0
    framer = wire.StreamFramer()
    assert len(framer.feed(received)) == 200 - hit  # none passes the checksum


def test_a_line_nobody_listens_to_keeps_nothing_for_later() -> None:
    master, path = open_pty()
    line = SerialTransport(master, 921600, lambda: 0.0)
    try:
        for f in _autopilot_frames(5):
            line.sendto(f, ("serial", 0))  # nobody has the pty open
        client = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        fresh = _autopilot_frames(1, first_seq=5)[0]
        line.sendto(fresh, ("serial", 0))
        assert os.read(client, 4096) == fresh  # the first bytes the client sees: a whole frame
        os.close(client)
    finally:
        line.close()
    assert line.counters["tx_unheard"] == 5 and line.counters["tx_line_frames"] == 1


# ----------------------------------------------------------------------------------------------
# the docking, through ptys


def _sitl_serial(out: Path, *extra: str) -> dict[str, Any]:
    with reserve_offset(2) as ports:
        cmd = [sys.executable, "-m", "etmav", "sitl", "--serial", "--baud", "921600"]
        cmd += ["--speed", "2", "--seed", "3", "--out", str(out), "--no-plots"]
        cmd += ["--port-offset", str(ports.offset), *extra]
        proc = subprocess.run(
            cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=240
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    return summary


def _docked(summary: dict[str, Any]) -> None:
    assert summary["ok"] and len(summary["vehicles"]) == 2
    for v in summary["vehicles"]:
        assert v["final_position_error_m"] < 0.03, v["name"]
        assert v["final_speed_m_s"] < 0.03, v["name"]
        assert v["failsafes"] == [], v["name"]


@pytest.mark.sitl
def test_docking_through_ptys_at_921600_baud(tmp_path: Path) -> None:
    summary = _sitl_serial(tmp_path)
    _docked(summary)
    assert summary["serial"]["baud"] == 921600
    for v in summary["vehicles"]:
        line, link = summary["serial"]["lines"][v["name"]], v["details"]["link"]
        assert line["tx_corrupted_frames"] == 0 and line["tx_overflow"] == 0
        assert link["wire"]["rejections"]["bad_crc"] == 0 and link["lost_in"] == 0
        assert link["junk_bytes_in"] == 0  # the first byte the daemon read began a frame
        # everything the vehicle put on the line reached the daemon, give or take what was
        # still in the pty when the daemon closed it
        got = link["frames_in"] + link["skipped_in"]
        assert line["tx_line_frames"] - 100 <= got <= line["tx_line_frames"]


@pytest.mark.sitl
def test_docking_with_one_percent_of_the_bytes_corrupted(tmp_path: Path) -> None:
    """The line loses about 40 % of the setpoints and 37 % of the telemetry frames: flown with
    PX4's attitude loop onboard (``setpoint.mode: attitude``), as docs/real-vehicle.md says for
    lossy lines. The default body-rate mode closes the attitude loop across that line and is
    marginal there (seed 3, measured: at 12 s 1 run in 3 ended at 8.5 cm/s; at 16 s 1 in 4
    diverged into a growing oscillation); attitude mode: 4 of 4 within 2 cm, half the events."""
    data = yaml.safe_load((REPO / "configs" / "docking.yaml").read_text())
    data["setpoint"]["mode"] = "attitude"
    config = tmp_path / "attitude.yaml"
    config.write_text(yaml.safe_dump(data))
    summary = _sitl_serial(tmp_path / "out", "--serial-corrupt", "0.01", "--config", str(config))
    _docked(summary)
    for v in summary["vehicles"]:
        line, link = summary["serial"]["lines"][v["name"]], v["details"]["link"]
        sent, bad = line["tx_line_frames"], line["tx_corrupted_frames"]
        assert 0.2 * sent < bad < 0.6 * sent  # frames of 20-80 bytes at 1 % a byte
        # the daemon counts what the line corrupted: every such frame is missing from the
        # autopilot's sequence (a few may still have been in the pty at the end, and one in
        # 65,536 corrupted candidates passes a CRC-16 by chance)
        assert bad - 60 <= link["lost_in"] <= bad + line["tx_overflow"]
        assert link["wire"]["rejections"]["bad_crc"] >= 0.9 * link["lost_in"]
        assert link["junk_bytes_in"] > 20 * bad  # the corrupted frames' bytes, skipped
        assert line["rx_corrupted_bytes"] > 0 and line["rx_bad_frames"] > 0  # and the uplink
        assert v["details"]["plausibility"]["alarms"] == []
