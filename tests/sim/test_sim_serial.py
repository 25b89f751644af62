"""A vehicle on a serial line: a pseudo-terminal pair (no socket, no process in the units), the
line's byte rate enforced on what the vehicle sends, incoming bytes framed as a byte stream
(frames split across reads, noise between them, resynchronisation); and ``python -m sim --serial
pty`` flown by pymavlink over the pty it prints."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from conftest import REPO, pack
from pymavlink.dialects.v20 import common as mavlink2

from etmav.core.ports import reserve_offset
from sim.mav.serial_link import BITS_PER_BYTE, FIFO_S, MAX_QUEUE_S, SerialTransport, open_pty


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def line() -> Iterator[tuple[SerialTransport, int, FakeClock]]:
    """The simulator's end (a transport on the pty master) and the client's end (the slave)."""
    master, path = open_pty()
    client = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    clock = FakeClock()
    t = SerialTransport(master, 57600, clock)
    try:
        yield t, client, clock
    finally:
        t.close()
        os.close(client)


def _drain(fd: int) -> bytes:
    out = b""
    while True:
        try:
            chunk = os.read(fd, 65536)
        except BlockingIOError:
            return out
        if not chunk:
            return out
        out += chunk


def test_the_line_carries_at_most_baud_over_ten_bytes_a_second(
    line: tuple[SerialTransport, int, FakeClock],
) -> None:
    t, client, clock = line
    rate = 57600 / BITS_PER_BYTE
    frame = pack(mavlink2.MAVLink_heartbeat_message(2, 12, 29, 0, 3, 3))
    sent = 0
    for _ in range(2000):  # far more than 0.25 s of line time at once
        t.sendto(frame, ("serial", 0))
    got = len(_drain(client))
    assert got <= (FIFO_S * rate) + len(frame)  # only a FIFO's worth went out at once
    assert t.counters["tx_overflow"] > 0  # the rest beyond MAX_QUEUE_S was dropped
    queued_s = MAX_QUEUE_S
    for _ in range(20):  # 20 x 50 ms of wall time later, the queue has drained at line rate
        clock.t += 0.05
        t.flush()
        sent = len(_drain(client))
        got += sent
    assert got == pytest.approx(min(queued_s, 1.0) * rate + FIFO_S * rate, rel=0.1)
    assert sent == 0  # empty now


def test_frames_split_across_reads_and_noise_between_them(
    line: tuple[SerialTransport, int, FakeClock],
) -> None:
    t, client, _ = line
    frames = [
        pack(mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), seq=k)
        for k in range(5)
    ]
    stream = b"\x00\xfe\x07noise" + frames[0] + b"\xfd\x05" + b"".join(frames[1:])
    got: list[bytes] = []
    for i in range(0, len(stream), 7):  # in pieces of 7 bytes
        os.write(client, stream[i : i + 7])
        datagram = t.recv()
        if datagram is not None:
            data, peer = datagram
            assert peer == ("serial", 0)
            got.append(data)
    assert b"".join(got) == b"".join(frames)  # every frame, whole, in order
    assert t.counters["rx_junk_bytes"] > 0
    assert t.recv() is None


@pytest.mark.sitl
def test_python_m_sim_serves_a_pty_at_the_given_baud() -> None:
    from pymavlink import mavutil

    with reserve_offset(1) as r:
        proc = subprocess.Popen(
            [sys.executable, "-m", "sim", "--serial", "pty", "--baud", "57600", "--speed", "2",
             "--port-offset", str(r.offset), "--no-gcs"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        try:
            assert proc.stdout is not None
            first = proc.stdout.readline()
            m = re.search(r"serial (\S+) at 57600 baud", first)
            assert m, first
            c = mavutil.mavlink_connection(m.group(1), baud=57600, source_system=245)
            hb = c.wait_heartbeat(timeout=10)
            assert hb is not None and hb.get_srcSystem() == 1 and hb.autopilot == 12
            c.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack is not None and (ack.command, ack.result) == (400, 0)
            # the onboard profile wants far more than 5.76 kB/s: the streams are slowed to fit
            # (PX4's rate scaling), and the line carries no more than its rate in any case
            n, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < 2.0:
                data = c.port.read(4096)
                n += len(data)
                if not data:
                    time.sleep(0.005)  # the port is non-blocking: sampling the byte count
            assert 0.3 * 5760 * 2.0 < n <= 1.05 * 5760 * 2.0 + 512, n
            c.close()
        finally:
            proc.terminate()
            proc.wait(10)
