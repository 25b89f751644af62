"""PX4's commander rules as pure units: the commander with a fake actuator and hand-moved time.

Timing assertions use the vehicle's own clock (time_boot_ms / time_usec / TIMESYNC), never the
wall, so they hold on a loaded machine.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from conftest import NAN

from sim.commander import Commander
from sim.modes import (
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    Mode,
)
from sim.params import ParamStore
from sim.setpoints import validate_attitude_target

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

    def texts() -> list[str]:
        return [s.text for s in c.outbox]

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
    assert _cmd(c, 176, 1, 99, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED  # (as PX4 answers)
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
    assert texts()[-2:] == [
        "Returning to launch\t",
        "RTL: start return at 488 m (0 m above destination)\t",  # on the ground, at home
    ]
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


def test_posctl_and_manual_hold_position_like_hold() -> None:
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState(landed=False, z=-4.0)
    c.arm(0.0, st, "Armed", in_air=True)
    for main in (3, 1):
        st.pos_ned_m = (1.0 * main, 2.0, -4.0)
        assert _cmd(c, 176, 1, main, 0, t=0.1, st=st) == MAV_RESULT_ACCEPTED
        assert act.calls[-1] == ("position", ((1.0 * main, 2.0, -4.0), 0.0))


# =================================================================================================
# Units: after landing, around take-off, Return, reposition (PX4's commander and navigator)

HOME_AMSL = 488.0  # the default GeoReference: the ground at the NED origin


def _texts(c: Commander) -> list[str]:
    return [s.text for s in c.outbox]


def test_a_vehicle_that_landed_in_land_or_return_arms_again() -> None:
    """PX4's UserModeIntention::onDisarm: disarming goes back to the last mode chosen that
    allows arming (Hold at boot), so Land and Return do not lock the vehicle on the ground."""
    for mode_cmd in (21, 20):  # NAV_LAND, NAV_RETURN_TO_LAUNCH
        c = Commander(ParamStore(), FakeActuator())
        st = FakeState(landed=True)
        _cmd(c, 400, 1, t=0.0, st=st)
        st.landed, st.pos_ned_m = False, (0.0, 0.0, -3.0)
        t = _run(c, st, 0.0, 1.0)
        assert _cmd(c, mode_cmd, t=t, st=st) == MAV_RESULT_ACCEPTED
        st.landed, st.pos_ned_m = True, (0.0, 0.0, 0.0)
        t = _run(c, st, t, t + 2.5)
        assert not c.armed and c.mode is Mode.HOLD and c.user_mode is Mode.HOLD
        assert _cmd(c, 400, 1, t=t, st=st) == MAV_RESULT_ACCEPTED and c.armed
    # the intention is the last mode chosen that allows arming, not always Hold
    c = Commander(ParamStore(), FakeActuator())
    st = FakeState(landed=True)
    c.on_setpoint(_sp(0.0), st)
    _cmd(c, 176, 1, 6, t=0.0, st=st)  # OFFBOARD
    _cmd(c, 176, 1, 4, 6, t=0.0, st=st)  # then LAND, which prevents arming
    _cmd(c, 400, 1, t=0.0, st=st)  # refused in LAND
    assert c.mode_after_disarm is Mode.OFFBOARD


def test_takeoff_altitude_is_one_shot_with_px4s_texts() -> None:
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState()
    _cmd(c, 400, 1, t=0.0, st=st)
    assert _cmd(c, 22, *[NAN] * 6, HOME_AMSL + 6.0, t=0.0, st=st) == MAV_RESULT_ACCEPTED
    assert act.calls[-1][1][0] == (0.0, 0.0, -6.0) and not _texts(c)[-1].startswith("Using")
    st.landed, st.pos_ned_m = False, (0.0, 0.0, -5.95)
    t = _run(c, st, 0.0, 0.05)
    assert c.mode is Mode.HOLD and act.calls[-1] == ("position", ((0.0, 0.0, -6.0), 0.0))
    # the next take-off without an altitude: the default, not the 6 m of the last one
    st.pos_ned_m = (0.0, 0.0, -1.0)
    _cmd(c, 22, t=t, st=st)
    assert act.calls[-1][1][0] == (0.0, 0.0, -2.5)
    assert _texts(c)[-1] == "Using default takeoff altitude: 2.50 m\t"
    # below MIS_TAKEOFF_ALT (MAVProxy's "takeoff 5" sends 5 m AMSL): the minimum
    _cmd(c, 22, *[NAN] * 6, 5.0, t=t, st=st)
    assert _texts(c)[-1] == "Using minimum takeoff altitude: 2.50 m\t"
    # already above it: stay there
    st.pos_ned_m = (0.0, 0.0, -8.0)
    _cmd(c, 22, t=t, st=st)
    assert _texts(c)[-2:] == [
        "Using default takeoff altitude: 2.50 m\t",
        "Already higher than takeoff altitude\t",
    ]
    assert act.calls[-1][1][0] == (0.0, 0.0, -8.0)


def test_takeoff_altitude_given_while_disarmed_is_used_when_armed() -> None:
    """QGC's order: take-off commanded first, arming after; PX4's navigator starts the take-off
    (and says which altitude) only once armed."""
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState()
    assert _cmd(c, 22, *[NAN] * 6, HOME_AMSL + 4.0, t=0.0, st=st) == MAV_RESULT_ACCEPTED
    assert not any(t.startswith("Using") for t in _texts(c))
    _cmd(c, 400, 1, t=0.0, st=st)
    assert c.mode is Mode.TAKEOFF and act.calls[-1][1][0] == (0.0, 0.0, -4.0)
    assert not any(t.startswith("Using") for t in _texts(c))


def test_return_climbs_flies_home_and_lands_there() -> None:
    act = FakeActuator()
    params = ParamStore(values={"RTL_RETURN_ALT": 20.0, "RTL_DESCEND_ALT": 10.0})
    c = Commander(params, act)
    st = FakeState(landed=False, z=-5.0)
    c.arm(0.0, st, "Armed", in_air=True)
    st.pos_ned_m = (30.0, 40.0, -5.0)  # 50 m from home: beyond RTL_MIN_DIST, no cone
    assert _cmd(c, 20, t=0.0, st=st) == MAV_RESULT_ACCEPTED
    assert _texts(c)[-2:] == [
        "Returning to launch\t",
        "RTL: start return at 508 m (20 m above destination)\t",
    ]
    assert act.calls[-1][1][0] == (30.0, 40.0, -20.0)  # climb where it is
    st.pos_ned_m = (30.0, 40.0, -19.5)
    t = _run(c, st, 0.0, 0.02)
    kind, (target, yaw) = act.calls[-1]
    assert target == (0.0, 0.0, -20.0) and yaw == pytest.approx(math.atan2(-40.0, -30.0))
    st.pos_ned_m = (0.5, 0.5, -20.0)  # over home: descend to RTL_DESCEND_ALT
    t = _run(c, st, t, t + 0.02)
    assert act.calls[-1][1][0] == (0.0, 0.0, -10.0)
    st.pos_ned_m = (0.1, 0.0, -10.2)
    t = _run(c, st, t, t + 0.03)  # RTL_LAND_DELAY 0: land at once, at home
    assert _texts(c)[-1] == "RTL: land at destination\t"
    kind, (vel, _yaw) = act.calls[-1]
    assert kind == "velocity" and vel[2] == 1.5  # MPC_Z_V_AUTO_DN above MPC_LAND_ALT1
    nav = c.navigator
    assert nav.return_phase is not None and nav.return_phase.name == "LAND"


@pytest.mark.parametrize(
    ("xy", "alt", "want"),
    [
        ((0.0, 0.0), 5.0, 5.0),  # at home: no climb (2 x distance)
        ((3.0, 4.0), 5.0, 10.0),  # within NAV_ACC_RAD: 2 x 5 m
        ((8.0, 6.0), 1.0, 20.0),  # 10 m, inside the 45 deg cone: 10 m, at least 2 x NAV_ACC_RAD
        ((60.0, 80.0), 5.0, 60.0),  # far: RTL_RETURN_ALT
        ((60.0, 80.0), 70.0, 70.0),  # never below the current altitude
    ],
)
def test_return_altitude_is_px4s_cone(xy: tuple[float, float], alt: float, want: float) -> None:
    """PX4's generic navigator values (NAV_ACC_RAD 10, RTL_RETURN_ALT 60), set here: the cone."""
    generic = ParamStore(values={"NAV_ACC_RAD": 10.0, "RTL_RETURN_ALT": 60.0})
    c = Commander(generic, FakeActuator())
    st = FakeState(landed=False, z=-alt)
    st.pos_ned_m = (xy[0], xy[1], -alt)
    assert -c.navigator.return_altitude_down(st) == pytest.approx(want)


def test_reposition_and_change_speed_as_px4_answers_them() -> None:
    act = FakeActuator()
    c = Commander(ParamStore(), act)
    st = FakeState(landed=False, z=-5.0)
    c.arm(0.0, st, "Armed", in_air=True)
    geo = c.geo
    lat, lon, _ = geo.to_global((20.0, -10.0, 0.0))
    # PX4 supports only "change mode" in param 2
    assert _cmd(c, 192, -1, 0, 0, NAN, lat, lon, HOME_AMSL + 7.0, t=0.0, st=st) == 3
    assert _cmd(c, 192, -1, 1, 0, NAN, lat, lon, HOME_AMSL + 7.0, t=0.0, st=st) == 0
    (n, e, d), _yaw = act.calls[-1][1]
    assert (n, e, d) == pytest.approx((20.0, -10.0, -7.0), abs=1e-6) and c.mode is Mode.HOLD
    # NaN position: here; only the altitude changes
    assert _cmd(c, 192, 3.0, 1, 0, NAN, NAN, NAN, HOME_AMSL + 9.0, t=0.0, st=st) == 0
    assert act.calls[-1][1][0] == pytest.approx((0.0, 0.0, -9.0))
    assert c.navigator.cruise_m_s == 3.0  # param 1: the speed to fly there
    assert _cmd(c, 178, 1, 7.5, -1, t=0.0, st=st) == 0 and c.navigator.cruise_m_s == 7.5
    assert _cmd(c, 178, 1, -2, -1, t=0.0, st=st) == 0 and c.navigator.cruise_m_s is None
    assert _cmd(c, 178, 1, NAN, -1, t=0.0, st=st) == MAV_RESULT_DENIED


def test_mission_start_arms_and_orbit_needs_a_flying_vehicle() -> None:
    from sim.mission import MissionItem

    c = Commander(ParamStore(), FakeActuator())
    st = FakeState()
    assert _cmd(c, 300, 0, 0, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED  # no mission
    wp = MissionItem(0, 6, 16, 0, 1, 0.0, 0.0, 0.0, NAN, 473977420, 85455940, 10.0)
    c.mission.replace(0, (wp,))
    assert _cmd(c, 300, 0, 0, t=0.0, st=st) == MAV_RESULT_ACCEPTED
    assert c.armed and c.mode is Mode.MISSION  # PX4: MISSION_START arms if needed
    assert _cmd(c, 34, 5.0, 1.0, t=0.0, st=st) == MAV_RESULT_TEMPORARILY_REJECTED  # landed
    assert _texts(c)[-1] == "Switching to Orbit is currently not available\t"


def test_the_navigator_defaults_are_px4s_multicopter_ones() -> None:
    """rc.mc_defaults over the generic values: waypoints reached within 2 m, Return at 30 m."""
    p = ParamStore()
    assert (p["NAV_ACC_RAD"], p["RTL_RETURN_ALT"], p["RTL_DESCEND_ALT"]) == (2.0, 30.0, 10.0)
