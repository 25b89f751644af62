"""The plan link's dialect and codec: every plan kind through pack + unpack evaluates bit for bit
like the planner's, the wire sizes, signing, and the rejections of bad messages."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etmav.control.controller import (
    MODE_LQR,
    MODE_MINTIME,
    TRIPLE_INTEGRATOR_A,
    TRIPLE_INTEGRATOR_B,
    ControllerConfig,
    EventReport,
    Plan,
    Planner,
    dual_mode_triple_integrator,
)
from etmav.control.lqr import lqr
from etmav.control.ocp import MinTimeSolver
from etmav.control.plan_eval import PlanEvaluator
from etmav.core.errors import ParameterError
from etmav.scheduler import dialect
from etmav.scheduler.messages import (
    REASON_CODES,
    GainBook,
    PlanDecodeError,
    PlanLinkCodec,
    PlanMessage,
    ReportMessage,
    decode,
    encode,
    gain_fingerprint,
    max_frame_size,
    max_frame_sizes,
)

CFG = ControllerConfig()
KEY = bytes(range(32))
NOW = 1.7e9  # the signing clock of both ends (Unix s)


def _planner_end(max_jerk: float = 1.0) -> tuple[Planner, PlanLinkCodec]:
    graph, _ = dual_mode_triple_integrator(CFG, max_jerk)
    planner = Planner(graph)
    # the planner's own gain is the graph's; the codec's book is built separately from the config
    return planner, PlanLinkCodec(GainBook.for_controller(CFG), 245, 190)


def _executor_end(**kw: object) -> PlanLinkCodec:
    return PlanLinkCodec(GainBook.for_controller(CFG), 1, 191, **kw)  # type: ignore[arg-type]


def _mintime_plan(x: tuple[float, float, float], max_jerk: float, seq: int = 1) -> Plan:
    traj = MinTimeSolver(max_jerk, CFG.timer_margin_s).solve(np.asarray(x))
    return Plan(seq, 3.25, MODE_MINTIME, MODE_LQR, traj)


def _times(plan: Plan) -> np.ndarray:
    rng = np.random.default_rng(plan.seq)
    ts = plan.t0 + rng.uniform(-0.5, plan.eta + 2.0, 400)
    traj = plan.trajectory
    edges = getattr(getattr(traj, "solution", None), "switch_times", ())
    return np.concatenate([ts, plan.t0 + np.asarray([0.0, *edges, plan.eta])])


def _assert_same_evaluation(a: Plan, b: Plan) -> None:
    ea, eb = PlanEvaluator(a), PlanEvaluator(b)
    for t in _times(a):
        assert ea.at(float(t)) == eb.at(float(t)), t
    ts = _times(a)
    assert np.array_equal(a.state_at(ts), b.state_at(ts))
    assert np.array_equal(a.input_at(ts), b.input_at(ts))


def _round_trip(plan: Plan, *, signed: bool = False) -> Plan:
    kw = {"key": KEY, "now_unix_s": NOW} if signed else {}
    sender = PlanLinkCodec(GainBook.for_controller(CFG), 245, 190, **kw)  # type: ignore[arg-type]
    frame = sender.pack(PlanMessage(2, 1, plan))
    item = _executor_end(**kw).unpack(frame)
    assert isinstance(item, PlanMessage)
    assert (item.vehicle, item.axis) == (2, 1)
    return item.plan


@pytest.mark.parametrize(
    ("unit_state", "switches"),
    [  # states (exact floats) on the one-arc curve and on the switching surface, for jerk 1
        ((-4.5, 4.5, -3.0), 0),  # +1 for 3 s
        ((4.5, -4.5, 3.0), 0),  # -1 for 3 s
        ((-49.5, 4.5, 3.0), 1),  # -1 for 6 s, then +1 for 3 s
        ((49.5, -4.5, -3.0), 1),
    ],
)
def test_mintime_plans_with_0_and_1_switches_round_trip_bit_for_bit(
    unit_state: tuple[float, float, float], switches: int
) -> None:
    for max_jerk in (1.0, 2.0, 2.5):
        x = tuple(max_jerk * v for v in unit_state)
        plan = _mintime_plan(x, max_jerk)  # type: ignore[arg-type]
        assert len(plan.trajectory.solution.switch_times) == switches  # type: ignore[attr-defined]
        decoded = _round_trip(plan)
        assert decoded == plan
        _assert_same_evaluation(plan, decoded)


def test_the_plan_at_the_origin_round_trips() -> None:
    plan = _mintime_plan((0.0, 0.0, 0.0), 1.0)
    assert plan.trajectory.solution.jerk == (0.0,)  # type: ignore[attr-defined]
    decoded = _round_trip(plan)
    assert decoded == plan
    _assert_same_evaluation(plan, decoded)


def test_random_mintime_plans_with_2_switches_round_trip_bit_for_bit() -> None:
    rng = np.random.default_rng(9)
    planner, _ = _planner_end(1.7)
    seen = set()
    for _ in range(200):
        x = rng.normal(0.0, [4.0, 2.0, 1.0])
        if not planner.graph.modes[MODE_MINTIME].region.contains(x):
            continue
        plan = planner.plan(float(rng.uniform(0, 100)), x, mode=MODE_MINTIME)
        seen.add(len(plan.trajectory.solution.switch_times))  # type: ignore[attr-defined]
        decoded = _round_trip(plan, signed=bool(rng.integers(2)))
        assert decoded == plan
        _assert_same_evaluation(plan, decoded)
    assert 2 in seen


def test_lqr_plans_round_trip_bit_for_bit_through_a_gain_built_from_the_config() -> None:
    planner, _ = _planner_end()
    rng = np.random.default_rng(4)
    for _ in range(50):
        x = rng.normal(0.0, [0.01, 0.01, 0.01])
        if not planner.graph.modes[MODE_LQR].region.contains(x):
            continue
        plan = planner.plan(float(rng.uniform(0, 50)), x, mode=MODE_LQR)
        assert plan.kind == "lqr"
        decoded = _round_trip(plan)
        assert decoded.trajectory.gain is not plan.trajectory.gain  # type: ignore[attr-defined]
        assert (decoded.seq, decoded.t0, decoded.q, decoded.p) == (
            plan.seq,
            plan.t0,
            plan.q,
            plan.p,
        )
        assert decoded.x_hat == plan.x_hat and decoded.eta == plan.eta
        _assert_same_evaluation(plan, decoded)


def test_reports_round_trip_with_every_reason() -> None:
    sender = _executor_end()
    receiver = PlanLinkCodec(GainBook.for_controller(CFG), 245, 190)
    for k, reason in enumerate(REASON_CODES):
        item = ReportMessage(7, k, EventReport(k, 10.0 / 3.0 + k, (1e-17, -2.5, math.pi), reason))
        assert receiver.unpack(sender.pack(item)) == item


def test_an_lqr_plan_with_a_gain_the_executor_cannot_build_is_rejected() -> None:
    planner, sender = _planner_end()
    other = ControllerConfig(Q=((2.0, 0.0, 0.0), (0.0, 1e-2, 0.0), (0.0, 0.0, 1e-4)))
    graph, _ = dual_mode_triple_integrator(other, 1.0)
    plan = Planner(graph).plan(0.0, [0.001, 0.0, 0.0], mode=MODE_LQR)
    with pytest.raises(ParameterError, match="gain"):
        sender.pack(PlanMessage(1, 0, plan))  # the planner's own book does not hold it
    foreign = PlanLinkCodec(GainBook.for_controller(other), 245, 190).pack(PlanMessage(1, 0, plan))
    with pytest.raises(PlanDecodeError) as err:
        _executor_end().unpack(foreign)
    assert err.value.reason == "unknown_gain"
    assert planner.graph is not graph


def test_wire_sizes_include_framing_and_signature() -> None:
    unsigned, signed = max_frame_sizes(), max_frame_sizes(signed=True)
    assert set(unsigned) == set(dialect.MESSAGES)
    for name in dialect.MESSAGES:
        payload = dialect.message_class(name).unpacker.size
        assert unsigned[name] == 10 + payload + 2
        assert signed[name] == unsigned[name] + 13
    # a plan whose last payload byte is not zero has the full size on the wire
    item = PlanMessage(3, 2, _mintime_plan((-2.0, 0.0, 0.0), 1.0))  # +1, -1, +1: jerk_sign[2] = 1
    assert len(_executor_end().pack(item)) == max_frame_size(dialect.PLAN_MINTIME)
    assert len(_executor_end(key=KEY, now_unix_s=NOW).pack(item)) == max_frame_size(
        dialect.PLAN_MINTIME, signed=True
    )


def test_signed_links_accept_only_fresh_frames_signed_with_their_key() -> None:
    item = ReportMessage(1, 0, EventReport(3, 1.0, (0.0, 0.0, 1.0), "timer"))
    sender = _executor_end(key=KEY, now_unix_s=NOW)
    receiver = PlanLinkCodec(GainBook.for_controller(CFG), 245, 190, key=KEY, now_unix_s=NOW)
    frame = sender.pack(item)
    assert receiver.unpack(frame) == item
    assert receiver.unpack(sender.pack(item)) == item
    cases = [
        (_executor_end().pack(item), "unsigned"),
        (_executor_end(key=bytes(32), now_unix_s=NOW).pack(item), "bad_signature"),
        (frame, "replayed"),
    ]
    for bad, reason in cases:
        with pytest.raises(PlanDecodeError) as err:
            receiver.unpack(bad)
        assert err.value.reason == reason
    with pytest.raises(ParameterError, match="now_unix_s"):
        _executor_end(key=KEY)


def _message(name: str, **fields: object) -> object:
    cls = dialect.message_class(name)
    base = {
        dialect.PLAN_MINTIME: dict(
            vehicle=1,
            axis=0,
            seq=1,
            t0=0.0,
            q=1,
            p=2,
            x_hat=[1.0, 0.0, 0.0],
            eta=3.0,
            duration=3.17,
            max_jerk=1.0,
            switch_times=[0.79, 2.38],
            arcs=3,
            jerk_sign=[-1, 1, -1],
        ),
        dialect.EVENT_REPORT: dict(
            vehicle=1, axis=0, plan_seq=1, time=1.0, x=[0.0, 0.0, 0.0], reason=1
        ),
    }[name]
    base.update(fields)
    return cls(**base)


@pytest.mark.parametrize(
    ("name", "fields"),
    [
        (dialect.PLAN_MINTIME, {"t0": math.nan}),
        (dialect.PLAN_MINTIME, {"x_hat": [1.0, math.inf, 0.0]}),
        (dialect.PLAN_MINTIME, {"arcs": 4}),
        (dialect.PLAN_MINTIME, {"arcs": 0}),
        (dialect.PLAN_MINTIME, {"switch_times": [2.38, 0.79]}),
        (dialect.PLAN_MINTIME, {"switch_times": [0.79, 3.5]}),
        (dialect.PLAN_MINTIME, {"jerk_sign": [-1, 2, -1]}),
        (dialect.PLAN_MINTIME, {"jerk_sign": [-1, 0, -1]}),
        (dialect.PLAN_MINTIME, {"max_jerk": 0.0}),
        (dialect.PLAN_MINTIME, {"eta": -1.0}),
        (dialect.PLAN_MINTIME, {"axis": 3}),
        (dialect.PLAN_MINTIME, {"vehicle": 0}),
        (dialect.EVENT_REPORT, {"reason": 9}),
        (dialect.EVENT_REPORT, {"time": math.nan}),
    ],
)
def test_bad_values_are_rejected_as_invalid(name: str, fields: dict[str, object]) -> None:
    with pytest.raises(PlanDecodeError) as err:
        decode(_message(name, **fields), GainBook.for_controller(CFG))
    assert err.value.reason == "invalid"


def test_other_messages_are_not_plan_link_messages() -> None:
    module = dialect.load()
    heartbeat = module.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)
    with pytest.raises(PlanDecodeError) as err:
        decode(heartbeat, GainBook.for_controller(CFG))
    assert err.value.reason == "not_plan_link"


def test_encoding_refuses_values_the_wire_cannot_carry() -> None:
    book = GainBook.for_controller(CFG)
    with pytest.raises(ParameterError, match="seq"):
        encode(PlanMessage(1, 0, _mintime_plan((-2.0, 0.0, 0.0), 1.0, seq=2**32)), book)
    with pytest.raises(ParameterError, match="reason"):
        encode(ReportMessage(1, 0, EventReport(1, 0.0, (0.0, 0.0, 0.0), "bored")), book)
    with pytest.raises(ParameterError, match="axis"):
        ReportMessage(1, 5, EventReport(1, 0.0, (0.0, 0.0, 0.0), "delta"))


def test_the_dialect_owns_its_block_and_extends_common() -> None:
    module = dialect.load()
    ours = {cls.msgname: i for i, cls in module.mavlink_map.items() if i in dialect.MESSAGE_IDS}
    assert set(ours) == set(dialect.MESSAGES)
    from pymavlink.dialects.v20 import all as every_public_dialect
    from pymavlink.dialects.v20 import common

    assert not set(every_public_dialect.mavlink_map) & set(dialect.MESSAGE_IDS)
    assert not {i & 0xFFFF for i in every_public_dialect.mavlink_map} & {
        i & 0xFFFF for i in dialect.MESSAGE_IDS
    }
    for i, cls in common.mavlink_map.items():
        assert module.mavlink_map[i].crc_extra == cls.crc_extra


def test_the_generated_module_is_cached_by_the_xml_and_pymavlink(
    tmp_path: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert dialect.cache_key(b"<mavlink/>") != dialect.cache_key()
    monkeypatch.setenv("ETMAV_CACHE_DIR", str(tmp_path))
    assert str(dialect.cache_dir()).startswith(str(tmp_path))
    out = dialect.cache_dir() / "x.py"
    dialect.generate(out)
    assert "MAVLink_etmav_plan_lqr_message" in out.read_text()


def test_gain_fingerprints_tell_gains_apart() -> None:
    book = GainBook.for_controller(CFG)
    graph, _ = dual_mode_triple_integrator(CFG, 1.0)
    gain = graph.solver(MODE_LQR, MODE_LQR).gain  # type: ignore[attr-defined]
    assert book.reference(gain) == gain_fingerprint(gain)
    assert book.gain(gain_fingerprint(gain)) is not gain  # built separately, same bits
    other = lqr(TRIPLE_INTEGRATOR_A, TRIPLE_INTEGRATOR_B, CFG.Q_matrix, [[2.0]])
    assert gain_fingerprint(other) != gain_fingerprint(gain)
