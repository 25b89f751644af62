"""Seeded fuzzing of the simulator's MAVLink receive path, at the unit level.

Datagrams go straight into :meth:`VehicleEndpoint.handle_datagram` of a real vehicle (physics,
commander, navigator, parameters, missions, streams) whose links run on memory transports (no
socket, no process: this runs in the fast test run): random bytes; valid MAVLink 1 and 2 frames
cut short, bit-flipped, or mutated and re-checksummed; well-formed messages of every handled type
with random, NaN, infinite and huge field values; messages for other systems and components; several
frames and junk in one datagram. What must hold, whatever arrives:

- no exception leaves the endpoint, and its last-resort handler guard never has to act
  (``rx_handler_errors`` stays 0: every bad input is refused by a rule, not by luck);
- every kind of bad input moves its drop counter;
- the vehicle never receives a non-finite command (a trajectory may leave an axis out with NaN, as
  PX4's do, but carries no infinity and passes the position controller's input rule), and its
  state stays finite while it flies whatever the fuzzed setpoints that passed validation asked
  for;
- afterwards the vehicle still answers: a COMMAND_ACK to a plain command, and its 1 Hz HEARTBEAT.

Each case runs in well under 10 s; a failure prints the seed and packet index.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest
from conftest import GCS_COMPID, GCS_SYSID
from pymavlink.dialects.v10 import common as mavlink1
from pymavlink.dialects.v20 import common as mavlink2

from etmav.mav.wire import checksum
from sim.config import SimConfig
from sim.mav.link import MemoryTransport
from sim.modes import Mode
from sim.position_control import TrajectorySetpoint
from sim.runtime import VehicleRuntime

# Messages the endpoint acts on (everything else is counted as ignored).
HANDLED = (
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_ATTITUDE_TARGET",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "TIMESYNC",
    "PING",
    "MISSION_REQUEST_LIST",
    "HEARTBEAT",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_POSITION_TARGET_GLOBAL_INT",
    "SET_MODE",
    "MISSION_COUNT",
    "MISSION_ITEM_INT",
    "MISSION_ITEM",
    "MISSION_REQUEST_INT",
    "MISSION_REQUEST",
    "MISSION_CLEAR_ALL",
    "MISSION_SET_CURRENT",
    "MISSION_WRITE_PARTIAL_LIST",
    "MISSION_ACK",
    "FILE_TRANSFER_PROTOCOL",
)
COMMANDS = (20, 21, 22, 34, 176, 178, 192, 224, 300, 400, 410, 510, 511, 512, 519, 520, 183, 0)
FLOAT_SPECIALS = (
    math.nan,
    -math.nan,
    math.inf,
    -math.inf,
    3.4e38,
    -3.4e38,
    1e30,
    -1e-45,
    0.0,
    -0.0,
    1.0,
    0.5,
    21196.0,
    6.0,
    4.0,
    30.0,
    -1.0,
)
INT_RANGES = {
    "uint8_t": (0, 255),
    "int8_t": (-128, 127),
    "uint16_t": (0, 65535),
    "int16_t": (-32768, 32767),
    "uint32_t": (0, 2**32 - 1),
    "int32_t": (-(2**31), 2**31 - 1),
    "uint64_t": (0, 2**64 - 1),
    "int64_t": (-(2**63), 2**63 - 1),
}
PARAM_NAMES = (b"COM_OF_LOSS_T", b"MAV_SYS_ID", b"MPC_THR_HOVER", b"COM_OBL_RC_ACT", b"NOPE")
SYSID = 1


# -------------------------------------------------------------------------------------------------
# The vehicle under test, with its outgoing frames and actuator calls recorded


@dataclass
class Harness:
    rt: VehicleRuntime
    sent: list[bytes] = field(default_factory=list)
    actuator_calls: int = 0
    nonfinite_commands: list[tuple[str, tuple[Any, ...]]] = field(default_factory=list)

    @property
    def link(self) -> Any:
        return self.rt.links[0]

    @property
    def counters(self) -> dict[str, int]:
        return self.rt.endpoint.counters

    def feed(self, data: bytes) -> None:
        self.rt.endpoint.handle_datagram(self.link, data, ("127.0.0.1", 14540), self.rt.time_s)
        self.collect()

    def collect(self) -> None:
        for link in self.rt.links:
            t = link.transport
            assert isinstance(t, MemoryTransport)
            self.sent.extend(frame for frame, _addr in t.sent)
            t.sent.clear()

    def fly(self, seconds: float) -> None:
        self.rt.advance_to(self.rt.time_s + seconds)
        self.collect()

    def assert_state_finite(self, where: str) -> None:
        st = self.rt.vehicle.state
        values = (
            *st.pos_ned_m,
            *st.vel_ned_m_s,
            *st.quat_wxyz,
            *st.rates_frd_rad_s,
            *st.motor_thrust_n,
            st.thrust_norm,
        )
        assert all(math.isfinite(v) for v in values), f"non-finite vehicle state {where}: {st}"

    def decoded_sent(self) -> list[Any]:
        mav = mavlink2.MAVLink(None)
        out: list[Any] = []
        for frame in self.sent:
            out.extend(mav.parse_buffer(frame) or [])
        return out


def _numbers(args: Any) -> Iterator[float]:
    if isinstance(args, int | float):
        yield float(args)
    elif isinstance(args, tuple | list):
        for a in args:
            yield from _numbers(a)


def _numbers_of(args: Any) -> list[float]:
    out: list[float] = []
    for a in args:
        if isinstance(a, TrajectorySetpoint):
            if a.problem() is not None:
                return [math.inf]  # the position controller's input rule broken
            parts = (*a.pos_ned_m, *a.vel_ned_m_s, *a.accel_ned_m_s2, a.yaw_rad, a.yaw_rate_rad_s)
            out.extend(0.0 if math.isnan(x) else x for x in parts)  # NaN: not given, allowed
        elif a is not None and hasattr(a, "speed_xy_m_s"):
            out.extend(float(v) for v in vars(a).values())
        else:
            out.extend(_numbers(a))
    return out


def _harness() -> Harness:
    cfg = SimConfig(params={"COM_DISARM_PRFLT": -1.0})
    rt = VehicleRuntime(cfg, 0, boot_unix_s=0.0, transport_for=lambda lc, i: MemoryTransport())
    h = Harness(rt)
    vehicle = h.rt.vehicle
    for name in (
        "command_rates",
        "command_attitude",
        "command_trajectory",
        "command_motors_off",
    ):
        original = getattr(vehicle, name)

        def guarded(
            *args: Any, _name: str = name, _orig: Callable[..., Any] = original, **kw: Any
        ) -> Any:
            h.actuator_calls += 1
            if not all(math.isfinite(v) for v in _numbers_of((*args, *kw.values()))):
                h.nonfinite_commands.append((_name, args))
            return _orig(*args, **kw)

        setattr(vehicle, name, guarded)
    return h


@pytest.fixture
def harness() -> Iterator[Harness]:
    h = _harness()
    try:
        yield h
    finally:
        h.rt.close()


# -------------------------------------------------------------------------------------------------
# Packet makers


def _mav(version: int, seq: int = 0) -> Any:
    dialect = mavlink2 if version == 2 else mavlink1
    mav = dialect.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    mav.seq = seq & 0xFF
    return mav


def _cls(name: str, version: int) -> Any:
    dialect = mavlink2 if version == 2 else mavlink1
    return getattr(dialect, f"MAVLink_{name.lower()}_message")


def _pack(name: str, version: int, seq: int = 0, /, **fields: Any) -> bytes:
    cls = _cls(name, version)
    return bytes(cls(**fields).pack(_mav(version, seq)))


def _likely(addressed: str) -> dict[str, list[int]]:
    """Field values that reach deep into the handlers."""
    likely: dict[str, list[int]] = {
        "command": list(COMMANDS),
        # attitude masks, and position-target masks: MAVSDK's, force, everything ignored
        "type_mask": [0, 4, 7, 64, 128, 132, 129, 131, 255, 3576, 3527, 1479, 3135, 512, 4095],
        "coordinate_frame": [1, 7, 8, 9, 12, 5, 6, 0, 3],
        "param_type": [6, 9, 9, 1, 2, 3, 4, 5, 10, 0],
        "param_index": [-1, -1, 0, 3, 11, 12, 400],
        "tc1": [0, 0, 1],
        "mission_type": [0, 0, 1, 2, 255, 7],
        "seq": [0, 1, 2, 0, 65535],
        "count": [0, 1, 3, 600],
        "frame": [6, 3, 0, 5, 2, 1, 4],
    }
    if addressed == "us":
        likely["target_system"] = [SYSID, 0]
        likely["target_component"] = [1, 0]
    elif addressed == "foreign":
        likely["target_system"] = [2, 99, 255]
        likely["target_component"] = [2, 190, 250]
    return likely


def _random_fields(cls: Any, rng: random.Random, *, addressed: str) -> dict[str, Any]:
    """Every field of ``cls``: floats often special, ids and enums often meaningful.

    ``addressed``: ``"us"`` (target 1/0, component 1/0), ``"foreign"`` (another system or
    component) or ``"any"``.
    """
    likely = _likely(addressed)
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=False))
    out: dict[str, Any] = {}
    for name, typ in zip(cls.fieldnames, cls.fieldtypes, strict=False):
        n = lengths[name]

        def one(typ: str = typ, name: str = name) -> Any:
            if typ in ("float", "double"):
                if rng.random() < 0.5:
                    return rng.choice(FLOAT_SPECIALS)
                return rng.uniform(-50.0, 50.0)
            lo, hi = INT_RANGES[typ]
            if name in likely and rng.random() < 0.9:
                return max(lo, min(hi, rng.choice(likely[name])))
            return rng.randint(lo, hi)

        if typ == "char":
            if rng.random() < 0.6:
                out[name] = rng.choice(PARAM_NAMES)[:n]
            else:
                out[name] = bytes(rng.randrange(256) for _ in range(rng.randint(0, n)))
        elif n:
            out[name] = [one() for _ in range(n)]
        else:
            out[name] = one()
    if addressed == "foreign" and "target_system" in out:
        # foreign in system or in component (or both), never both ours
        if rng.random() < 0.5:
            out["target_system"] = rng.choice([2, 99, 255])
            out["target_component"] = rng.choice([0, 1, 190])
        else:
            out["target_system"] = rng.choice([0, SYSID])
            out["target_component"] = rng.choice([2, 190, 250])
    if cls.msgname == "SET_ATTITUDE_TARGET" and rng.random() < 0.5:
        out["thrust"] = rng.uniform(0.2, 0.8)  # so that some pass validation and fly
    return out


def _random_message(rng: random.Random, *, addressed: str = "any") -> bytes:
    version = 2 if rng.random() < 0.7 else 1
    # setpoints and commands are the paths to the motors: fuzz them most
    name = rng.choice(("SET_ATTITUDE_TARGET",) * 4 + ("COMMAND_LONG", "COMMAND_INT") + HANDLED)
    cls = _cls(name, version)
    return _pack(name, version, rng.randrange(256), **_random_fields(cls, rng, addressed=addressed))


def _reframe(frame: bytes, payload: bytes) -> bytes:
    """``frame`` with its payload replaced and the checksum recomputed (so it passes the CRC)."""
    if frame[0] == 0xFD:
        header = bytearray(frame[:10])
        msg_id = int.from_bytes(header[7:10], "little")
    else:
        header = bytearray(frame[:6])
        msg_id = header[5]
    header[1] = len(payload)
    cls = mavlink2.mavlink_map.get(msg_id)
    crc_extra = cls.crc_extra if cls is not None else 0
    crc = checksum(bytes(header[1:]) + payload, crc_extra)
    return bytes(header) + payload + struct.pack("<H", crc)


def _mutated(rng: random.Random, frame: bytes) -> tuple[bytes, str]:
    """A damaged copy of a valid frame and the kind of damage."""
    kind = rng.choice(("truncate", "bitflip", "payload", "length", "stx", "signed"))
    b = bytearray(frame)
    header_len = 10 if b[0] == 0xFD else 6
    if kind == "signed" and b[0] == 0xFD:  # a signed frame (nobody checks the signature)
        b[2] |= 0x01
        payload = bytes(b[header_len : header_len + b[1]])
        signature = bytes(rng.randrange(256) for _ in range(rng.choice((13, 13, 5))))
        return _reframe(bytes(b[:header_len]) + bytes(2), payload) + signature, kind
    if kind == "signed":
        kind = "bitflip"
    if kind == "truncate":
        return bytes(b[: rng.randrange(0, len(b))]), kind
    if kind == "bitflip":
        for _ in range(rng.randint(1, 3)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        return bytes(b), kind
    if kind == "payload":  # garbage payload of a random length, checksum made valid
        payload = bytes(rng.randrange(256) for _ in range(rng.randint(0, 80)))
        return _reframe(bytes(b[:header_len]) + bytes(2), payload), kind
    if kind == "length":  # length byte lies about the payload
        b[1] = rng.randrange(256)
        return bytes(b), kind
    b[0] = rng.choice((0xFD, 0xFE))  # a v2 frame announced as v1 or the other way round
    return bytes(b), kind


def _valid_corpus() -> list[bytes]:
    out = []
    for version in (1, 2):
        out += [
            _pack("COMMAND_LONG", version, 1, target_system=1, target_component=1, command=400,
                  confirmation=0, param1=1, param2=0, param3=0, param4=0, param5=0, param6=0,
                  param7=0),
            _pack("COMMAND_INT", version, 2, target_system=1, target_component=1, frame=0,
                  command=176, current=0, autocontinue=0, param1=1, param2=6, param3=0,
                  param4=0, x=0, y=0, z=0),
            _pack("SET_ATTITUDE_TARGET", version, 3, time_boot_ms=0, target_system=1,
                  target_component=1, type_mask=128, q=[1, 0, 0, 0], body_roll_rate=0.1,
                  body_pitch_rate=0.0, body_yaw_rate=0.0, thrust=0.5),
            _pack("PARAM_SET", version, 4, target_system=1, target_component=1,
                  param_id=b"COM_OF_LOSS_T", param_value=1.5, param_type=9),
            _pack("PARAM_REQUEST_READ", version, 5, target_system=1, target_component=1,
                  param_id=b"MAV_SYS_ID", param_index=-1),
            _pack("TIMESYNC", version, 6, tc1=0, ts1=123),
            _pack("PING", version, 7, time_usec=1, seq=2, target_system=0, target_component=0),
            _pack("HEARTBEAT", version, 8, type=6, autopilot=8, base_mode=0, custom_mode=0,
                  system_status=4, mavlink_version=3),
        ]  # fmt: skip
    return out


def _random_bytes(rng: random.Random) -> bytes:
    n = rng.choice((0, 1, 2, 3, rng.randint(4, 40), rng.randint(40, 400)))
    data = bytearray(rng.randrange(256) for _ in range(n))
    if data and rng.random() < 0.5:
        data[0] = rng.choice((0xFD, 0xFE))  # looks like the start of a frame
    return bytes(data)


# -------------------------------------------------------------------------------------------------
# Helpers that put the vehicle where fuzzed setpoints reach the motors


def _arm_offboard(h: Harness) -> None:
    for name, value in ((b"COM_OF_LOSS_T", 1.0), (b"COM_OBL_RC_ACT", 5)):  # fuzzing may change them
        h.feed(
            _pack("PARAM_SET", 2, target_system=1, target_component=1, param_id=name,
                  param_value=float(value), param_type=9 if name == b"COM_OF_LOSS_T" else 6)
        )  # fmt: skip
    h.feed(
        _pack("SET_ATTITUDE_TARGET", 2, time_boot_ms=0, target_system=1, target_component=1,
              type_mask=128, q=[1, 0, 0, 0], body_roll_rate=0.0, body_pitch_rate=0.0,
              body_yaw_rate=0.0, thrust=0.6)
    )  # fmt: skip
    for command, params in ((400, (1, 0)), (176, (1, 6, 0))):
        p = list(params) + [0.0] * (7 - len(params))
        h.feed(
            _pack("COMMAND_LONG", 2, target_system=1, target_component=1, command=command,
                  confirmation=0, param1=p[0], param2=p[1], param3=p[2], param4=p[3],
                  param5=p[4], param6=p[5], param7=p[6])
        )  # fmt: skip


def _still_answers(h: Harness) -> None:
    """A plain command gets its ACK, and the 1 Hz HEARTBEAT keeps coming."""
    h.sent.clear()
    h.feed(
        _pack("COMMAND_LONG", 2, target_system=1, target_component=1, command=512,
              confirmation=0, param1=148, param2=0, param3=0, param4=0, param5=0, param6=0,
              param7=0)
    )  # fmt: skip
    h.fly(1.2)
    msgs = h.decoded_sent()
    acks = [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == 512]
    assert acks and acks[0].result == 0, "no ACCEPTED COMMAND_ACK after the fuzzing"
    assert (acks[0].target_system, acks[0].target_component) == (GCS_SYSID, GCS_COMPID)
    assert any(m.get_type() == "AUTOPILOT_VERSION" for m in msgs)
    beats = [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == SYSID]
    assert beats, "no HEARTBEAT after the fuzzing"
    assert (beats[-1].type, beats[-1].autopilot) == (2, 12)


def _check_rules(h: Harness) -> None:
    assert h.counters.get("rx_handler_errors", 0) == 0, h.counters
    assert not h.nonfinite_commands, h.nonfinite_commands[:3]
    h.assert_state_finite("at the end")


# -------------------------------------------------------------------------------------------------
# The cases


@pytest.mark.parametrize("seed", [1, 2])
def test_random_bytes_and_damaged_frames_are_dropped_and_counted(
    harness: Harness, seed: int
) -> None:
    rng = random.Random(seed)
    corpus = _valid_corpus()
    kinds: dict[str, int] = {}
    for k in range(10000):
        pick = rng.random()
        if pick < 0.3:
            data = _random_bytes(rng)
        elif pick < 0.85:
            data, kind = _mutated(rng, rng.choice(corpus))
            kinds[kind] = kinds.get(kind, 0) + 1
        else:  # several frames, damaged ones and junk in one datagram
            parts = [rng.choice(corpus), _mutated(rng, rng.choice(corpus))[0], _random_bytes(rng)]
            rng.shuffle(parts)
            data = b"".join(parts)
        try:
            harness.feed(data)
        except Exception as exc:  # pragma: no cover - the failure message
            raise AssertionError(f"seed {seed}, packet {k}: {data.hex()} raised {exc!r}") from exc
        if k % 100 == 0:
            harness.fly(0.02)
            harness.assert_state_finite(f"seed {seed}, packet {k}")
    c = harness.counters
    for counter in ("rx_junk", "rx_truncated", "rx_bad_crc"):
        assert c.get(counter, 0) > 100, (counter, c)
    garbage = ("rx_malformed", "rx_ignored", "rx_unknown_message")
    assert sum(c.get(k, 0) for k in garbage) > 0, c  # re-checksummed garbage
    assert c.get("rx_messages", 0) > 500, c  # the intact frames among them were still read
    assert min(kinds.values()) > 300, kinds
    _check_rules(harness)
    _still_answers(harness)


@pytest.mark.parametrize("seed", [3, 4])
def test_every_handled_message_with_wild_values_never_reaches_the_motors_non_finite(
    harness: Harness, seed: int
) -> None:
    rng = random.Random(seed)
    applied_before = 0
    for k in range(20000):
        if k % 250 == 0:
            _arm_offboard(harness)  # keep the setpoint path to the motors open
        data = _random_message(rng, addressed="us" if rng.random() < 0.9 else "any")
        try:
            harness.feed(data)
        except Exception as exc:  # pragma: no cover - the failure message
            raise AssertionError(f"seed {seed}, packet {k}: {data.hex()} raised {exc!r}") from exc
        if k % 40 == 0:
            harness.fly(0.01)
            harness.assert_state_finite(f"seed {seed}, packet {k}")
        if k == 10000:
            applied_before = harness.actuator_calls
    c = harness.counters
    assert c.get("rx_commands", 0) > 1000 and c.get("rx_setpoints", 0) > 300, c
    assert c.get("rx_setpoint_nonfinite", 0) > 100, c  # NaN / inf setpoints refused
    assert c.get("rx_setpoint_no_thrust", 0) > 10 and c.get("rx_setpoint_bad_quaternion", 0) > 10
    assert c.get("rx_param_rejected", 0) > 10 and c.get("rx_param_unknown", 0) > 10, c
    assert harness.actuator_calls > applied_before + 100  # setpoints did fly the vehicle
    _check_rules(harness)
    _still_answers(harness)


def test_foreign_addressed_messages_change_nothing(harness: Harness) -> None:
    rng = random.Random(5)
    cm = harness.rt.commander
    params_before = {n: harness.rt.params[n] for n in harness.rt.params.names}
    for k in range(3000):
        name = rng.choice(
            ("COMMAND_LONG", "COMMAND_INT", "SET_ATTITUDE_TARGET", "PARAM_SET",
             "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "MISSION_REQUEST_LIST")
        )  # fmt: skip
        version = 2 if k % 3 else 1
        cls = _cls(name, version)
        fields = _random_fields(cls, rng, addressed="foreign")
        if fields.get("command") in (519, 520):  # PX4: for any component of our system
            fields["target_system"] = 99
        harness.sent.clear()
        harness.feed(_pack(name, version, k, **fields))
        answers = harness.decoded_sent()
        if name.startswith("COMMAND_"):
            # PX4 answers a command for someone else with COMMAND_ACK FAILED, and nothing more
            assert [(m.get_type(), m.result, m.target_system) for m in answers] == [
                ("COMMAND_ACK", 4, GCS_SYSID)
            ], answers
        else:
            assert not answers, f"answered a message for {fields['target_system']}/" + str(
                fields["target_component"]
            )
        if k % 100 == 0:
            harness.fly(0.02)
    assert not cm.armed and cm.mode is Mode.HOLD and cm.setpoint is None
    assert {n: harness.rt.params[n] for n in harness.rt.params.names} == params_before
    assert harness.counters.get("rx_foreign", 0) == 3000
    _check_rules(harness)
    _still_answers(harness)
