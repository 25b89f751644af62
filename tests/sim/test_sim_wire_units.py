"""The simulator's MAVLink pieces as units, on memory transports: the encoder against pymavlink
byte for byte, parameters, fault channels, stream tables, telemetry as the true state, message
requests and intervals.

Timing assertions use the vehicle's own clock (time_boot_ms / time_usec / TIMESYNC), never the
wall, so they hold on a loaded machine.
"""

from __future__ import annotations

import math
import random
import struct
from typing import Any

import pytest
from conftest import NAN, ONBOARD_HZ, pack
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

from etmav.mav.wire import Encoder, MessageSpec, split_datagram, x25_crc
from etmav.mav.wire import spec as codec
from sim.faults import FaultChannel, FaultSpec
from sim.mav import telemetry as ep
from sim.mav.link import MemoryTransport
from sim.mav.streams import StreamTable
from sim.modes import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
)
from sim.params import MAV_PARAM_TYPE_INT32, ParamStore, from_wire, wire_value

HOLD_CUSTOM = 50593792
OFFBOARD_CUSTOM = 393216
RETURN_CUSTOM = 84148224


# =================================================================================================
# Units: encoder, parameters, faults, streams


def _random_fields(cls: Any, rng: random.Random) -> dict[str, Any]:
    ranges = {
        "uint8_t": (0, 255),
        "int8_t": (-128, 127),
        "uint16_t": (0, 65535),
        "int16_t": (-32768, 32767),
        "uint32_t": (0, 2**32 - 1),
        "int32_t": (-(2**31), 2**31 - 1),
        "uint64_t": (0, 2**64 - 1),
        "int64_t": (-(2**63), 2**63 - 1),
    }
    out: dict[str, Any] = {}
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=False))
    for name, typ in zip(cls.fieldnames, cls.fieldtypes, strict=False):
        n = lengths[name]

        def one(typ: str = typ) -> Any:
            if typ in ("float", "double"):
                return struct.unpack("<f", struct.pack("<f", rng.uniform(-1e3, 1e3)))[0]
            lo, hi = ranges[typ]
            return rng.randint(lo, hi) if rng.random() < 0.8 else 0

        if typ == "char":
            out[name] = bytes(rng.choice(b"ABCxyz_") for _ in range(rng.randint(0, n)))
        elif n:
            out[name] = [one() for _ in range(n)]
        else:
            out[name] = one()
    return out


HOT = [
    "HEARTBEAT",
    "SYS_STATUS",
    "SYSTEM_TIME",
    "ATTITUDE",
    "ATTITUDE_QUATERNION",
    "HIGHRES_IMU",
    "GLOBAL_POSITION_INT",
    "LOCAL_POSITION_NED",
    "ODOMETRY",
    "ALTITUDE",
    "ATTITUDE_TARGET",
    "VFR_HUD",
    "TIMESYNC",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
    "BATTERY_STATUS",
    "GPS_RAW_INT",
    "COMMAND_ACK",
    "STATUSTEXT",
    "PARAM_VALUE",
    "AUTOPILOT_VERSION",
    "MESSAGE_INTERVAL",
    "PING",
    "MISSION_COUNT",
]


@pytest.mark.parametrize("name", HOT)
def test_fast_encoder_matches_pymavlink_byte_for_byte(name: str) -> None:
    rng = random.Random(name)
    cls = getattr(mavlink2, f"MAVLink_{name.lower()}_message")
    c = codec(name)
    for k in range(50):
        fields = _random_fields(cls, rng)
        enc = Encoder(rng.randint(1, 250), rng.randint(0, 255))
        enc.seq = k * 7 % 256
        ref = pack(cls(**fields), seq=enc.seq, sysid=enc.system_id, compid=enc.component_id)
        assert enc.frame_fields(c, **fields) == ref
        decoded = mavlink2.MAVLink(None).decode(bytearray(ref))
        assert decoded.get_type() == name


def test_crc_is_mcrf4xx_and_frames_split_per_datagram() -> None:
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 300)))
        assert x25_crc(data) == x25crc(data).crc
    a = Encoder(1).frame(codec("ATTITUDE"), 1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0)
    b = Encoder(1).frame(codec("HEARTBEAT"), 0, 2, 12, 29, 3, 3)
    frames, problems = split_datagram(b"\x00junk" + a + b + a[:7])
    assert frames == [a, b] and problems == ["junk", "truncated"]


def test_builders_fill_every_field_of_their_codec() -> None:
    assert isinstance(ep.C_ODOMETRY, MessageSpec)
    for c in (ep.C_ODOMETRY, ep.C_BATTERY_STATUS, ep.C_AUTOPILOT_VERSION):
        n = len(c.packer.unpack(bytes(c.packer.size)))
        assert n > 10  # structs with arrays, flattened


def test_int32_params_are_sent_bytewise_like_px4() -> None:
    store = ParamStore(values={"MAV_SYS_ID": 7})
    raw = wire_value(store, "MAV_SYS_ID")
    assert struct.unpack("<i", raw)[0] == 7
    assert from_wire(raw, MAV_PARAM_TYPE_INT32) == 7.0
    assert struct.unpack("<f", wire_value(store, "COM_OF_LOSS_T"))[0] == 1.0
    with pytest.raises(ValueError):
        store.set("COM_OF_LOSS_T", math.nan)
    with pytest.raises(ValueError):
        store.set("MAV_SYS_ID", 1.5)


def test_fault_channel_loss_burst_delay_duplicate_are_seeded() -> None:
    def run(spec: FaultSpec, seed: int, n: int = 20000) -> tuple[list[Any], FaultChannel]:
        ch = FaultChannel(spec, random.Random(seed))
        out: list[Any] = []
        for i in range(n):
            out.extend(ch.submit(i, i * 0.001))
            out.extend(ch.due(i * 0.001))
        out.extend(ch.due(math.inf))
        return out, ch

    got, ch = run(FaultSpec(loss=0.2), 3)
    assert abs(len(got) / 20000 - 0.8) < 0.02
    assert got == run(FaultSpec(loss=0.2), 3)[0]  # deterministic
    got, ch = run(FaultSpec(burst_enter=0.01, burst_exit=0.1), 4)
    lost = sorted(set(range(20000)) - set(got))
    runs = sum(1 for i, x in enumerate(lost) if i == 0 or lost[i - 1] != x - 1)
    assert 7.0 < len(lost) / runs < 13.0  # mean burst length 1 / burst_exit
    got, ch = run(FaultSpec(duplicate=0.1), 5)
    assert abs(len(got) / 20000 - 1.1) < 0.02
    ch = FaultChannel(FaultSpec(delay_s=0.05, jitter_s=0.01), random.Random(6))
    assert ch.submit("a", 1.0) == [] and ch.due(1.03) == []
    assert ch.due(1.061) == ["a"]


def test_telemetry_is_the_true_state_at_vehicle_time() -> None:  # noqa: PLR0915 - one state, every message
    """Every streamed message, decoded by pymavlink, carries the vehicle's true state (noise-free
    config) stamped with its simulated time, in PX4's units and frames."""
    from sim.config import SimConfig, SpawnConfig
    from sim.rotation import euler_from_quat as euler_of
    from sim.rotation import ned_to_frd
    from sim.runtime import VehicleRuntime

    spawn = SpawnConfig(
        pos_ned_m=(3.0, -2.0, -6.0),
        yaw_deg=40.0,
        airborne=True,
        vel_ned_m_s=(1.0, 0.5, -0.3),
        accel_ned_m_s2=(0.8, -0.4, 0.2),
    )
    cfg = SimConfig(spawns=(spawn,), local_origin="world")
    rt = VehicleRuntime(cfg, 0, boot_unix_s=1.7e9, transport_for=lambda lc, i: MemoryTransport())
    try:
        rt.vehicle.command_rates((0.3, -0.2, 0.1), 0.55)  # a tumbling state, not a rest state
        rt.advance_to(1.234)
        t = rt.time_s
        st = rt.vehicle.state
        link = rt.links[0]
        mav = mavlink2.MAVLink(None)
        msgs = {}
        for build in rt.endpoint.telemetry.builders.values():
            c, args = build(rt.endpoint.state(), t)
            m = mav.decode(bytearray(link.encoder.frame(c, *args)))
            msgs[m.get_type()] = m
        p, v, q, w = st.pos_ned_m, st.vel_ned_m_s, st.quat_wxyz, st.rates_frd_rad_s
        r, pi, y = euler_of(q)
        tol = 1e-5
        att = msgs["ATTITUDE"]
        assert att.time_boot_ms == int(t * 1000)
        assert (att.roll, att.pitch, att.yaw) == pytest.approx((r, pi, y), abs=tol)
        assert (att.rollspeed, att.pitchspeed, att.yawspeed) == pytest.approx(w, abs=tol)
        aq = msgs["ATTITUDE_QUATERNION"]
        assert (aq.q1, aq.q2, aq.q3, aq.q4) == pytest.approx(q, abs=tol)
        lp = msgs["LOCAL_POSITION_NED"]
        assert (lp.x, lp.y, lp.z, lp.vx, lp.vy, lp.vz) == pytest.approx((*p, *v), abs=tol)
        od = msgs["ODOMETRY"]
        assert od.time_usec == int(t * 1e6) and (od.x, od.y, od.z) == pytest.approx(p, abs=tol)
        assert list(od.q) == pytest.approx(q, abs=tol)
        vb = ned_to_frd(q, v)  # body-frame velocity (FRD), as PX4 sends it
        assert (od.vx, od.vy, od.vz) == pytest.approx(vb, abs=tol)
        assert (od.frame_id, od.child_frame_id) == (1, 12)
        imu = msgs["HIGHRES_IMU"]
        sf = st.specific_force_frd_m_s2
        assert (imu.xacc, imu.yacc, imu.zacc) == pytest.approx(sf, abs=1e-4)
        assert (imu.xgyro, imu.ygyro, imu.zgyro) == pytest.approx(w, abs=tol)
        gp = msgs["GLOBAL_POSITION_INT"]
        lat, lon, alt = cfg.geo.to_global(p)
        assert (gp.lat, gp.lon) == (round(lat * 1e7), round(lon * 1e7))
        assert gp.alt == round(alt * 1000) and gp.relative_alt == round(-p[2] * 1000)
        assert (gp.vx, gp.vy, gp.vz) == tuple(round(x * 100) for x in v)
        assert gp.hdg == round(math.degrees(y) % 360 * 100) % 36000
        al = msgs["ALTITUDE"]
        assert al.altitude_amsl == pytest.approx(cfg.geo.alt_amsl_m - p[2], abs=1e-3)
        assert al.altitude_relative == pytest.approx(-p[2], abs=1e-4)
        hud = msgs["VFR_HUD"]
        assert hud.climb == pytest.approx(-v[2], abs=tol)
        assert hud.groundspeed == pytest.approx(math.hypot(v[0], v[1]), abs=tol)
        assert hud.throttle == round(st.thrust_norm * 100)
        assert msgs["SYSTEM_TIME"].time_unix_usec == int((1.7e9 + t) * 1e6)
        assert msgs["TIMESYNC"].ts1 == int(t * 1e9) and msgs["TIMESYNC"].tc1 == 0
        assert msgs["EXTENDED_SYS_STATE"].landed_state == 2  # in air
        hb = msgs["HEARTBEAT"]
        assert (hb.base_mode, hb.custom_mode, hb.system_status) == (157, HOLD_CUSTOM, 4)
        home = msgs["HOME_POSITION"]
        assert (home.x, home.y, home.z) == pytest.approx((3.0, -2.0, 0.0))  # ground below spawn
        gps = msgs["GPS_RAW_INT"]
        assert gps.fix_type == 3 and gps.vel == int(math.hypot(v[0], v[1]) * 100)
        est = msgs["ESTIMATOR_STATUS"]
        assert est.time_usec == int(t * 1e6) and est.flags == 0x37F  # position valid
        assert (est.pos_horiz_accuracy, est.pos_vert_accuracy) == pytest.approx((0.002, 0.002))
        assert set(msgs) >= set(ONBOARD_HZ) | {"AUTOPILOT_VERSION"}
    finally:
        rt.close()


def test_the_estimator_status_follows_the_noise_the_config_and_ekf2s_aiding() -> None:
    """ESTIMATOR_STATUS: the accuracy is the position noise (at least 2 mm) unless the config says
    otherwise; with neither external vision nor GNSS horizontal aiding there is no horizontal
    position (EKF2_EV_CTRL and EKF2_GPS_CTRL bit 0)."""
    from sim.config import SimConfig
    from sim.environment import SensorNoise
    from sim.estimator_status import EstimatorSpec
    from sim.runtime import VehicleRuntime

    def status(cfg: SimConfig, **params: float) -> Any:
        rt = VehicleRuntime(cfg, 0, boot_unix_s=0.0, transport_for=lambda lc, i: MemoryTransport())
        try:
            for name, value in params.items():
                rt.params.set(name, value)
            c, args = rt.endpoint.telemetry.builders[230](rt.endpoint.state(), 0.5)
            return mavlink2.MAVLink(None).decode(bytearray(rt.links[0].encoder.frame(c, *args)))
        finally:
            rt.close()

    noisy = status(SimConfig(noise=SensorNoise(pos_std_m=0.005)))
    assert (noisy.pos_horiz_accuracy, noisy.pos_vert_accuracy) == pytest.approx((0.005, 0.005))
    rtk_float = status(SimConfig(estimator=EstimatorSpec(horiz_accuracy_m=0.3)))
    assert (rtk_float.pos_horiz_accuracy, rtk_float.pos_vert_accuracy) == pytest.approx(
        (0.3, 0.002)
    )
    assert status(SimConfig(), EKF2_EV_CTRL=0).flags == 0x37F  # GNSS still aids
    dead_reckoning = status(SimConfig(), EKF2_EV_CTRL=0, EKF2_GPS_CTRL=0).flags
    assert dead_reckoning == 1 | 2 | 4 | 32 | 64  # no horizontal position, relative or absolute


def _recording_runtime() -> tuple[Any, list[bytes]]:
    from sim.config import SimConfig
    from sim.runtime import VehicleRuntime

    rt = VehicleRuntime(
        SimConfig(), 0, boot_unix_s=0.0, transport_for=lambda lc, i: MemoryTransport()
    )
    sent: list[bytes] = []
    for link in rt.links:
        link.send = lambda frame, now_s: sent.append(frame)  # type: ignore[method-assign]
    return rt, sent


def _decode_all(frames: list[bytes]) -> list[Any]:
    mav = mavlink2.MAVLink(None)
    return [m for f in frames for m in (mav.parse_buffer(f) or [])]


def test_request_message_answers_every_streamed_message_then_acks() -> None:
    rt, sent = _recording_runtime()
    try:
        link = rt.links[0]
        for msg_id in sorted(link.streams._streams):
            sent.clear()
            cmd = mavlink2.MAVLink_command_long_message(1, 1, 512, 0, msg_id, 0, 0, 0, 0, 0, 0)
            rt.endpoint.handle_datagram(link, pack(cmd), ("127.0.0.1", 1), rt.time_s)
            names = [m.get_type() for m in _decode_all(sent)]
            assert names[-1] == "COMMAND_ACK" and len(names) == 2, (msg_id, names)
            assert mavlink2.mavlink_map[msg_id].msgname == names[0]
    finally:
        rt.close()


def test_message_interval_commands_follow_px4s_mavlink_receiver() -> None:
    rt, sent = _recording_runtime()
    try:
        link = rt.links[0]

        def ack(command: int, *p: float) -> int:
            sent.clear()
            params = list(p) + [NAN] * (7 - len(p))
            msg = mavlink2.MAVLink_command_long_message(1, 1, command, 0, *params)
            rt.endpoint.handle_datagram(link, pack(msg), ("127.0.0.1", 1), rt.time_s)
            (a,) = [m for m in _decode_all(sent) if m.get_type() == "COMMAND_ACK"]
            return int(a.result)

        streams = link.streams
        assert ack(511, 30.4, 20000) == MAV_RESULT_ACCEPTED and streams.interval_s(30) == 0.02
        assert ack(511, 30, NAN) == MAV_RESULT_ACCEPTED and streams.interval_s(30) == 0.01
        assert ack(511, 30, math.inf) == MAV_RESULT_ACCEPTED and streams.interval_s(30) == 0.0
        assert ack(511, 30, 0) == MAV_RESULT_ACCEPTED and streams.interval_s(30) == 0.01
        assert ack(511, 30, 5000, 1) == MAV_RESULT_FAILED  # response target: not supported
        assert ack(511, 30, 5000, 0, 0, 0, 0, 1) == MAV_RESULT_FAILED
        assert streams.interval_s(30) == 0.01
        for bad_id in (0, 9999, NAN, -3):
            assert ack(511, bad_id, 1000) == MAV_RESULT_FAILED
        assert ack(512, 9999) == MAV_RESULT_DENIED  # nothing streams that message
        assert ack(512, NAN) == MAV_RESULT_DENIED
        assert ack(410) == MAV_RESULT_ACCEPTED
        assert [m.get_type() for m in _decode_all(sent)] == ["HOME_POSITION", "COMMAND_ACK"]
    finally:
        rt.close()


def test_long_statustexts_are_chunked_like_px4() -> None:
    """PX4's STATUSTEXT stream: one id per text, 50-byte chunks; MAVSDK joins them by id."""
    rt, sent = _recording_runtime()
    try:
        link = rt.links[0]
        for cmd in (
            mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0),
            mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        ):
            rt.endpoint.handle_datagram(link, pack(cmd), ("127.0.0.1", 1), rt.time_s)
        texts = [m for m in _decode_all(sent) if m.get_type() == "STATUSTEXT"]
        assert len(texts) == 4  # two chunks on each of the two links
        for link_texts in (texts[:2], texts[2:]):
            assert [m.chunk_seq for m in link_texts] == [0, 1]
            assert link_texts[0].id == link_texts[1].id != 0
            assert "".join(m.text for m in link_texts) == (
                "Arming denied: Resolve system health failures first\t"
            )
    finally:
        rt.close()


def test_stream_table_rates_exact_on_vehicle_time() -> None:
    st = StreamTable({30: 100.0, 32: 30.0, 1: 5.0, 242: 0.5})
    counts = {30: 0, 32: 0, 1: 0, 242: 0}
    t = 0.0
    for _ in range(4000):  # 400 Hz for 10 s
        for mid in st.pop_due(t):
            counts[mid] += 1
        t += 0.0025
    assert counts == {30: 1000, 32: 300, 1: 50, 242: 5}
    st.set_interval(30, -1, t)
    assert st.pop_due(t + 1.0) == [] or 30 not in st.pop_due(t + 1.0)
    st.set_interval(30, 0, t)
    assert st.interval_s(30) == 0.01
