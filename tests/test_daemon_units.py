"""The daemon's pure parts: fast plan evaluation, the launch quintic, the plan link, the session's
mode table, and the scenario config's validation (errors carry the YAML path)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from etmav.control.controller import EventTriggeredController
from etmav.control.plan_eval import PlanEvaluator
from etmav.control.quintic import QuinticReference, launch_start_ned_m, quintic_coefficients
from etmav.core.config_reader import Reader
from etmav.core.controller_config import ControllerConfig
from etmav.core.errors import ConfigError
from etmav.core.scenario import load_scenario, read_scenario
from etmav.mav.link import parse_url
from etmav.mav.session import PX4_MODES, custom_mode_of, mode_name
from etmav.scheduler.plan_link import InProcessPlanLink

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"


def test_plan_evaluator_matches_the_plan_exactly() -> None:
    rng = np.random.default_rng(0)
    ctl = EventTriggeredController.triple_integrator(ControllerConfig(), 1.0)
    kinds = set()
    for _ in range(300):
        scale = rng.choice([0.05, 0.3, 2.0])
        x = rng.uniform(-1, 1, size=3) * scale
        t0 = float(rng.uniform(0, 100))
        plan = ctl.planner.plan(t0, x)
        kinds.add(plan.kind)
        ev = PlanEvaluator(plan)
        assert ev.modal == (plan.kind == "lqr")  # the LQR plans' modes pair up: the fast sum
        for tau in np.concatenate([rng.uniform(-0.1, plan.eta + 0.5, size=20), [0.0, plan.eta]]):
            t = t0 + float(tau)
            p, v, a, u = ev.at(t)
            np.testing.assert_allclose([p, v, a], plan.state_at(t), atol=1e-9, rtol=1e-9)
            if plan.kind == "lqr" or abs(tau - np.round(tau, 6)) > 0:  # away from switch instants
                assert u == pytest.approx(
                    float(np.asarray(plan.input_at(t)).reshape(-1)[0]), abs=1e-9
                )
    assert kinds == {"mintime", "lqr"}


def test_quintic_meets_its_boundaries() -> None:
    start, end = np.array([1.0, 0.0, 0.0]), np.array([0.3, 0.9, -0.4])
    q = QuinticReference(5.0, 3.0, start, end)
    x0, _ = q.reference(5.0)
    x1, _ = q.reference(8.0)
    np.testing.assert_allclose(x0, start, atol=1e-12)
    np.testing.assert_allclose(x1, end, atol=1e-9)
    c = quintic_coefficients(start, end, 3.0)
    # jerk from the coefficients equals the finite difference of the acceleration
    h = 1e-5

    def a(t: float) -> float:
        return float(q.reference(5.0 + t)[0][2])

    assert q.reference(6.0)[1] == pytest.approx((a(1 + h) - a(1 - h)) / (2 * h), abs=1e-5)
    assert c.shape == (6,)


def test_launch_start_minimises_jerk() -> None:
    x = np.array([[0.2, -0.5, -5.3], [0.9, -0.3, 0.4], [0.6, 0.2, -0.8]])
    p_s = launch_start_ned_m(x, 3.0)

    def cost(p: float, i: int) -> float:
        ts = np.linspace(0, 3, 400)
        c = quintic_coefficients(np.array([p, 0, 0]), x[:, i], 3.0)
        j = 6 * c[3] + ts * (24 * c[4] + ts * 60 * c[5])
        return float(j @ j)

    for i in range(3):
        assert cost(p_s[i], i) <= min(cost(p_s[i] + d, i) for d in (-0.05, 0.05))


def test_plan_link_counts_both_ways() -> None:
    ctl = EventTriggeredController.triple_integrator()
    link = InProcessPlanLink()
    plan = ctl.start(0.0, [0.3, 0.1, 0.0])
    link.send_plan(0, plan)
    report = ctl.executor.check(plan.eta + 0.01, [0.0, 0.0, 0.0])
    assert report is not None and report.reason == "timer"
    link.send_report(0, report)
    assert link.plans.messages == 1 and link.reports.messages == 1
    assert link.plans.bytes > 0 and link.reports.bytes > 0
    assert link.plans_for_executor() == [(0, plan)] and link.plans_for_executor() == []
    assert link.reports_for_planner() == [(0, report)]


def test_px4_mode_table() -> None:
    assert custom_mode_of("OFFBOARD") == 393216
    assert custom_mode_of("HOLD") == 50593792
    assert custom_mode_of("LAND") == 100925440
    for name in PX4_MODES:
        assert mode_name(custom_mode_of(name)) == name


def test_connect_urls() -> None:
    assert parse_url("udpin:127.0.0.1:14540").port == 14540
    assert parse_url("udpin://127.0.0.1:14541").kind == "udpin"
    assert parse_url("/dev/ttyACM0:921600").baud == 921600
    with pytest.raises(ConfigError, match="--connect"):
        parse_url("tcp:1.2.3.4:5760")


def test_docking_config_is_the_papers_demo() -> None:
    sc = load_scenario(DOCKING)
    assert len(sc.vehicles) == 2
    ys = sorted(v.target_ned_m[1] for v in sc.vehicles)
    assert ys == pytest.approx([-0.1 * math.sqrt(3) / 2, 0.1 * math.sqrt(3) / 2])
    for v in sc.vehicles:
        assert v.initial_state is not None
        p, vel, acc = (np.asarray(r) for r in v.initial_state)
        assert np.all(np.abs(p - np.array([0, 0, -5])) <= 1) and np.all(np.abs(vel) <= 1)
        assert np.all(np.abs(acc) <= 1)
    # the paper's controller, but for the trigger's weight on the acceleration error: a fifth,
    # for real air (the config says why)
    assert sc.daemon.controller == ControllerConfig(trigger_weights=(1.0, 1.0, 0.2))
    other = sc.with_seed(sc.seed + 1)
    assert other.vehicles[0].initial_state != sc.vehicles[0].initial_state
    assert sc.with_seed(sc.seed).vehicles == sc.vehicles


@pytest.mark.parametrize(
    ("path", "value", "where"),
    [
        (("setpoint", "rate_hz"), 1.0, "setpoint.rate_hz"),
        (("limits", "max_tilt_deg"), 95, "limits.max_tilt_deg"),
        (("session", "end_action"), "fight", "session.end_action"),
        (("session", "command_tries"), 0, "session.command_tries"),
        (("setpoint", "mode"), "angles", "setpoint.mode"),
        (("setpoint", "attitude_lead_s"), 0.9, "setpoint.attitude_lead_s"),
        (("session", "command_tries"), 2.5, "session.command_tries"),
        (("vehicles", 1, "target_ned_m"), [0, 0], "vehicles[1].target_ned_m"),
        (("scenario", "bogus"), 1, "scenario.bogus"),
        (("telemetry", "rates_hz", "GPS_RAW_INT"), 5, "telemetry.rates_hz.GPS_RAW_INT"),
        (("controller", "delta"), -1, "controller.delta"),
    ],
)
def test_bad_config_names_its_path(path: tuple, value: object, where: str) -> None:
    data = yaml.safe_load(DOCKING.read_text())
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    with pytest.raises(ConfigError) as info:
        read_scenario(Reader(data, "", "docking.yaml"))
    assert info.value.path == where


class _Autopilot:
    """Encodes what a PX4 would send, decoded as the session would receive it."""

    def __init__(self, sysid: int = 1) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.rx = mavlink.MAVLink(None)

    def msg(self, m: object) -> object:
        return self.rx.parse_buffer(m.pack(self.mav))[0]  # type: ignore[attr-defined]


def _session() -> tuple[object, list[object], _Autopilot]:
    from pymavlink.dialects.v20 import common as mavlink

    from etmav.mav.session import Px4Session

    sent: list[object] = []
    s = Px4Session(mavlink.MAVLink(None, srcSystem=245, srcComponent=191), sent.append)
    ap = _Autopilot()
    s.on_message(ap.msg(ap.mav.heartbeat_encode(2, 12, 29, custom_mode_of("HOLD"), 3)), 0.0)
    return s, sent, ap


def test_session_finds_px4_and_tracks_modes() -> None:
    s, _, ap = _session()
    changes: list[tuple[str, str]] = []
    s.on_mode_change = lambda t, a, b: changes.append((a, b))  # type: ignore[attr-defined]
    assert s.vehicle.system_id == 1 and s.vehicle.mode == "HOLD"  # type: ignore[attr-defined]
    s.on_message(ap.msg(ap.mav.heartbeat_encode(2, 12, 129, custom_mode_of("OFFBOARD"), 4)), 1.0)  # type: ignore[attr-defined]
    assert s.vehicle.armed and changes == [("HOLD", "OFFBOARD")]  # type: ignore[attr-defined]


def test_command_retries_then_times_out_and_refusal_carries_statustext() -> None:
    s, sent, ap = _session()
    cmd = s.set_mode(0.0, "OFFBOARD")  # type: ignore[attr-defined]
    for t in (0.5, 1.0, 1.5):
        s.poll(t)  # type: ignore[attr-defined]
    assert len(sent) == 4 and [m.confirmation for m in sent] == [0, 1, 2, 3]  # type: ignore[attr-defined]
    s.poll(2.0)  # type: ignore[attr-defined]
    assert cmd.result == "TIMEOUT"
    cmd = s.set_mode(3.0, "OFFBOARD")  # type: ignore[attr-defined]
    s.on_message(
        ap.msg(ap.mav.statustext_encode(4, b"Switching to Offboard is currently not available")),
        3.01,
    )  # type: ignore[attr-defined]
    s.on_message(ap.msg(ap.mav.command_ack_encode(176, 1)), 3.02)  # type: ignore[attr-defined]
    assert cmd.result == 1 and not cmd.accepted
    assert "not available" in cmd.describe() and "TEMPORARILY_REJECTED" in cmd.describe()


def test_interval_commands_queue_behind_each_other() -> None:
    s, sent, ap = _session()
    a = s.set_message_interval(0.0, 32, 50.0)  # type: ignore[attr-defined]
    b = s.set_message_interval(0.0, 31, 50.0)  # type: ignore[attr-defined]
    assert len(sent) == 1 and sent[0].param1 == 32  # type: ignore[attr-defined]
    s.on_message(ap.msg(ap.mav.command_ack_encode(511, 0)), 0.01)  # type: ignore[attr-defined]
    assert a.accepted and b.pending and len(sent) == 2 and sent[1].param1 == 31  # type: ignore[attr-defined]
    s.on_message(ap.msg(ap.mav.command_ack_encode(511, 0)), 0.02)  # type: ignore[attr-defined]
    assert b.accepted


def test_cli_config_error_exits_2(tmp_path: Path) -> None:
    from etmav.tools.cli import main

    data = yaml.safe_load(DOCKING.read_text())
    data["setpoint"]["rate_hz"] = 1
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    assert (
        main(
            ["fly", "--connect", "udpin:127.0.0.1:0", "--config", str(bad), "--out", str(tmp_path)]
        )
        == 2
    )
    assert (
        main(["fly", "--connect", "tcp:x:1", "--config", str(DOCKING), "--out", str(tmp_path)]) == 2
    )
