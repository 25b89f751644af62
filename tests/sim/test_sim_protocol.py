"""PX4's protocol rules, checked on the simulator: first as pure units (commander with a fake
actuator and hand-moved time, encoder against pymavlink byte for byte, fault channels, stream tables),
then end to end over loopback with pymavlink against ``python -m sim`` at a speed factor.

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
from conftest import NAN, MavClient, SimProcess, pack
from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.generator.mavcrc import x25crc

from etmav.mav.wire import Encoder, MessageSpec, split_datagram, x25_crc
from etmav.mav.wire import spec as codec
from sim.airframe import Airframe
from sim.commander import Commander
from sim.faults import FaultChannel, FaultSpec
from sim.mav import telemetry as ep
from sim.mav.link import StreamTable
from sim.modes import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    Mode,
)
from sim.params import MAV_PARAM_TYPE_INT32, ParamStore, from_wire, wire_value
from sim.setpoints import validate_attitude_target

pytestmark = pytest.mark.sitl  # every test here starts the simulator or binds a socket

HOLD_CUSTOM = 50593792
OFFBOARD_CUSTOM = 393216
RETURN_CUSTOM = 84148224


# =================================================================================================
# Units: commander


class FakeActuator:
    def __init__(self) -> None:
        self.calls: list[tuple[str, tuple[Any, ...]]] = []

    def command_motors_off(self) -> None:
        self.calls.append(("off", ()))

    def command_rates(self, rates: Any, thrust: float) -> None:
        assert all(math.isfinite(x) for x in rates) and math.isfinite(thrust)
        self.calls.append(("rates", (tuple(rates), thrust)))

    def command_attitude(self, q: Any, thrust: float, yaw_rate: float | None = None) -> None:
        assert all(math.isfinite(x) for x in q) and math.isfinite(thrust)
        self.calls.append(("attitude", (tuple(q), thrust, yaw_rate)))

    def command_trajectory(self, sp: Any, limits: Any = None) -> None:
        assert sp.problem() is None
        # what the tests look at: a position hold, or a velocity (per axis, NaN = not given)
        if all(math.isfinite(x) for x in sp.pos_ned_m):
            self.calls.append(("position", (tuple(sp.pos_ned_m), sp.yaw_rad)))
        else:
            self.calls.append(("velocity", (tuple(sp.vel_ned_m_s), sp.yaw_rad)))

    @property
    def last(self) -> str:
        return self.calls[-1][0]


class FakeState:
    def __init__(self, landed: bool = True, z: float = 0.0) -> None:
        self.pos_ned_m = (0.0, 0.0, z)
        self.quat_wxyz = (1.0, 0.0, 0.0, 0.0)
        self.landed = landed


def _cmd(c: Commander, command: int, *p: float, t: float, st: FakeState) -> int:
    params = list(p) + [NAN] * (7 - len(p))
    return c.handle_command(command, params, t, st).result


def _sp(t: float, thrust: float = 0.6) -> Any:
    sp = validate_attitude_target(t, 128, (0, 0, 0, 0), (0.0, 0.0, 0.0), thrust)
    assert not isinstance(sp, str)
    return sp


def _run(c: Commander, st: FakeState, t0: float, t1: float, dt: float = 0.01) -> float:
    t = t0
    while t < t1 - 1e-12:
        t = round(t + dt, 9)
        c.tick(t, st)
    return t


def test_commander_boots_in_hold_disarmed_with_px4_heartbeat_fields() -> None:
    c = Commander(ParamStore(), FakeActuator())
    assert (c.mode, c.armed, c.custom_mode, c.base_mode, c.system_status) == (
        Mode.HOLD,
        False,
        HOLD_CUSTOM,
        29,
        3,
    )
    for mode, custom, base in [
        (Mode.MANUAL, 65536, 81),  # PX4: MANUAL_INPUT | STABILIZE on a multicopter
        (Mode.POSCTL, 196608, 89),  # + GUIDED
        (Mode.TAKEOFF, 33816576, 29),
        (Mode.LAND, 100925440, 29),
        (Mode.RETURN, RETURN_CUSTOM, 29),
        (Mode.OFFBOARD, OFFBOARD_CUSTOM, 29),  # PX4: AUTO | GUIDED | STABILIZE, as the auto modes
    ]:
        assert (mode.custom_mode, mode.base_flags) == (custom, base)


def test_offboard_refused_when_armed_without_signal_and_accepted_with_it() -> None:
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState()
    assert _cmd(c, 400, 1, 0, t=0.0, st=st) == MAV_RESULT_ACCEPTED
    assert _cmd(c, 176, 1, 6, 0, t=0.1, st=st) == MAV_RESULT_TEMPORARILY_REJECTED
    assert [s.text for s in c.outbox][-1] == "Switching to Offboard is currently not available\t"
    assert c.mode is Mode.HOLD
    c.on_setpoint(_sp(0.2), st)
    assert _cmd(c, 176, 1, 6, 0, t=0.25, st=st) == MAV_RESULT_ACCEPTED
    assert c.mode is Mode.OFFBOARD and act.last == "rates"


def test_setpoints_without_thrust_are_no_proof_of_life() -> None:
    assert validate_attitude_target(0.0, 128 | 64, (0, 0, 0, 0), (0, 0, 0), 0.5) == "no_thrust"
    assert (
        validate_attitude_target(0.0, 128 | 1, (0, 0, 0, 0), (0, 0, 0), 0.5) == "rates_incomplete"
    )
    assert validate_attitude_target(0.0, 128, (0, 0, 0, 0), (NAN, 0, 0), 0.5) == "nonfinite"
    assert validate_attitude_target(0.0, 128, (0, 0, 0, 0), (0, 0, 0), math.inf) == "nonfinite"
    assert validate_attitude_target(0.0, 0, (NAN, 0, 0, 0), (0, 0, 0), 0.5) == "nonfinite"
    assert validate_attitude_target(0.0, 0, (0, 0, 0, 0), (0, 0, 0), 0.5) == "bad_quaternion"
    # ignored fields may hold anything, even NaN
    sp = validate_attitude_target(0.0, 128 | 4, (NAN,) * 4, (0.1, 0.2, NAN), 2.0)
    assert not isinstance(sp, str)
    assert sp.rates_frd_rad_s == (0.1, 0.2, 0.0) and sp.thrust_norm == 1.0
    sp = validate_attitude_target(0.0, 7, (1.2, 0, 0, 0), (NAN,) * 3, 0.5)
    assert not isinstance(sp, str) and sp.quat_wxyz == (1.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("loss_t", [0.5, 1.0, 2.0])
def test_offboard_loss_holds_within_loss_time_then_fallback(loss_t: float) -> None:
    params = ParamStore(values={"COM_OF_LOSS_T": loss_t})
    act = FakeActuator()
    c = Commander(params, act)
    st = FakeState(landed=False, z=-3.0)
    c.on_setpoint(_sp(0.0), st)
    _cmd(c, 400, 1, t=0.0, st=st)
    _cmd(c, 176, 1, 6, t=0.0, st=st)
    t = 0.0
    while t < 1.0:  # 20 Hz stream
        t = _run(c, st, t, t + 0.05)
        c.on_setpoint(_sp(t), st)
    last = t
    while c.mode is Mode.OFFBOARD:
        t = _run(c, st, t, t + 0.01)
    assert loss_t <= t - last <= loss_t + 0.011
    assert c.mode is Mode.HOLD and c.system_status == 5 and act.last == "position"
    texts = [s.text for s in c.outbox]
    assert texts[-1] == "Failsafe activated, entering Hold for 5 seconds\t"
    # after COM_FAIL_ACT_T: NAV_RCL_ACT (Return), since the Position fallback needs RC
    fs = t
    while c.mode is Mode.HOLD:
        t = _run(c, st, t, t + 0.01)
    assert t - fs == pytest.approx(5.0, abs=0.011)
    assert c.mode is Mode.RETURN and c.user_mode is Mode.RETURN and c.system_status == 4
    assert [s.text for s in c.outbox][-2:] == [
        "Failsafe activated\t",
        "RTL: start return at 491 m (3 m above destination)\t",  # home 488 m AMSL, here 3 m
    ]
    # the stream coming back does not undo a failsafe action that has run
    c.on_setpoint(_sp(t), st)
    _run(c, st, t, t + 0.1)
    assert c.mode is Mode.RETURN


def test_offboard_signal_back_during_hold_delay_resumes_offboard_and_user_mode_wins() -> None:
    c = Commander(ParamStore(), FakeActuator())
    st = FakeState(landed=False, z=-3.0)
    c.on_setpoint(_sp(0.0), st)
    _cmd(c, 400, 1, t=0.0, st=st)
    _cmd(c, 176, 1, 6, t=0.0, st=st)
    t = _run(c, st, 0.0, 1.5)
    assert c.mode is Mode.HOLD and c.failsafe is not None
    c.on_setpoint(_sp(t), st)
    assert c.mode is Mode.OFFBOARD and c.failsafe is None
    t = _run(c, st, t, t + 1.5)
    assert c.mode is Mode.HOLD
    assert _cmd(c, 176, 1, 4, 6, t=t, st=st) == MAV_RESULT_ACCEPTED  # user: LAND
    t = _run(c, st, t, t + 6.0)
    assert c.mode is Mode.LAND and c.failsafe is None


def test_fallback_parameters_are_honoured() -> None:
    for act_param, expect in [(4, Mode.LAND), (5, Mode.HOLD), (3, Mode.RETURN)]:
        c = Commander(
            ParamStore(values={"COM_OBL_RC_ACT": act_param, "COM_FAIL_ACT_T": 0.0}), FakeActuator()
        )
        st = FakeState(landed=False, z=-3.0)
        c.on_setpoint(_sp(0.0), st)
        _cmd(c, 400, 1, t=0.0, st=st)
        _cmd(c, 176, 1, 6, t=0.0, st=st)
        _run(c, st, 0.0, 1.1)
        assert c.mode is expect and c.user_mode is expect
    # Disarm (7) and Terminate (6) are never delayed by a Hold (PX4's failsafe framework)
    for act_param in (7, 6):
        c = Commander(ParamStore(values={"COM_OBL_RC_ACT": act_param}), FakeActuator())
        st = FakeState(landed=False, z=-3.0)
        c.on_setpoint(_sp(0.0), st)
        _cmd(c, 400, 1, t=0.0, st=st)
        _cmd(c, 176, 1, 6, t=0.0, st=st)
        _run(c, st, 0.0, 1.011)
        assert not c.armed and c.mode is Mode.OFFBOARD  # the mode stays: PX4 disarms in it
        assert [s.text for s in c.outbox][-2:] == ["Failsafe activated\t", "Disarmed by failsafe\t"]


def test_auto_disarm_preflight_and_after_landing() -> None:
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState(landed=True)
    _cmd(c, 400, 1, t=0.0, st=st)
    t = 0.0
    while c.armed:
        t = _run(c, st, t, t + 0.01)
    assert t == pytest.approx(11.0, abs=0.011)  # COM_DISARM_PRFLT 10 s + land detector 1 s
    assert c.outbox[-1].text == "Disarmed by auto preflight disarming\t" and act.last == "off"

    _cmd(c, 400, 1, t=t, st=st)
    st.landed = False
    t = _run(c, st, t, t + 3.0)
    assert c.takeoff_detected
    # disarm in the air: refused unless forced
    assert _cmd(c, 400, 0, t=t, st=st) == MAV_RESULT_TEMPORARILY_REJECTED
    assert c.outbox[-1].text == "Disarming denied: not landed\t" and c.armed
    assert _cmd(c, 21, t=t, st=st) == MAV_RESULT_ACCEPTED and act.last == "velocity"
    t = _run(c, st, t, t + 2.0)
    st.landed = True
    landed_at = t
    while c.armed:
        t = _run(c, st, t, t + 0.01)
    assert t - landed_at == pytest.approx(2.0, abs=0.021)
    assert c.outbox[-1].text == "Disarmed by landing\t"


def test_forced_disarm_in_air_and_nan_params_never_crash() -> None:
    c = Commander(ParamStore(), FakeActuator())
    st = FakeState(landed=False, z=-5.0)
    # PX4: lroundf(param1) must be 0 or 1, else "Unsupported ARM_DISARM param" (UNSUPPORTED)
    assert _cmd(c, 400, NAN, t=0.0, st=st) == MAV_RESULT_UNSUPPORTED
    assert _cmd(c, 400, 1.5, t=0.0, st=st) == MAV_RESULT_UNSUPPORTED and not c.armed
    assert c.outbox[-1].text == "Unsupported ARM_DISARM param: 1.500\t"
    assert _cmd(c, 400, 0.4, t=0.0, st=st) == MAV_RESULT_ACCEPTED and not c.armed  # 0: disarm
    assert _cmd(c, 176, t=0.0, st=st) == MAV_RESULT_UNSUPPORTED  # all NaN
    assert _cmd(c, 176, 1, NAN, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED
    assert _cmd(c, 176, 1, 9, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED  # unknown main
    assert _cmd(c, 176, 1, 4, 4, t=0.0, st=st) == MAV_RESULT_ACCEPTED  # disarmed: any mode
    assert c.prearm_failure(0.0) == "No valid mission available"  # ... but no arming in it
    assert _cmd(c, 22, t=0.0, st=st) == MAV_RESULT_ACCEPTED  # NaN = default altitude
    assert _cmd(c, 183, t=0.0, st=st) == MAV_RESULT_UNSUPPORTED
    c.arm(0.0, st, "Armed", in_air=True)
    assert _cmd(c, 400, 0, 21196, t=0.1, st=st) == MAV_RESULT_ACCEPTED and not c.armed


def test_statustexts_and_acks_in_px4s_words() -> None:
    """The texts of PX4's Commander / failsafe framework (tab-terminated: they are also events),
    and its COMMAND_ACK results for the same requests."""
    c = Commander(ParamStore(), FakeActuator())
    st = FakeState()
    texts = lambda: [s.text for s in c.outbox]
    # arming in OFFBOARD without a signal: a failing check; PX4 names none in the STATUSTEXT
    assert _cmd(c, 176, 1, 6, t=0.0, st=st) == MAV_RESULT_ACCEPTED  # disarmed: any mode
    assert _cmd(c, 400, 1, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED
    assert texts()[-1] == "Arming denied: Resolve system health failures first\t"
    for main, sub in ((4, 6), (4, 5)):  # Land and Return prevent arming
        assert _cmd(c, 176, 1, main, sub, t=0.0, st=st) == MAV_RESULT_ACCEPTED
        assert _cmd(c, 400, 1, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED and not c.armed
        assert c.prearm_failure(0.0) == "Mode not suitable for arming"
    # modes PX4 has but the simulator does not fly, and unknown AUTO sub modes
    for (main, sub), text in [
        ((2, 0), "Switching to Altitude is currently not available\t"),
        ((7, 0), "Switching to Stabilized is currently not available\t"),
        ((4, 1), "Unsupported auto mode\t"),
        ((4, 10), "Unsupported auto mode\t"),
    ]:
        assert _cmd(c, 176, 1, main, sub, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED
        assert texts()[-1] == text
    n = len(c.outbox)
    assert _cmd(c, 176, 1, 99, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED  # (PX4.md)
    assert len(c.outbox) == n  # no words for it in PX4
    assert _cmd(c, 176, 1, 4, 3, t=0.0, st=st) == MAV_RESULT_ACCEPTED
    assert len(c.outbox) == n  # PX4 says nothing about a mode change itself
    assert _cmd(c, 400, 0.6, t=0.0, st=st) == MAV_RESULT_ACCEPTED and c.armed  # lroundf
    assert texts()[-1] == "Armed by external command\t"
    st.landed = False
    _run(c, st, 0.0, 0.1)
    assert texts()[-1] == "Takeoff detected\t"
    assert _cmd(c, 21, t=0.1, st=st) == MAV_RESULT_ACCEPTED
    assert texts()[-1] == "Landing at current position\t"
    assert _cmd(c, 20, t=0.1, st=st) == MAV_RESULT_ACCEPTED
    assert texts()[-1] == "Returning to launch\t"
    assert _cmd(c, 400, 0, 21195.6, t=0.1, st=st) == MAV_RESULT_ACCEPTED and not c.armed
    assert texts()[-1] == "Disarmed by external command\t"


def test_failsafe_without_hold_when_com_fail_act_t_is_zero() -> None:
    c = Commander(ParamStore(values={"COM_FAIL_ACT_T": 0.0}), FakeActuator())
    st = FakeState(landed=False, z=-3.0)
    c.on_setpoint(_sp(0.0), st)
    _cmd(c, 400, 1, t=0.0, st=st)
    _cmd(c, 176, 1, 6, t=0.0, st=st)
    t = 0.0
    while c.mode is Mode.OFFBOARD:
        t = _run(c, st, t, t + 0.01)
    assert c.mode is Mode.RETURN and t == pytest.approx(1.0, abs=0.011)  # straight to the action
    assert [s.text for s in c.outbox][-2].startswith("Failsafe activated\t")
    assert [s.text for s in c.outbox][-1].startswith("RTL: start return at")
    assert not any("entering Hold" in s.text for s in c.outbox)


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds() -> None:
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState()
    _cmd(c, 22, t=0.0, st=st)
    _cmd(c, 400, 1, t=0.0, st=st)
    assert c.mode is Mode.TAKEOFF and act.calls[-1] == ("position", ((0.0, 0.0, -2.5), 0.0))
    st.landed, st.pos_ned_m = False, (0.0, 0.0, -2.45)
    c.tick(1.0, st)
    assert c.mode is Mode.HOLD and act.calls[-1] == ("position", ((0.0, 0.0, -2.5), 0.0))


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
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths))
    for name, typ in zip(cls.fieldnames, cls.fieldtypes):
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


def test_telemetry_is_the_true_state_at_vehicle_time() -> None:
    """Every streamed message, decoded by pymavlink, carries the vehicle's true state (noise-free
    config) stamped with its simulated time, in PX4's units and frames."""
    from conftest import free_port_offset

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
    cfg = SimConfig(spawns=(spawn,), local_origin="world").with_port_offset(free_port_offset(1))
    rt = VehicleRuntime(cfg, 0, boot_unix_s=1.7e9)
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
        assert set(msgs) >= set(ONBOARD_HZ) | {"AUTOPILOT_VERSION"}
    finally:
        rt.close()


def _recording_runtime() -> tuple[Any, list[bytes]]:
    from conftest import free_port_offset

    from sim.config import SimConfig
    from sim.runtime import VehicleRuntime

    rt = VehicleRuntime(SimConfig().with_port_offset(free_port_offset(1)), 0, boot_unix_s=0.0)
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


def test_posctl_and_manual_hold_position_like_hold() -> None:
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState(landed=False, z=-4.0)
    c.arm(0.0, st, "Armed", in_air=True)
    for main in (3, 1):
        st.pos_ned_m = (1.0 * main, 2.0, -4.0)
        assert _cmd(c, 176, 1, main, 0, t=0.1, st=st) == MAV_RESULT_ACCEPTED
        assert act.calls[-1] == ("position", ((1.0 * main, 2.0, -4.0), 0.0))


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


# PX4's "onboard" profile (PX4.md), plus the simulated GNSS at 5 Hz and the fixed 1 Hz heartbeat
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
    "HEARTBEAT": 1,
}


def _rate(ts: list[float], lo: float, hi: float) -> float:
    n = sum(1 for t in ts if lo <= t < hi)
    return n / (hi - lo)


def _mean_rate(ts: list[float]) -> float:
    """Messages per vehicle second from the mean spacing of consecutive stamps (a dropped or
    extra message shows as a rate error of 1/(n-1))."""
    return (len(ts) - 1) / (ts[-1] - ts[0])


# PX4's "normal" profile on the ground-station link (0: not streamed there)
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
    "HEARTBEAT": 1,
    "ATTITUDE_QUATERNION": 0,
    "HIGHRES_IMU": 0,
    "ODOMETRY": 0,
}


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
