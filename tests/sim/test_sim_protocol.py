"""PX4's protocol rules, checked end to end over loopback with pymavlink against ``python -m sim``
at a speed factor (the units: test_sim_commander.py, test_sim_wire_units.py).

Timing assertions use the vehicle's own clock (time_boot_ms / time_usec / TIMESYNC), never the
wall, so they hold on a loaded machine.
"""

from __future__ import annotations

import math
import random
import socket
import struct
import time
from collections.abc import Callable
from typing import Any

import pytest
from conftest import GCS_HZ, NAN, ONBOARD_HZ, MavClient, SimProcess, pack
from pymavlink.dialects.v20 import common as mavlink2

from etmav.mav.wire import split_datagram
from sim.airframe import Airframe
from sim.modes import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
)
from sim.params import MAV_PARAM_TYPE_INT32

pytestmark = pytest.mark.sitl  # every test here starts the simulator or binds a socket

HOLD_CUSTOM = 50593792
OFFBOARD_CUSTOM = 393216
RETURN_CUSTOM = 84148224


# =================================================================================================
# End to end over loopback (pymavlink client against python -m sim)


def _stream_setpoints(
    c: MavClient, seconds_wall: float, thrust: float = 0.6, period: float = 0.02
) -> None:
    end = time.monotonic() + seconds_wall
    while time.monotonic() < end:
        c.setpoint_rates((0.0, 0.0, 0.0), thrust)
        deadline = time.monotonic() + period
        while time.monotonic() < deadline:
            c.recv(timeout=max(0.0, deadline - time.monotonic()))


def test_heartbeat_identity_and_mode_table(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(speed=10)
    c = sim.client()
    hb = c.wait_heartbeat()
    assert (hb.type, hb.autopilot, hb.mavlink_version, hb.system_status) == (2, 12, 3, 3)
    assert (hb.custom_mode, hb.base_mode) == (HOLD_CUSTOM, 29)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert c.conn.WIRE_PROTOCOL_VERSION == "2.0"
    for main, sub, custom, base in [
        (3, 0, 196608, 89),
        (4, 6, 100925440, 29),
        (1, 0, 65536, 81),
        (6, 0, OFFBOARD_CUSTOM, 29),
        (4, 3, HOLD_CUSTOM, 29),
    ]:
        assert c.set_mode(main, sub).result == MAV_RESULT_ACCEPTED  # disarmed: any mode

        def shows(m: Any, custom: int = custom, base: int = base) -> bool:
            return m.get_type() == "HEARTBEAT" and (m.custom_mode, m.base_mode) == (custom, base)

        c.wait(shows, 5.0, what=f"heartbeat {custom}")
    assert c.arm().result == MAV_RESULT_ACCEPTED
    c.wait(lambda m: m.get_type() == "STATUSTEXT" and m.text == "Armed by external command\t", 5.0)
    c.wait(
        lambda m: m.get_type() == "HEARTBEAT" and m.base_mode == 157 and m.system_status == 4,
        5.0,
        what="armed HOLD heartbeat",
    )


def test_offboard_refused_while_armed_without_stream(
    sim_process: Callable[..., SimProcess],
) -> None:
    sim = sim_process(speed=10)
    c = sim.client()
    assert c.arm().result == MAV_RESULT_ACCEPTED
    ack = c.set_mode(6, 0)
    assert ack.result == MAV_RESULT_TEMPORARILY_REJECTED
    assert (ack.target_system, ack.target_component) == (245, 190)  # answered to the sender
    c.wait(
        lambda m: (
            m.get_type() == "STATUSTEXT"
            and m.text == "Switching to Offboard is currently not available\t"
        ),
        5.0,
    )
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD_CUSTOM, 5.0)


def _read_param(c: MavClient, name: str) -> float:
    c.mav.param_request_read_send(c.target_system, 1, name.encode(), -1)
    pv = c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == name, 5.0, what=name)
    return float(pv.param_value)


def test_offboard_loss_failsafe_on_vehicle_time(sim_process: Callable[..., SimProcess]) -> None:
    """HOLD within COM_OF_LOSS_T + 0.1 s of the last setpoint, then the fallback (Return) after
    COM_FAIL_ACT_T, both measured on the vehicle's clock against the values the vehicle reports;
    PX4's STATUSTEXTs, and the mode changes in the simulator's log."""
    # speed 4: the 50 Hz (wall) test stream stays far inside COM_OF_LOSS_T even if this process
    # stalls for 200 ms under load
    sim = sim_process(
        speed=4, args=["--param", "COM_DISARM_PRFLT=-1", "--param", "COM_FAIL_ACT_T=2"]
    )
    c = sim.client()
    loss_t = _read_param(c, "COM_OF_LOSS_T")
    act_t = _read_param(c, "COM_FAIL_ACT_T")
    assert (loss_t, act_t) == (1.0, 2.0)
    _stream_setpoints(c, 0.1)
    assert c.arm().result == MAV_RESULT_ACCEPTED
    _stream_setpoints(c, 0.05)
    assert c.set_mode(6, 0).result == MAV_RESULT_ACCEPTED
    _stream_setpoints(c, 0.3)  # ~1 simulated second of climbing
    # the last setpoint and a TIMESYNC request in one datagram: tc1 is its arrival on vehicle time
    sp = c.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5)
    ts = c.mav.timesync_encode(0, 4242)
    c.conn.write(bytes(sp.pack(c.mav)) + bytes(ts.pack(c.mav)))
    reply = c.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 4242, 5.0)
    t_last = reply.tc1 * 1e-9
    last_att = [0.0]

    def text_after_attitude(text: str) -> Callable[[Any], bool]:
        def pred(m: Any) -> bool:
            if m.get_type() == "ATTITUDE":
                last_att[0] = m.time_boot_ms * 1e-3
            return bool(m.get_type() == "STATUSTEXT" and m.text == text)

        return pred

    c.wait(text_after_attitude("Failsafe activated, entering Hold for 2 seconds\t"), 10.0)
    # ATTITUDE goes out at 100 Hz right after the commander tick: the failsafe fired within
    # [last_att, last_att + 0.01] of vehicle time
    hold_at = last_att[0]
    delay = hold_at - t_last
    assert loss_t - 0.02 <= delay <= loss_t + 0.1 - 0.01, delay
    hb = c.wait(lambda m: m.get_type() == "HEARTBEAT", 5.0)
    assert hb.custom_mode == HOLD_CUSTOM and hb.system_status == 5  # CRITICAL: in failsafe
    c.wait(text_after_attitude("Failsafe activated\t"), 10.0, what="the failsafe action")
    assert act_t - 0.02 <= last_att[0] - hold_at <= act_t + 0.01, last_att[0] - hold_at
    c.wait(
        lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == RETURN_CUSTOM,
        5.0,
        what="Return after COM_FAIL_ACT_T",
    )
    log = sim.log_text()
    for line in (
        "mode HOLD -> OFFBOARD (user)",
        "mode OFFBOARD -> HOLD (offboard loss failsafe)",
        "mode HOLD -> RETURN (offboard loss failsafe action)",
    ):
        assert line in log, (line, log[-2000:])


def test_auto_disarm_preflight_runs_on_vehicle_time_at_10x(
    sim_process: Callable[..., SimProcess],
) -> None:
    """COM_DISARM_PRFLT (10 s) + the land detector's 1 s, on the vehicle's clock at 10x."""
    sim = sim_process(speed=10)
    c = sim.client()
    limit = _read_param(c, "COM_DISARM_PRFLT")
    arm = c.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    ts = c.mav.timesync_encode(0, 777)
    c.conn.write(bytes(arm.pack(c.mav)) + bytes(ts.pack(c.mav)))  # tc1: the arming instant
    armed_at = c.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 777, 5.0).tc1 * 1e-9
    last_att = [0.0]

    def disarmed(m: Any) -> bool:
        if m.get_type() == "ATTITUDE":
            last_att[0] = m.time_boot_ms * 1e-3
        return bool(m.get_type() == "STATUSTEXT" and m.text.startswith("Disarmed by auto"))

    c.wait(disarmed, 5.0, what="auto preflight disarm")
    assert limit + 1.0 - 0.02 <= last_att[0] - armed_at <= limit + 1.0 + 0.01


def test_disarm_refused_in_the_air_unless_forced(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(speed=10)
    c = sim.client()
    assert c.command_ack(22).result == MAV_RESULT_ACCEPTED  # NAV_TAKEOFF, all params NaN
    assert c.arm().result == MAV_RESULT_ACCEPTED
    c.wait(lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.z < -2.0, 20.0, what="climb")
    c.wait(
        lambda m: m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD_CUSTOM,
        10.0,
        what="HOLD after takeoff",
    )
    assert c.disarm().result == MAV_RESULT_TEMPORARILY_REJECTED
    c.wait(
        lambda m: m.get_type() == "STATUSTEXT" and m.text == "Disarming denied: not landed\t", 5.0
    )
    assert c.disarm(force=True).result == MAV_RESULT_ACCEPTED
    c.wait(lambda m: m.get_type() == "HEARTBEAT" and not m.base_mode & 128, 5.0)


def test_nan_command_params_and_nonfinite_setpoints(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(speed=5, args=["--param", "COM_DISARM_PRFLT=-1"])
    c = sim.client()
    assert c.command_ack(400, NAN, NAN).result == MAV_RESULT_UNSUPPORTED
    assert c.command_ack(176).result == MAV_RESULT_UNSUPPORTED
    assert c.command_ack(511, NAN, NAN).result == MAV_RESULT_FAILED
    assert c.command_ack(511, 74, math.inf).result == MAV_RESULT_ACCEPTED  # PX4: rate 0, off
    assert c.command_ack(512, NAN).result == MAV_RESULT_DENIED
    assert c.command_ack(183, NAN, NAN).result == MAV_RESULT_UNSUPPORTED
    c.mav.command_int_send(1, 1, 0, 176, 0, 0, NAN, NAN, NAN, NAN, 0, 0, NAN)
    ack = c.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 176, 5.0)
    assert ack.result == MAV_RESULT_UNSUPPORTED
    # non-finite setpoints are not proof of life: OFFBOARD is refused while armed
    for bad in [(NAN, 0.5), (0.0, NAN), (math.inf, 0.5), (0.0, -math.inf)]:
        c.setpoint_rates((bad[0], 0.0, 0.0), bad[1])
    assert c.arm().result == MAV_RESULT_ACCEPTED
    assert c.set_mode(6, 0).result == MAV_RESULT_TEMPORARILY_REJECTED
    # and while flying OFFBOARD they do not keep it alive or reach the motors
    _stream_setpoints(c, 0.05)
    assert c.set_mode(6, 0).result == MAV_RESULT_ACCEPTED
    _stream_setpoints(c, 0.2)
    end = time.monotonic() + 5.0
    failsafe = False
    while time.monotonic() < end and not failsafe:
        c.setpoint_rates((NAN, NAN, NAN), NAN)
        c.setpoint_rates((0.0, 0.0, 0.0), math.inf)
        m = c.recv(0.01)
        if m is not None and m.get_type() in ("ATTITUDE", "LOCAL_POSITION_NED"):
            assert all(math.isfinite(v) for v in m.to_dict().values() if isinstance(v, float))
        failsafe = (
            m is not None
            and m.get_type() == "STATUSTEXT"
            and m.text.startswith("Failsafe activated, entering Hold")
        )
    assert failsafe
    assert sim.proc.poll() is None


def test_malformed_truncated_foreign_packets_are_dropped(
    sim_process: Callable[..., SimProcess],
) -> None:
    sim = sim_process(speed=10)
    c = sim.client()
    arm_other = c.mav.command_long_encode(99, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
    good = bytes(c.mav.command_long_encode(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(c.mav))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    unknown = bytearray(good)
    unknown[7:10] = (60000).to_bytes(3, "little")
    rng = random.Random(7)
    junk = [
        b"",
        b"\xfd",
        b"\xfd\xff",
        bytes(rng.randrange(256) for _ in range(1000)),
        good[:5],
        good[:-1],
        bytes(bad_crc),
        bytes(unknown),
        b"\xfe\x09" + bytes(20),
        bytes(arm_other.pack(c.mav)),
        b"\xfd" * 300,
        bytes(60000),
    ]
    for _ in range(200):
        frame = bytearray(good)
        frame[rng.randrange(len(frame))] = rng.randrange(256)
        junk.append(bytes(frame[: rng.randrange(1, len(frame) + 1)]))
    for j in junk:
        c.conn.write(j)
    # still alive and answering; the foreign arm did nothing
    c.command(512, 148)
    c.wait("AUTOPILOT_VERSION", 5.0)
    hb = c.wait("HEARTBEAT", 5.0)
    assert not hb.base_mode & 128
    assert c.command_ack(400, 1, 0, target_system=1).result == MAV_RESULT_ACCEPTED
    assert sim.proc.poll() is None


def test_commands_requests_and_small_protocols(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(speed=10)
    c = sim.client()
    seen: list[str] = []
    c.command(512, 148)  # REQUEST_MESSAGE AUTOPILOT_VERSION: message, then ACK

    def ack_after(m: Any) -> bool:
        seen.append(m.get_type())
        return bool(m.get_type() == "COMMAND_ACK")

    c.wait(ack_after, 5.0)
    assert "AUTOPILOT_VERSION" in seen
    c.command(520, 1)
    av = c.wait("AUTOPILOT_VERSION", 5.0)
    assert av.capabilities & 8192 and av.capabilities & 64  # MAVLINK2, SET_ATTITUDE_TARGET
    c.command(410)
    home = c.wait("HOME_POSITION", 5.0)
    assert home.latitude == pytest.approx(473977420, abs=2) and home.altitude == 488000
    assert c.command_ack(512, 242).result == MAV_RESULT_ACCEPTED
    c.command(510, 30)
    mi = c.wait("MESSAGE_INTERVAL", 5.0)
    assert (mi.message_id, mi.interval_us) == (30, 10000)
    assert c.command_ack(511, 0, 100000).result == MAV_RESULT_FAILED  # HEARTBEAT is fixed
    c.mav.timesync_send(0, 123456789)
    ts = c.wait(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789, 5.0)
    assert ts.tc1 > 0
    c.mav.ping_send(777, 5, 0, 0)
    pg = c.wait(lambda m: m.get_type() == "PING" and m.seq == 5, 5.0)
    assert (pg.time_usec, pg.target_system, pg.target_component) == (777, 245, 190)
    c.mav.mission_request_list_send(1, 1, 0)
    assert c.wait("MISSION_COUNT", 5.0).count == 0
    c.wait(lambda m: m.get_type() == "TIMESYNC" and m.tc1 == 0, 5.0, what="own TIMESYNC request")


def test_parameters_over_the_parameter_protocol(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(speed=10)
    c = sim.client()
    c.mav.param_request_list_send(1, 1)
    values: dict[str, Any] = {}
    while True:
        pv = c.wait("PARAM_VALUE", 5.0)
        values[pv.param_id] = pv
        if len(values) == pv.param_count:
            break
    for name in (
        "COM_OF_LOSS_T",
        "COM_FAIL_ACT_T",
        "MPC_THR_HOVER",
        "COM_DISARM_LAND",
        "COM_DISARM_PRFLT",
        "MAV_SYS_ID",
    ):
        assert name in values
    assert values["MPC_THR_HOVER"].param_value == pytest.approx(
        Airframe().hover_thrust_norm, abs=1e-6
    )
    sysid = values["MAV_SYS_ID"]
    assert sysid.param_type == MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1  # byte-wise
    c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", 2.5, 9)
    pv = c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T", 5.0)
    assert pv.param_value == 2.5
    c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", NAN, 9)
    pv = c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T", 5.0)
    assert pv.param_value == 2.5  # refused, current value answered
    c.mav.param_request_read_send(1, 1, b"COM_DISARM_LAND", -1)
    pv = c.wait(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_DISARM_LAND", 5.0)
    assert pv.param_value == 2.0


def _collect(c: MavClient, wall_s: float) -> tuple[dict[str, list[float]], float, float]:
    """Vehicle-time stamps of every message for ``wall_s``; also the sim and wall spans."""
    stamps: dict[str, list[float]] = {}
    clock = 0.0
    first_sim = first_wall = None
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        m = c.recv(0.05)
        if m is None:
            continue
        name = m.get_type()
        if hasattr(m, "time_boot_ms"):
            t = m.time_boot_ms * 1e-3
        elif name in ("HIGHRES_IMU", "ODOMETRY", "ALTITUDE", "GPS_RAW_INT", "HOME_POSITION"):
            t = m.time_usec * 1e-6
        elif name == "TIMESYNC" and m.tc1 == 0:
            t = m.ts1 * 1e-9
        else:
            t = clock  # the newest stamp seen (ATTITUDE at 100 Hz: within 10 ms)
        if name == "ATTITUDE":
            clock = t
            if first_sim is None:
                first_sim, first_wall = t, time.monotonic()
        stamps.setdefault(name, []).append(t)
    assert first_sim is not None and first_wall is not None
    return stamps, clock - first_sim, time.monotonic() - first_wall


def _rate(ts: list[float], lo: float, hi: float) -> float:
    n = sum(1 for t in ts if lo <= t < hi)
    return n / (hi - lo)


def _mean_rate(ts: list[float]) -> float:
    """Messages per vehicle second from the mean spacing of consecutive stamps (a dropped or
    extra message shows as a rate error of 1/(n-1))."""
    return (len(ts) - 1) / (ts[-1] - ts[0])


# PX4's "normal" profile on the ground-station link (0: not streamed there)


@pytest.mark.parametrize(
    "link,speed,wall_s", [("onboard", 1.0, 5.0), ("onboard", 10.0, 2.0), ("gcs", 10.0, 2.0)]
)
def test_stream_rates_within_5_percent(
    sim_process: Callable[..., SimProcess], link: str, speed: float, wall_s: float
) -> None:
    """Every configured stream within 5 % of its rate on vehicle time, and vehicle time within
    5 % of ``speed`` x wall time: together, wall rates within 5 % of ``speed`` x the configured
    ones."""
    sim = sim_process(speed=speed)
    c = sim.client(sim.onboard_port() if link == "onboard" else sim.gcs_port())
    stamps, sim_span, wall_span = _collect(c, wall_s)
    for name, hz in (ONBOARD_HZ if link == "onboard" else GCS_HZ).items():
        ts = stamps.get(name, [])
        if hz == 0:
            assert not ts, name
            continue
        assert len(ts) >= 2, (name, ts)
        r = _mean_rate(ts)
        assert abs(r - hz) <= 0.05 * hz, (name, r, hz, len(ts))
        # and nothing lost or extra: the count over the span agrees with the rate (+-1)
        assert abs(len(ts) - 1 - hz * (ts[-1] - ts[0])) <= 1.0, (name, len(ts))
    assert abs(sim_span / wall_span - speed) <= 0.05 * speed, (sim_span, wall_span)


def test_set_message_interval_is_per_link(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(speed=10)
    onboard = sim.client()
    gcs = sim.client(sim.gcs_port())
    assert onboard.command_ack(511, 30, 50000).result == MAV_RESULT_ACCEPTED  # ATTITUDE 20 Hz
    assert onboard.command_ack(511, 31, -1).result == MAV_RESULT_ACCEPTED  # quaternion off
    assert gcs.command_ack(511, 32, 100000).result == MAV_RESULT_ACCEPTED  # LPN 10 Hz on gcs
    a, _, _ = _collect(onboard, 1.0)
    g, _, _ = _collect(gcs, 1.0)

    def hz(ts: list[float]) -> float:
        return _rate(ts, ts[0] + 0.2, ts[-1] - 0.2)

    assert hz(a["ATTITUDE"]) == pytest.approx(20, rel=0.05)
    assert "ATTITUDE_QUATERNION" not in a
    assert hz(a["LOCAL_POSITION_NED"]) == pytest.approx(30, rel=0.05)
    assert hz(g["ATTITUDE"]) == pytest.approx(15, rel=0.05)  # "normal" profile untouched
    assert hz(g["LOCAL_POSITION_NED"]) == pytest.approx(10, rel=0.05)
    assert onboard.command_ack(511, 30, 0).result == MAV_RESULT_ACCEPTED  # back to default
    onboard.command(510, 30)
    assert onboard.wait("MESSAGE_INTERVAL", 5.0).interval_us == 10000


def test_two_vehicles_on_their_own_ports(sim_process: Callable[..., SimProcess]) -> None:
    sim = sim_process(vehicles=2, speed=10)
    v1 = sim.client(sim.onboard_port(0))
    v2 = sim.client(sim.onboard_port(1))
    assert v1.target_system == 1 and v2.target_system == 2
    assert v2.arm().result == MAV_RESULT_ACCEPTED
    v2.wait(lambda m: m.get_type() == "HEARTBEAT" and m.base_mode & 128, 5.0)
    # vehicle 1 is untouched, and a command for system 1 on vehicle 2's link is foreign there
    hb = v1.wait("HEARTBEAT", 5.0)
    assert hb.get_srcSystem() == 1 and not hb.base_mode & 128
    v2.command(400, 1, 0, target_system=1)
    hb = v1.wait("HEARTBEAT", 5.0)
    assert not hb.base_mode & 128
    p1 = v1.wait("LOCAL_POSITION_NED", 5.0)
    g1 = v1.wait("GLOBAL_POSITION_INT", 5.0)
    g2 = v2.wait("GLOBAL_POSITION_INT", 5.0)
    assert (p1.x, p1.y) == pytest.approx((0.0, 0.0), abs=1e-3)  # local origin: own spawn point
    assert g2.lon > g1.lon  # spawned 2 m east of vehicle 1
    gcs2 = sim.client(sim.gcs_port(1))
    assert gcs2.target_system == 2


def test_raw_udp_reaches_bind_port_directly(sim_process: Callable[..., SimProcess]) -> None:
    """A client that sends first (to 14580) is answered at its own address, like PX4."""
    sim = sim_process(speed=10)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    try:
        msg = mavlink2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
        end = time.monotonic() + 10.0
        got = None
        while time.monotonic() < end and got is None:
            s.sendto(pack(msg), ("127.0.0.1", 14580 + sim.offset))
            try:
                while True:
                    data, _ = s.recvfrom(65535)
                    frames, _ = split_datagram(data)
                    ids = [int.from_bytes(f[7:10], "little") for f in frames]
                    if 148 in ids:
                        got = data
                        break
            except TimeoutError:
                continue
        assert got is not None
    finally:
        s.close()
