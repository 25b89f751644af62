"""The flight's rules for real air, as tables through the state machine's public interface: a
vehicle on the ground climbs before any launch, what cannot be flown from the ground is refused
before arming, and the failsafes that watch the vehicle itself (envelope, floor, vertical
speed, growing oscillations)."""

from __future__ import annotations

import dataclasses

import pytest

from etmav.companion import actions as act
from etmav.companion.failsafes import FailsafeMemory, OscillationMonitor, failsafe
from etmav.companion.observation import CommandState as C
from etmav.companion.observation import Phase as P
from tests.test_flight_state_machine import AIR, CFG, kinds, machine_in, obs

RANDOM = dataclasses.replace(
    AIR,
    initial_state=((0.2, -0.3, -5.0), (0.5, 0.0, -0.2), (0.0, 0.1, 0.0)),
    launch_from_ned_m=(0.4, -0.5, -4.6),
    takeoff_height_m=2.0,
)


def test_a_drawn_start_on_the_ground_climbs_then_flies_to_the_launch_then_launches() -> None:
    m = machine_in(P.ENGAGING, RANDOM)
    ground = {"on_ground": True, "down_m": 0.1, "pos_ned_m": (3.0, 4.0, 0.1)}
    acts = m.step(obs(command=C.ACCEPTED, **ground))
    assert acts == [act.FlyTo((3.0, 4.0, -1.9))] and m.phase == P.TAKEOFF
    # still on the ground as the rotors spin up: no rule fires (landed, floor)
    assert m.step(obs(now=100.5, target_error_m=2.0, speed_m_s=0.0, **ground)) == []
    acts = m.step(obs(now=101.0, target_error_m=0.05, speed_m_s=0.05, down_m=-1.9))
    assert acts == [act.FlyTo((0.4, -0.5, -4.6))] and m.phase == P.TAKEOFF
    acts = m.step(obs(now=104.0, target_error_m=0.05, speed_m_s=0.05, down_m=-4.6))
    assert kinds(acts) == ["Launch"] and m.phase == P.LAUNCH


def test_a_start_under_the_floor_is_refused_before_arming() -> None:
    low = dataclasses.replace(RANDOM, launch_from_ned_m=(0.0, 0.0, -0.5))
    m = machine_in(P.PRESTREAM, low)
    acts = m.step(obs(now=3.0, mode="HOLD", armed=False, on_ground=True, down_m=0.0))
    assert kinds(acts) == ["Failsafe(below_floor)", "StopStream", "RecordFinal"]
    assert "the launch's start is 0.50 m above the take-off point" in m.message


def test_the_floor_is_armed_once_above_it_and_fires_below_it() -> None:
    m = machine_in(P.ENGAGING, RANDOM)
    m.step(obs(command=C.ACCEPTED, on_ground=True, down_m=0.0))  # the take-off point: 0
    assert m.step(obs(now=100.2, target_error_m=2.0, down_m=-0.5)) == []  # not armed yet
    assert m.step(obs(now=100.5, target_error_m=1.0, down_m=-1.5)) == []  # armed
    acts = m.step(obs(now=100.8, target_error_m=1.0, down_m=-0.9))
    assert kinds(acts)[0] == "Failsafe(floor)" and "0.90 m above" in m.message


@pytest.mark.parametrize(
    ("vd", "said"), [(3.5, "descending at 3.50 m/s"), (-4.5, "climbing at 4.50 m/s")]
)
def test_the_vertical_speed_is_bounded(vd: float, said: str) -> None:
    m = machine_in(P.FLYING)
    acts = m.step(obs(vehicle_t=11.0, vel_ned_m_s=(0.0, 0.0, vd)))
    assert kinds(acts) == [
        "Failsafe(vertical_speed)",
        "StopStream",
        "RecordFinal",
        "SetMode(HOLD, final)",
    ]
    assert said in m.message


def test_air_beyond_the_envelope_is_a_failsafe_once_it_lasts() -> None:
    m = machine_in(P.FLYING)  # envelope_s: 0.3 s
    said = "holding station needs 50.7 deg of tilt, beyond the tilt limit of 35 deg"
    assert m.step(obs(now=100.0, vehicle_t=11.0, envelope_exceeded=said)) == []
    assert m.step(obs(now=100.1, vehicle_t=11.0, envelope_exceeded="")) == []  # a gust: reset
    assert m.step(obs(now=100.2, vehicle_t=11.0, envelope_exceeded=said)) == []
    acts = m.step(obs(now=100.6, vehicle_t=11.0, envelope_exceeded=said))
    assert kinds(acts)[0] == "Failsafe(envelope)" and m.message == f"envelope: {said}"


def _swing(mon: OscillationMonitor, peaks: list[float]) -> str:
    """Half-sine swings of the north velocity with these peaks, alternating in sign."""
    import math

    said = ""
    for k, peak in enumerate(peaks):
        sign = 1 if k % 2 == 0 else -1
        for i in range(1, 20):
            said = said or mon.update((sign * peak * math.sin(math.pi * i / 20), 0.0, 0.0))
    return said


def test_growing_swings_are_an_oscillation_and_settling_ones_are_not() -> None:
    grow = _swing(OscillationMonitor(1.25, 0.5), [0.3, 0.4, 0.55, 0.75])
    assert grow.startswith("the n velocity's swings grow: 0.30, 0.40, 0.55, ")  # mid-swing
    # a hover's wobble, then one planned move (a launch into a moving state): no oscillation
    assert _swing(OscillationMonitor(1.25, 0.5), [0.06, 0.09, 0.15, 1.0]) == ""
    assert _swing(OscillationMonitor(1.25, 0.5), [1.0, 0.6, 0.4, 0.2, 0.1]) == ""
    # growing, but still slow (under oscillation_min_m_s): not yet
    assert _swing(OscillationMonitor(1.25, 0.5), [0.1, 0.15, 0.22, 0.33]) == ""
    # noise about zero is no swing at all
    assert _swing(OscillationMonitor(1.25, 0.5), [0.01, 0.02, 0.03, 0.04, 0.05]) == ""


def test_growing_oscillation_ends_the_flight() -> None:
    import math

    m = machine_in(P.FLYING)
    out: list[str] = []
    t = 100.0
    for k, peak in enumerate([0.3, 0.45, 0.7, 1.1]):
        for i in range(1, 20):
            t += 0.02
            vd = (1 if k % 2 == 0 else -1) * peak * math.sin(math.pi * i / 20)
            out += kinds(m.step(obs(now=t, vehicle_t=11.0, vel_ned_m_s=(0.0, 0.0, vd))))
    assert "Failsafe(oscillation)" in out and "the d velocity's swings grow" in m.message


def _swings_through(phases: list[P], peaks: list[float]) -> list[str]:
    """Velocity swings of the given peaks (one per phase) through the failsafe rules."""
    import math

    mem, fired, t = FailsafeMemory(), [], 100.0
    for k, (phase, peak) in enumerate(zip(phases, peaks, strict=True)):
        for i in range(1, 20):
            t += 0.02
            vd = (1 if k % 2 == 0 else -1) * peak * math.sin(math.pi * i / 20)
            rule = failsafe(phase, obs(now=t, vehicle_t=11.0, vel_ned_m_s=(0.0, 0.0, vd)), CFG, mem)
            if rule is not None:
                fired.append(rule.kind)
    return fired


def test_swings_of_different_phases_are_no_oscillation() -> None:
    # a take-off's climb and its move to the launch's start, then the launch: planned swings
    # that grow from one phase to the next; each phase counts its own (the false alarm seen
    # in a 6 m/s wind, at the first sample of the scenario)
    peaks = [0.3, 0.45, 0.7, 1.1]
    assert _swings_through([P.TAKEOFF, P.TAKEOFF, P.LAUNCH, P.FLYING], peaks) == []
    assert set(_swings_through([P.FLYING] * 4, peaks)) == {"oscillation"}


def test_the_default_config_has_the_rules_on() -> None:
    fs = CFG.failsafes
    assert fs.floor_m > 0 and fs.max_descent_m_s > 0 and fs.envelope_s >= 0


def test_a_launch_strayed_from_is_flown_again_from_the_measured_state() -> None:
    """The launch's feedback: a state off its quintic by the send-on-delta threshold restarts
    the rest of the launch from that state, to the same end state at the same end time."""
    import numpy as np

    from etmav.companion.executor import AxisExecutor
    from etmav.scheduler.plan_link import InProcessPlanLink
    from etmav.vehicle.estimation import StateSample

    def sample(t: float, x: np.ndarray) -> StateSample:
        return StateSample(t, x, np.eye(3), x[:, 0].copy(), x[:, 1].copy(), x[:, 2].copy())

    ex, link = AxisExecutor(CFG), InProcessPlanLink()
    start = np.zeros((3, 3))
    start[:, 0] = (0.0, 0.0, -5.0)
    end = ((1.0, 0.0, -5.0), (0.5, 0.0, 0.0), (0.0, 0.0, 0.0))
    ex.launch(sample(0.0, start), end, 0.0, 3.0)
    on = np.array([ex.reference(1.0)[i][:3] for i in range(3)])
    ex.check(sample(1.0, on), link)
    assert ex.launch_corrections == 0
    off = on.copy()
    off[0, 1] += 0.1  # 10 cm/s too fast north
    ex.check(sample(1.02, off), link)
    assert ex.launch_corrections == 1
    assert ex.reference(1.02)[0][1] == pytest.approx(off[0, 1])  # from the measured state
    assert ex.reference(3.0)[0][:3] == pytest.approx(end[0][0:1] + (0.5, 0.0))  # same end
    assert set(ex.max_divergence) == {"launch"}  # what the failsafe saw, in the launch too
