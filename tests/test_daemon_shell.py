"""The daemon's shell against a scripted PX4 in memory (tests/fake_px4.py): whole flights on a
manual clock, through public interfaces only. What goes on the wire is the witness: the
setpoints, the mode commands, and that nothing follows the command that ends a flight."""

from __future__ import annotations

import dataclasses
import math

import pytest

from etmav.companion.daemon import Daemon
from etmav.companion.executor import AxisExecutor
from etmav.companion.flight import Phase
from etmav.companion.planner import AxisPlanner
from etmav.control.plan_eval import Reference
from etmav.core.clock import ManualClock
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget
from tests.fake_px4 import FakeLink, FakePx4

CFG = DaemonConfig(hover_thrust=None)  # MPC_THR_HOVER read from the autopilot
#: the fake vehicle stays where it is: at its target, so a whole flight is within tolerance
TARGET = DaemonTarget("t", (0.0, 0.0, -3.0), duration_s=5.0)


def make(
    cfg: DaemonConfig = CFG, executor: AxisExecutor | None = None, **px4: object
) -> tuple[Daemon, FakePx4]:
    clock = ManualClock(10.0)
    ap = FakePx4(clock, **px4)  # type: ignore[arg-type]
    d = Daemon(
        cfg,
        TARGET,
        FakeLink(ap),  # type: ignore[arg-type]
        clock,
        executor=executor or AxisExecutor(cfg),
        planner=AxisPlanner(cfg),
    )
    return d, ap


def fly_until(d: Daemon, phase: Phase, limit_s: float = 60.0) -> None:
    end = d.clock.now() + limit_s
    while d.flight.phase != phase:
        assert d.clock.now() < end and not d.finished, d.flight.phase
        d.iterate()


def assert_finite(ap: FakePx4) -> None:
    for m in ap.setpoints():
        values = (*m.q, m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)
        assert all(math.isfinite(v) for v in values), values


def setpoints_after_last_mode_command(ap: FakePx4) -> int:
    kinds = [m.get_type() for m in ap.received]
    last = max(
        i for i, m in enumerate(ap.received) if m.get_type() == "COMMAND_LONG" and m.command == 176
    )
    return kinds[last:].count("SET_ATTITUDE_TARGET")


def test_a_whole_flight_arms_engages_flies_and_holds() -> None:
    d, ap = make(armed=False)
    assert d.run() == 0
    res = d.result()
    assert res["phase"] == "done" and res["failsafes"] == [] and res["exit_code"] == 0
    assert ap.mode_commands() == ["OFFBOARD", "HOLD"] and ap.mode == "HOLD"
    arms = [m for m in ap.received if m.get_type() == "COMMAND_LONG" and m.command == 400]
    assert [m.param1 for m in arms] == [1.0]
    assert setpoints_after_last_mode_command(ap) == 0  # the stream stops with the HOLD
    assert_finite(ap)
    sps = ap.setpoints()
    assert len(sps) == res["setpoints_sent"] and all(m.type_mask == 128 for m in sps)
    # 1 s prestream + 5 s scenario at 50 Hz, paced on the vehicle's clock
    assert 280 <= len(sps) <= 320
    assert res["final_t_s"] == pytest.approx(5.0, abs=0.05)
    assert d.link.pinned == ("127.0.0.1", 14580)  # type: ignore[attr-defined]
    assert d.link.released  # type: ignore[attr-defined]  # the line let go when the loop ended


def test_no_autopilot_fails_with_a_clear_message() -> None:
    d, ap = make(dataclasses.replace(CFG, connect_timeout_s=0.5), heartbeats=False, samples=False)
    assert d.run() == 1
    assert [f["kind"] for f in d.result()["failsafes"]] == ["no_autopilot"]
    assert "no PX4 heartbeat" in d.flight.message and "0.5 s" in d.flight.message
    assert not ap.setpoints() and not ap.mode_commands()


@pytest.mark.parametrize(
    ("faults", "kind"),
    [(("samples",), "telemetry_stale"), (("samples", "heartbeats"), "autopilot_lost")],
)
def test_a_silent_autopilot_stops_the_stream_and_holds(faults: tuple[str, ...], kind: str) -> None:
    d, ap = make(dataclasses.replace(CFG, reconnect_window_s=2.0))
    fly_until(d, Phase.FLYING)
    for fault in faults:
        setattr(ap, fault, False)
    assert d.run() == 1
    assert [f["kind"] for f in d.result()["failsafes"]] == [kind]
    assert ap.mode_commands()[-1] == "HOLD"
    assert setpoints_after_last_mode_command(ap) == 0


def test_lost_heartbeats_alone_do_not_end_a_flight_whose_telemetry_flows() -> None:
    d, ap = make()
    fly_until(d, Phase.FLYING)
    ap.heartbeats = False  # a lossy link: the 1 Hz heartbeat is gone, the 50 Hz samples not
    assert d.run() == 0
    assert d.result()["failsafes"] == []


def test_a_pilots_mode_change_is_not_fought() -> None:
    d, ap = make()
    fly_until(d, Phase.FLYING)
    ap.mode = "POSCTL"  # someone else switched
    assert d.run() == 1
    assert [f["kind"] for f in d.result()["failsafes"]] == ["mode_changed"]
    assert ap.mode_commands() == ["OFFBOARD"]  # never a fight
    assert setpoints_after_last_mode_command(ap) < 60  # stopped within one heartbeat


class _Scripted(AxisExecutor):
    """An executor whose reference is given: the shell's checks under test, not the plans."""

    def __init__(self, cfg: DaemonConfig, ref: tuple[Reference, Reference, Reference]) -> None:
        super().__init__(cfg)
        self.ref = ref

    def reference(self, t: float) -> list[Reference]:
        return list(self.ref) if self.has_plans else super().reference(t)


def test_a_nan_plan_never_reaches_the_wire_and_three_in_a_row_hold() -> None:
    nan = (math.nan,) * 4
    d, ap = make(executor=_Scripted(CFG, (nan, nan, nan)))  # type: ignore[arg-type]
    assert d.run() == 1
    res = d.result()
    assert [f["kind"] for f in res["failsafes"]] == ["bad_setpoint"]
    assert res["setpoints_rejected"] == 3
    assert_finite(ap)
    assert ap.mode_commands()[-1] == "HOLD" and setpoints_after_last_mode_command(ap) == 0


def test_an_over_limit_plan_is_clipped_into_the_limits_and_counted() -> None:
    huge = (0.0, 0.0, 50.0, 1e4)  # 5 g sideways, an enormous jerk
    calm = (0.0, 0.0, 0.0, 0.0)
    d, ap = make(executor=_Scripted(CFG, (huge, huge, calm)))
    fly_until(d, Phase.FLYING)
    for _ in range(50):
        d.iterate()
    lim = CFG.limits
    flying = ap.setpoints()[-20:]
    for m in flying:
        assert abs(m.body_roll_rate) <= lim.max_roll_pitch_rate_rad_s + 1e-6
        assert abs(m.body_pitch_rate) <= lim.max_roll_pitch_rate_rad_s + 1e-6
        assert lim.thrust_norm_min <= m.thrust <= lim.thrust_norm_max
    clips = d.result()["clips"]
    assert clips["tilt"] >= 20 and clips["roll_rate"] + clips["pitch_rate"] >= 20


def test_a_refused_arming_is_a_failsafe_without_commands() -> None:
    d, ap = make(armed=False, refuse={400})
    assert d.run() == 1
    assert [f["kind"] for f in d.result()["failsafes"]] == ["arm_refused"]
    assert ap.mode_commands() == []


def test_a_stop_request_holds_and_exits_4() -> None:
    d, ap = make()
    fly_until(d, Phase.FLYING)
    d.request_stop("SIGINT")
    assert d.run() == 4  # interrupted: not a success
    res = d.result()
    assert res["stop_reason"] == "SIGINT" and res["failsafes"] == []
    assert ap.mode_commands() == ["OFFBOARD", "HOLD"] and setpoints_after_last_mode_command(ap) == 0


@pytest.mark.parametrize("period_s", [0.1, 0.02])
def test_periodic_mpc_replans_every_period_on_every_axis(period_s: float) -> None:
    ctl = dataclasses.replace(CFG.controller, trigger="periodic", period_s=period_s)
    d, _ = make(dataclasses.replace(CFG, controller=ctl))
    assert d.run() == 0
    reports = d.result()["plan_link"]["event_reports"]["messages"]
    expected = 3 * TARGET.duration_s / period_s  # three axes, one report a period
    assert abs(reports - expected) <= 0.05 * expected + 6, (reports, expected)
    assert {e["reason"] for e in d.result()["events"]} == {"timer"}


class _Broken(AxisExecutor):
    """An executor with a bug that shows after a second of flight."""

    def check(self, st: object, link: object, committed: object = None) -> int:  # type: ignore[override]
        if getattr(st, "t_s", 0.0) > self.broken_after + 1.0:
            raise RuntimeError("a bug in the executor")
        return super().check(st, link)  # type: ignore[arg-type]

    broken_after = math.inf  # the test sets it: the vehicle time the bug shows a second after


def test_an_exception_in_the_loop_is_a_failsafe_that_holds() -> None:
    ex = _Broken(CFG)
    d, ap = make(executor=ex)
    fly_until(d, Phase.FLYING)
    ex.broken_after = d.telemetry.estimator.state().t_s  # type: ignore[union-attr]
    assert d.run() == 1
    res = d.result()
    assert [f["kind"] for f in res["failsafes"]] == ["internal_error"]
    assert "RuntimeError: a bug in the executor" in res["failsafes"][0]["detail"]
    assert ap.mode_commands() == ["OFFBOARD", "HOLD"] and setpoints_after_last_mode_command(ap) == 0
