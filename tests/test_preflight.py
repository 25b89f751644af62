"""The preflight checklist without sockets: the pure checklist as a table (observation in, lines
out), the stream meter, what is asked again, the flight state machine's use of the verdict
(waiting, refusing, ending a preflight-only run), and whole runs of the daemon's shell against
the scripted PX4 (tests/fake_px4.py): a preflight passes without a single command that arms or
changes the mode, a dangerous parameter refuses the flight before arming."""

from __future__ import annotations

import dataclasses
import struct
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from etmav.companion import actions as act
from etmav.companion import flight as fl
from etmav.companion.daemon import Daemon
from etmav.companion.executor import AxisExecutor
from etmav.companion.observation import Observation
from etmav.companion.observation import Phase as P
from etmav.companion.planner import AxisPlanner
from etmav.companion.preflight import (
    PREFLIGHT_WAIT_S,
    STREAM_REQUESTS,
    Checklist,
    EstimatorReport,
    PreflightLimits,
    PreflightObservation,
    Status,
    StreamFigure,
    checklist,
)
from etmav.companion.preflight_feed import Preflight, StreamMeter
from etmav.core.clock import ManualClock
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget
from etmav.mav.session import Command, Px4Session, custom_mode_of, param_value
from tests.fake_px4 import FakeLink, FakePx4

STREAMS = (
    StreamFigure("LOCAL_POSITION_NED", 50.0, "accepted", 49.0),
    StreamFigure("ATTITUDE_QUATERNION", 50.0, "accepted", 50.0),
    StreamFigure("HIGHRES_IMU", 50.0, "accepted", 51.0),
    StreamFigure("EXTENDED_SYS_STATE", 5.0, "accepted", 5.0),
    StreamFigure("ESTIMATOR_STATUS", 5.0, "accepted", 5.0),
)
#: attitude, velocities, relative and absolute horizontal position, vertical position
VALID = 1 | 2 | 4 | 8 | 16 | 32
#: a motion-capture EKF2's accuracy (2 mm)
MOCAP = EstimatorReport(VALID, 0.002, 0.002)
GOOD = PreflightObservation(
    autopilot=(1, 1),
    autopilot_type=12,
    mode="HOLD",
    armed=False,
    streams=STREAMS,
    params=(("MPC_THR_HOVER", 0.49), ("COM_OF_LOSS_T", 1.0), ("COM_OBL_RC_ACT", 0.0)),
    estimate_finite=True,
    estimator=MOCAP,
    clock_disagreement_s=0.002,
    rtt_s=0.004,
    frames_in=1000,
    lost_in=0,
    setpoints_sent=50,
)
LIM = PreflightLimits()


def _with_stream(name: str, **kw: Any) -> PreflightObservation:
    streams = tuple(dataclasses.replace(f, **kw) if f.name == name else f for f in STREAMS)
    return dataclasses.replace(GOOD, streams=streams)


def _with_param(name: str, value: float | None) -> PreflightObservation:
    params = tuple((n, value if n == name else v) for n, v in GOOD.params)
    return dataclasses.replace(GOOD, params=params)


def _line(cl: Checklist, item: str) -> tuple[Status, str]:
    (line,) = [c for c in cl.lines if c.item == item]
    return line.status, line.detail


def test_everything_right_passes_every_line() -> None:
    cl = checklist(GOOD, LIM)
    assert cl.passed and [c.status for c in cl.lines] == [Status.PASS] * 16
    assert cl.text().startswith("preflight passed:\n  [pass] autopilot: PX4, system 1 component 1")
    assert cl.as_json()["passed"] is True and len(cl.as_json()["lines"]) == 16


@pytest.mark.parametrize(
    ("observed", "item", "status", "words"),
    [
        (dataclasses.replace(GOOD, autopilot=None), "autopilot", Status.WAIT, "no heartbeat"),
        (dataclasses.replace(GOOD, autopilot_type=3), "autopilot", Status.FAIL, "not PX4"),
        (_with_stream("HIGHRES_IMU", measured_hz=0.0), "HIGHRES_IMU", Status.WAIT, "longer"),
        (
            _with_stream("HIGHRES_IMU", measured_hz=0.0, confirm_hz=0.0),
            "HIGHRES_IMU",
            Status.FAIL,
            "0.0 Hz measured over 4 s",
        ),
        (
            _with_stream("HIGHRES_IMU", measured_hz=24.9, confirm_hz=24.9),
            "HIGHRES_IMU",
            Status.FAIL,
            "least 25",
        ),
        (  # a chance dip in one window, the rate over four
            _with_stream("HIGHRES_IMU", measured_hz=20.0, confirm_hz=40.0),
            "HIGHRES_IMU",
            Status.PASS,
            "40.0 Hz measured over 4 s",
        ),
        (_with_stream("HIGHRES_IMU", measured_hz=25.0), "HIGHRES_IMU", Status.PASS, "25.0 Hz"),
        (_with_stream("HIGHRES_IMU", measured_hz=None), "HIGHRES_IMU", Status.WAIT, "measuring"),
        (_with_stream("HIGHRES_IMU", request="pending"), "HIGHRES_IMU", Status.WAIT, "not ackn"),
        (
            _with_stream("HIGHRES_IMU", request="timeout", requests_left=1),
            "HIGHRES_IMU",
            Status.WAIT,
            "asking again",
        ),
        (
            _with_stream("HIGHRES_IMU", request="timeout", requests_left=0),
            "HIGHRES_IMU",
            Status.FAIL,
            "never answered",
        ),
        (_with_stream("HIGHRES_IMU", request="DENIED"), "HIGHRES_IMU", Status.FAIL, "DENIED"),
        (_with_param("MPC_THR_HOVER", None), "MPC_THR_HOVER", Status.WAIT, "not read back"),
        (_with_param("MPC_THR_HOVER", 0.9), "MPC_THR_HOVER", Status.FAIL, "outside PX4's range"),
        (_with_param("COM_OF_LOSS_T", None), "COM_OF_LOSS_T", Status.WAIT, "not read back"),
        (_with_param("COM_OF_LOSS_T", 0.5), "COM_OF_LOSS_T", Status.FAIL, "before the daemon"),
        (_with_param("COM_OBL_RC_ACT", 6.0), "COM_OBL_RC_ACT", Status.FAIL, "6 = Terminate"),
        (_with_param("COM_OBL_RC_ACT", 7.0), "COM_OBL_RC_ACT", Status.FAIL, "7 = Disarm"),
        (_with_param("COM_OBL_RC_ACT", 9.0), "COM_OBL_RC_ACT", Status.FAIL, "unknown"),
        (_with_param("COM_OBL_RC_ACT", 3.0), "COM_OBL_RC_ACT", Status.PASS, "3 = Return"),
        (dataclasses.replace(GOOD, estimate_finite=None), "estimate", Status.WAIT, "no estimate"),
        (dataclasses.replace(GOOD, estimate_finite=False), "estimate", Status.FAIL, "not finite"),
        (dataclasses.replace(GOOD, estimator=None), "estimator", Status.WAIT, "no ESTIMATOR"),
        (  # dead reckoning: no horizontal position fused (EV and GNSS off)
            dataclasses.replace(GOOD, estimator=EstimatorReport(1 | 2 | 4 | 32, 0.002, 0.002)),
            "estimator",
            Status.FAIL,
            "flags 0x0027: no valid horizontal position (relative)",
        ),
        (
            dataclasses.replace(GOOD, estimator=EstimatorReport(VALID | 1024, 0.002, 0.002)),
            "estimator",
            Status.FAIL,
            "reports GPS glitch",
        ),
        (  # a GNSS fix without RTK: decimetres, against a 3 cm docking
            dataclasses.replace(GOOD, estimator=EstimatorReport(VALID, 0.35, 0.5)),
            "position accuracy",
            Status.FAIL,
            "35.00 cm horizontal, 50.00 cm vertical (1 sigma): must be at most 1.00 cm, a third",
        ),
        (
            dataclasses.replace(GOOD, estimator=EstimatorReport(VALID, 0.002, 0.0101)),
            "position accuracy",
            Status.FAIL,
            "1.01 cm vertical",
        ),
        (
            dataclasses.replace(GOOD, estimator=EstimatorReport(VALID, 0.01, 0.01)),
            "position accuracy",
            Status.PASS,
            "1.00 cm horizontal, 1.00 cm vertical (1 sigma), at most 1.00 cm",
        ),
        (
            dataclasses.replace(GOOD, rtt_s=None),
            "clock offsets",
            Status.WAIT,
            "not 3 TIMESYNC round trips",
        ),
        (
            dataclasses.replace(GOOD, clock_disagreement_s=0.06),
            "clock offsets",
            Status.FAIL,
            "60.0 ms (limit 52 ms)",
        ),
        (
            dataclasses.replace(GOOD, clock_disagreement_s=0.06, rtt_s=0.03),
            "clock offsets",
            Status.PASS,
            "60.0 ms, round trip 30.0 ms",  # a slow round trip cannot tell 60 ms apart
        ),
        (dataclasses.replace(GOOD, signing_configured=True), "signing", Status.FAIL, "no signed"),
        (
            dataclasses.replace(GOOD, signing_configured=True, signed_in=40),
            "signing",
            Status.PASS,
            "40 signed frames",
        ),
        (dataclasses.replace(GOOD, signed_in=40), "signing", Status.FAIL, "MAV_SIGN_CFG"),
        (dataclasses.replace(GOOD, lost_in=1001), "link", Status.FAIL, "1001 of 2001"),
        (dataclasses.replace(GOOD, lost_in=600), "link", Status.PASS, "600 of 1600 frames lost"),
        (dataclasses.replace(GOOD, lost_in=3), "link", Status.PASS, "3 of 1003 frames lost (0%)"),
        (
            dataclasses.replace(GOOD, setpoints_rejected_in_row=1, rejection="thrust NaN"),
            "setpoints",
            Status.FAIL,
            "thrust NaN",
        ),
        (dataclasses.replace(GOOD, setpoints_sent=1), "setpoints", Status.WAIT, "1 sent"),
    ],
)
def test_each_line_by_its_rule(
    observed: PreflightObservation, item: str, status: Status, words: str
) -> None:
    cl = checklist(observed, LIM)
    got, detail = _line(cl, item)
    assert got is status and words in detail, detail
    others = [c for c in cl.lines if c.item != item]
    assert all(c.status is Status.PASS for c in others)  # one broken thing, one line
    assert cl.passed is (status is Status.PASS)


EKF2 = (("EKF2_EV_CTRL", 15.0), ("EKF2_GPS_CTRL", 0.0), ("EKF2_HGT_REF", 3.0))


@pytest.mark.parametrize(
    ("source", "ekf2", "status", "words"),
    [
        ("vision", {}, Status.PASS, "EKF2_EV_CTRL 15, EKF2_HGT_REF 3 (vision)"),
        ("vision", {"EKF2_EV_CTRL": None}, Status.WAIT, "EKF2_EV_CTRL not read back yet"),
        (
            "vision",
            {"EKF2_EV_CTRL": 0.0},
            Status.FAIL,
            "EKF2_EV_CTRL = 0 fuses no external-vision horizontal or vertical position: set bits "
            "0 and 1 (3, or 15 with velocity and yaw)",
        ),
        ("vision", {"EKF2_EV_CTRL": 13.0}, Status.FAIL, "no external-vision vertical position"),
        ("vision", {"EKF2_HGT_REF": 0.0}, Status.FAIL, "EKF2_HGT_REF = 0 (barometer): set 3"),
        ("gps", {}, Status.FAIL, "EKF2_GPS_CTRL = 0 fuses no GNSS horizontal or vertical"),
        ("gps", {"EKF2_GPS_CTRL": 7.0, "EKF2_HGT_REF": 1.0}, Status.PASS, "EKF2_GPS_CTRL 7"),
    ],
)
def test_the_position_source_asked_for_is_the_one_ekf2_fuses(
    source: str, ekf2: dict[str, float | None], status: Status, words: str
) -> None:
    params = GOOD.params + tuple((n, ekf2.get(n, v)) for n, v in EKF2)
    lim = dataclasses.replace(LIM, position_source=source)
    got, detail = _line(
        checklist(dataclasses.replace(GOOD, params=params), lim), f"position source ({source})"
    )
    assert got is status and words in detail, detail


def test_the_accuracy_needed_follows_the_scenario_tolerance() -> None:
    loose = PreflightLimits.of(DaemonConfig(), tolerance_m=0.3)
    rtk_float = dataclasses.replace(GOOD, estimator=EstimatorReport(VALID, 0.08, 0.09))
    assert _line(checklist(rtk_float, loose), "position accuracy")[0] is Status.PASS
    assert _line(checklist(rtk_float, LIM), "position accuracy")[0] is Status.FAIL


def test_the_ekf2_parameters_are_read_only_for_a_named_source() -> None:
    any_source = Preflight(DaemonConfig(), {}, signed=False)
    vision = Preflight(DaemonConfig(position_source="vision"), {}, signed=False)
    assert any_source.due(0.0, {})[1] == ["MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT"]
    assert vision.due(0.0, {})[1][3:] == ["EKF2_EV_CTRL", "EKF2_GPS_CTRL", "EKF2_HGT_REF"]


def test_a_lossy_link_lowers_the_rate_a_stream_must_reach() -> None:
    lossy = dataclasses.replace(_with_stream("HIGHRES_IMU", measured_hz=24.0), lost_in=587)
    assert checklist(lossy, LIM).passed  # 37 % lost: at least 0.5 x 50 x 0.63 = 15.8 Hz
    worse = dataclasses.replace(
        lossy, streams=_with_stream("HIGHRES_IMU", measured_hz=15.0, confirm_hz=15.0).streams
    )
    status, detail = _line(checklist(worse, LIM), "HIGHRES_IMU")
    assert status is Status.FAIL
    assert detail == (
        "15.0 Hz measured over 4 s, 50 Hz asked (at least 15.8 Hz on a link delivering 63% of "
        "the frames)"
    )
    slow = checklist(_with_stream("EXTENDED_SYS_STATE", measured_hz=2.0, asked_hz=2.0), LIM)
    assert _line(slow, "EXTENDED_SYS_STATE") == (  # 2 Hz: five periods, 2.5 s
        Status.PASS,
        "2.0 Hz measured over 2.5 s, 2 Hz asked",
    )


def test_the_verdict_names_the_failing_stream() -> None:
    cl = checklist(_with_stream("HIGHRES_IMU", measured_hz=0.0, confirm_hz=0.0), LIM)
    assert cl.brief(Status.FAIL) == (
        "HIGHRES_IMU: 0.0 Hz measured over 4 s, 50 Hz asked (at least 25 Hz)"
    )
    assert cl.brief(Status.WAIT) == "" and cl.text().startswith("preflight FAILED:")
    assert "  [FAIL] HIGHRES_IMU: 0.0 Hz" in cl.text()


def test_the_stream_meter_counts_the_newest_window_after_the_ack() -> None:
    m = StreamMeter({32: 1.0})
    got: dict[float, float | None] = {}
    for k in range(1, 376):  # 50 Hz up to t = 6 s, then silence; asked at t = 2 s
        t = 0.02 * k
        if t <= 6.0 + 1e-9:
            m.on_message(32, t)
        m.on_message(99, t)  # not metered
        for q in (2.5, 3.0, 6.5, 7.5):
            if abs(t - q) < 1e-9:
                got[q] = m.rate_hz(32, since=2.0, now=t)
                got[-q] = m.rate_hz(32, since=2.0, now=t, windows=4)
    assert got[2.5] is None and got[-3.0] is None  # the windows after the ACK are not full yet
    assert got[3.0] == pytest.approx(50.0)
    assert got[6.5] == pytest.approx(25.0)  # half a window of it
    assert got[-6.5] == pytest.approx(43.75)  # 3.5 s of it in the four
    assert got[7.5] == 0.0  # the stream stopped at 6 s
    assert got[-7.5] == pytest.approx(31.25)  # 2.5 s of it in the four


def test_parameters_are_read_again_and_timed_out_requests_asked_again() -> None:
    pf = Preflight(DaemonConfig(), {32: "LOCAL_POSITION_NED"}, signed=False)
    assert pf.due(0.0, {}) == ([], ["MPC_THR_HOVER", "COM_OF_LOSS_T", "COM_OBL_RC_ACT"])
    assert pf.due(0.3, {}) == ([], [])  # every 0.5 s
    assert pf.due(0.5, {"MPC_THR_HOVER": 0.5}) == ([], ["COM_OF_LOSS_T", "COM_OBL_RC_ACT"])
    cmd = Command(511, (32.0, 2e4), 0.0)
    pf.asked(32, cmd)
    assert pf.due(0.6, {})[0] == []  # pending: the session's own retries first
    for k in range(1, STREAM_REQUESTS):
        cmd.result = "TIMEOUT"
        assert pf.due(0.6 + k, {})[0] == [32]
        cmd = Command(511, (32.0, 2e4), 0.6 + k)
        pf.asked(32, cmd, again=True)
    cmd.result = "TIMEOUT"
    assert pf.due(9.0, {})[0] == []  # asked three times: the line fails


def test_px4s_bytewise_int32_parameters_read_back_as_integers() -> None:
    as_float = struct.unpack("<f", struct.pack("<i", 5))[0]  # PX4's COM_OBL_RC_ACT = 5
    assert as_float < 1e-40 and param_value(as_float, 6) == 5.0
    assert param_value(0.4903, 9) == pytest.approx(0.4903)  # REAL32 as it is


# ----------------------------------------------------------------------------------------------
# the flight state machine's use of the verdict

CFG = DaemonConfig(hover_thrust=0.5)
AIR = DaemonTarget("t", (0.0, 0.0, -3.0), duration_s=10.0)
IN_PRESTREAM = Observation(
    now=1.0,
    autopilot=True,
    heartbeat_age_s=0.1,
    mode="HOLD",
    armed=False,
    hover_thrust_known=True,
    estimate_ready=True,
    position_age_s=0.01,
    setpoints_sent=60,
    target_error_m=0.0,
    speed_m_s=0.0,
    down_m=-3.0,
    autopilot_age_s=0.01,
)


def _prestreaming(preflight_only: bool = False) -> fl.FlightStateMachine:
    m = fl.FlightStateMachine(CFG, AIR, preflight_only=preflight_only)
    m.start(0.0)
    m.step(dataclasses.replace(IN_PRESTREAM, now=0.1))  # connect -> configure
    m.step(dataclasses.replace(IN_PRESTREAM, now=0.2))  # configure -> prestream
    assert m.phase == P.PRESTREAM
    return m


def _kinds(actions: list[act.Action]) -> list[str]:
    return [type(a).__name__ for a in actions]


def test_lines_not_known_yet_are_waited_for_then_refuse() -> None:
    m = _prestreaming()
    waiting = dataclasses.replace(IN_PRESTREAM, preflight_waiting="COM_OF_LOSS_T: not read")
    assert m.step(dataclasses.replace(waiting, now=1.5)) == []
    assert m.step(dataclasses.replace(waiting, now=1.2 + PREFLIGHT_WAIT_S - 0.01)) == []
    out = m.step(dataclasses.replace(waiting, now=1.2 + PREFLIGHT_WAIT_S + 0.01))
    assert _kinds(out) == ["Failsafe", "StopStream", "RecordFinal"]  # no Arm, no SetMode
    assert m.phase == P.FAILED and m.exit_code == fl.EXIT_PREFLIGHT
    assert m.message == "preflight: not known after 20 s: COM_OF_LOSS_T: not read"


def test_a_failed_line_refuses_at_once_and_arms_nothing() -> None:
    m = _prestreaming()
    failed = dataclasses.replace(
        IN_PRESTREAM,
        now=1.3,
        preflight_failed="HIGHRES_IMU: 0.0 Hz measured",
        preflight_waiting="clock offsets: not 3 TIMESYNC round trips yet",
    )
    out = m.step(failed)
    assert _kinds(out) == ["Failsafe", "StopStream", "RecordFinal"]
    assert m.exit_code == fl.EXIT_PREFLIGHT and [f.kind for f in m.failsafes] == ["preflight"]
    assert "HIGHRES_IMU: 0.0 Hz measured" in m.message


def test_a_passed_checklist_arms_and_a_preflight_only_run_ends_there() -> None:
    m = _prestreaming()
    assert _kinds(m.step(dataclasses.replace(IN_PRESTREAM, now=1.3))) == ["Arm"]
    only = _prestreaming(preflight_only=True)
    out = only.step(dataclasses.replace(IN_PRESTREAM, now=1.3))
    assert _kinds(out) == ["StopStream", "RecordFinal"]
    assert only.phase == P.DONE and only.exit_code == fl.EXIT_OK
    assert only.message == "preflight passed"


# ----------------------------------------------------------------------------------------------
# the daemon's shell against the scripted PX4


def _daemon(preflight_only: bool, **px4: Any) -> tuple[Daemon, FakePx4]:
    clock = ManualClock(10.0)
    ap = FakePx4(clock, **px4)
    cfg = DaemonConfig(hover_thrust=None)
    d = Daemon(
        cfg,
        DaemonTarget("t", (0.0, 0.0, -3.0), duration_s=5.0),
        FakeLink(ap),  # type: ignore[arg-type]
        clock,
        executor=AxisExecutor(cfg),
        planner=AxisPlanner(cfg),
        preflight_only=preflight_only,
    )
    return d, ap


def _commands(ap: FakePx4) -> list[int]:
    return [int(m.command) for m in ap.received if m.get_type() == "COMMAND_LONG"]


def test_a_preflight_passes_and_commands_nothing_that_arms_or_moves() -> None:
    d, ap = _daemon(True, armed=False)
    t0 = d.clock.now()
    assert d.run() == fl.EXIT_OK
    cl = d.checklist()
    assert cl.passed, cl.text()
    assert set(_commands(ap)) == {511}  # the stream requests only: no 400, no 176
    assert not ap.armed and ap.mode == "HOLD"
    assert d.clock.now() - t0 < 1.5  # the prestream (1 s): the windows after the ACKs are full


def test_a_dangerous_offboard_loss_action_refuses_the_flight_before_arming() -> None:
    params = {"MPC_THR_HOVER": (0.5, 9), "COM_OF_LOSS_T": (1.0, 9), "COM_OBL_RC_ACT": (6, 6)}
    d, ap = _daemon(False, armed=False, params=params)
    assert d.run() == fl.EXIT_PREFLIGHT
    assert [f["kind"] for f in d.result()["failsafes"]] == ["preflight"]
    assert "COM_OBL_RC_ACT: 6 = Terminate" in d.flight.message
    assert 400 not in _commands(ap) and 176 not in _commands(ap) and not ap.armed


def test_a_parameter_never_answered_is_waited_for_then_refused() -> None:
    params = {"MPC_THR_HOVER": (0.5, 9), "COM_OBL_RC_ACT": (0, 6)}  # no COM_OF_LOSS_T
    d, ap = _daemon(True, armed=False, params=params)
    t0 = d.clock.now()
    assert d.run() == fl.EXIT_PREFLIGHT
    assert "not known after 20 s: COM_OF_LOSS_T: not read back yet" in d.flight.message
    assert PREFLIGHT_WAIT_S < d.clock.now() - t0 < PREFLIGHT_WAIT_S + 2.0
    reads = [m for m in ap.received if m.get_type() == "PARAM_REQUEST_READ"]
    assert sum(m.param_id == "COM_OF_LOSS_T" for m in reads) >= 10  # asked every 0.5 s


def test_stream_requests_queue_newest_first_and_asked_again_at_the_head() -> None:
    sent: list[Any] = []
    s = Px4Session(mavlink.MAVLink(None, srcSystem=245, srcComponent=191), sent.append)
    ap = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    rx = mavlink.MAVLink(None)
    hb = ap.heartbeat_encode(2, 12, 29, custom_mode_of("HOLD"), 3)
    s.on_message(rx.decode(bytearray(hb.pack(ap))), 0.0)
    a = s.set_message_interval(0.0, 32, 50.0)  # in flight
    b = s.set_message_interval(0.0, 31, 50.0)  # queued
    c = s.set_message_interval(0.0, 32, 10.0)  # queued
    d = s.set_message_interval(0.1, 31, 25.0, first=True)  # replaces b, at the head
    assert b.result == "SUPERSEDED" and a.pending and c.pending and d.pending
    for t in (0.2, 0.3, 0.4):
        ack = ap.command_ack_encode(511, 0, 0, 0, 245, 191)
        s.on_message(rx.decode(bytearray(ack.pack(ap))), t)
    assert a.accepted and d.accepted and c.accepted
    asked = [(m.param1, m.param2) for m in sent if m.get_type() == "COMMAND_LONG"]
    assert asked == [(32.0, 2e4), (31.0, 4e4), (32.0, 1e5)]  # b never went out


def test_the_identity_line_is_there_only_when_an_autopilot_uid_is_expected() -> None:
    """``--autopilot-uid`` (``etmav sitl`` gives one per run): waited for until AUTOPILOT_VERSION
    came, refused when it is another autopilot's (a simulator left over on the same ports)."""
    assert "identity" not in [c.item for c in checklist(GOOD, LIM).lines]
    expected = dataclasses.replace(GOOD, expected_uid=0xABC01)
    assert _line(checklist(expected, LIM), "identity")[0] == Status.WAIT
    mine = dataclasses.replace(expected, autopilot_uid=0xABC01)
    assert _line(checklist(mine, LIM), "identity") == (
        Status.PASS,
        "uid 0x00000000000abc01, as expected",
    )
    other = checklist(dataclasses.replace(expected, autopilot_uid=0x53494D0000000001), LIM)
    status, words = _line(other, "identity")
    assert status == Status.FAIL and not other.passed
    assert "0x53494d0000000001 is not 0x00000000000abc01" in words and "left over" in words
