"""The flight state machine as tables: phase and observation in, actions and the next phase out,
through its public interface only (``step``, ``phase``, ``exit_code``, ``failsafes``)."""

from __future__ import annotations

import dataclasses
from typing import Any

import pytest

from etmav.companion import actions as act
from etmav.companion import flight as fl
from etmav.companion.observation import CommandState as C
from etmav.companion.observation import Observation
from etmav.companion.observation import Phase as P
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget

CFG = DaemonConfig(hover_thrust=0.5)
AIR = DaemonTarget("t", (0.0, 0.0, -3.0), duration_s=10.0)
LAUNCHED = dataclasses.replace(
    AIR, initial_state=((0.0, 0.0, -3.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0))
)
GROUND = dataclasses.replace(AIR, start_ned_m=(0.0, 0.0, -2.0))

#: an autopilot in OFFBOARD, armed, with a fresh estimate: the state while flying
OK = Observation(
    now=100.0,
    vehicle_t=50.0,
    autopilot=True,
    heartbeat_age_s=0.2,
    mode="OFFBOARD",
    armed=True,
    hover_thrust_known=True,
    estimate_ready=True,
    position_age_s=0.01,
    setpoints_sent=100,
    target_error_m=0.01,
    speed_m_s=0.01,
    down_m=-3.0,
    autopilot_age_s=0.02,
    latency_s=0.01,
    latency_known=True,
)


def obs(**kw: Any) -> Observation:
    return dataclasses.replace(OK, **kw)


def machine_in(
    phase: P, target: DaemonTarget = AIR, cfg: DaemonConfig = CFG, **steps: Any
) -> fl.FlightStateMachine:
    """A state machine walked into ``phase`` by observations (never by writing its fields)."""
    m = fl.FlightStateMachine(cfg, target)
    m.start(0.0)
    walk = [  # the phase, and an observation that leaves it for the next one
        (P.CONNECT, obs(now=1.0, mode="HOLD", armed=False)),
        (P.CONFIGURE, obs(now=1.1, mode="HOLD", armed=False)),
        (P.PRESTREAM, obs(now=3.0, mode="HOLD", armed=False)),
        (P.ARMING, obs(now=3.1, mode="HOLD", armed=True, command=C.ACCEPTED)),
    ]
    for here, o in walk:
        if m.phase == phase:
            return m
        assert m.phase == here
        m.step(o)
    if m.phase == phase:
        return m
    # the heartbeat heard so far still shows HOLD: PX4 acknowledged OFFBOARD a moment ago
    engaged = obs(now=3.2, vehicle_t=10.0, command=C.ACCEPTED, mode="HOLD", **steps)
    m.step(engaged)  # -> takeoff, launch or flying
    if m.phase == P.TAKEOFF and phase != P.TAKEOFF:
        m.step(obs(now=4.0, vehicle_t=11.0, target_error_m=0.01, speed_m_s=0.01))
    if m.phase == P.LAUNCH and phase != P.LAUNCH:
        m.step(obs(now=7.0, vehicle_t=20.0))
    assert m.phase == phase, m.phase
    return m


def kinds(actions: list[act.Action]) -> list[str]:
    out = []
    for a in actions:
        name = type(a).__name__
        if isinstance(a, act.SetMode):
            name += f"({a.mode}{', final' if a.final else ''})"
        elif isinstance(a, act.Failsafe):
            name += f"({a.kind})"
        out.append(name)
    return out


# -- the way to the scenario ---------------------------------------------------------------------

WAY = [
    # phase, observation, actions, next phase
    (P.CONNECT, obs(now=5.0, autopilot=False), [], P.CONNECT),
    (P.CONNECT, obs(now=1.0), ["RequestStreams"], P.CONFIGURE),
    (
        P.CONFIGURE,
        obs(now=1.2, hover_thrust_known=False, estimate_ready=False),
        ["RequestParam"],
        P.CONFIGURE,
    ),
    (P.CONFIGURE, obs(now=1.2), ["StartStream"], P.PRESTREAM),
    (P.PRESTREAM, obs(now=1.5), [], P.PRESTREAM),  # prestream_s (1 s) not over
    (P.PRESTREAM, obs(now=3.0, setpoints_sent=1), [], P.PRESTREAM),  # two setpoints at least
    (P.PRESTREAM, obs(now=3.0, mode="HOLD", armed=False), ["Arm"], P.ARMING),
    (P.PRESTREAM, obs(now=3.0, mode="HOLD"), ["SetMode(OFFBOARD)"], P.ENGAGING),
    (P.PRESTREAM, obs(now=3.0), ["StartScenario"], P.FLYING),  # already in OFFBOARD, armed
    (P.ARMING, obs(mode="HOLD", armed=False, command=C.PENDING), [], P.ARMING),
    (P.ARMING, obs(mode="HOLD", command=C.ACCEPTED), ["SetMode(OFFBOARD)"], P.ENGAGING),
    (P.ENGAGING, obs(mode="HOLD", command=C.PENDING), [], P.ENGAGING),
    (P.ENGAGING, obs(command=C.ACCEPTED), ["StartScenario"], P.FLYING),
]


@pytest.mark.parametrize(("phase", "o", "actions", "after"), WAY)
def test_the_way_to_the_scenario(phase: P, o: Observation, actions: list[str], after: P) -> None:
    m = machine_in(phase)
    assert kinds(m.step(o)) == actions
    assert m.phase == after and m.exit_code == 0


def test_a_ground_spawn_takes_off_first_and_a_moving_start_is_launched_into() -> None:
    m = machine_in(P.ENGAGING, GROUND)
    acts = m.step(obs(command=C.ACCEPTED, on_ground=True, down_m=0.0))
    assert acts == [act.FlyTo((0.0, 0.0, -2.0))] and m.phase == P.TAKEOFF
    assert m.step(obs(now=101.0, target_error_m=0.5, speed_m_s=0.0)) == []
    assert kinds(m.step(obs(now=102.0, target_error_m=0.05, speed_m_s=0.05))) == ["StartScenario"]
    m = machine_in(P.ENGAGING, LAUNCHED)
    assert kinds(m.step(obs(command=C.ACCEPTED, vehicle_t=40.0))) == ["Launch"]
    assert m.launch_t0 == 40.0 and m.phase == P.LAUNCH
    assert m.step(obs(vehicle_t=42.9)) == []  # launch_s = 3 s on the vehicle's clock
    assert kinds(m.step(obs(vehicle_t=43.0))) == ["StartScenario"]
    assert m.scenario_t0 == 43.0 and m.phase == P.FLYING


def test_the_scenario_ends_on_the_vehicle_clock_with_the_end_action() -> None:
    m = machine_in(P.FLYING)  # t0 = vehicle 10.0, duration 10 s
    assert m.step(obs(now=1000.0, vehicle_t=19.99)) == []  # local time does not end it
    assert kinds(m.step(obs(vehicle_t=20.0))) == [
        "RecordFinal",
        "StopStream",
        "SetMode(HOLD, final)",
    ]
    assert m.phase == P.ENDING
    assert m.step(obs(vehicle_t=20.1, command=C.PENDING)) == []
    m.step(obs(vehicle_t=20.2, command=C.ACCEPTED))
    assert m.phase == P.DONE and m.exit_code == 0


def test_an_ending_the_autopilot_refuses_exits_1() -> None:
    m = machine_in(P.FLYING)
    m.step(obs(vehicle_t=30.0))
    m.step(obs(vehicle_t=30.1, command=C.REFUSED, command_text="command 176 -> DENIED"))
    assert m.phase == P.DONE and m.exit_code == 1 and "DENIED" in m.message


# -- failsafes ------------------------------------------------------------------------------------

FAILSAFES = [
    # phase, observation, failsafe, actions
    (
        P.FLYING,
        obs(heartbeat_age_s=3.5, autopilot_age_s=3.5),
        "autopilot_lost",
        ["Failsafe(autopilot_lost)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"],
    ),
    (
        P.FLYING,
        obs(tilt_deg=55.0),
        "tilt",
        ["Failsafe(tilt)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"],
    ),
    (
        P.FLYING,
        obs(latency_s=0.2),
        "latency",
        ["Failsafe(latency)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"],
    ),
    (
        P.PRESTREAM,
        obs(now=1.3, latency_s=0.2),
        "latency",
        ["Failsafe(latency)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"],
    ),
    (
        P.FLYING,
        obs(telemetry_stale=True, position_age_s=0.7),
        "telemetry_stale",
        ["Failsafe(telemetry_stale)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"],
    ),
    (
        P.PRESTREAM,
        obs(now=1.3, telemetry_stale=True, position_age_s=0.7),
        "telemetry_stale",
        ["Failsafe(telemetry_stale)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"],
    ),
    (
        P.FLYING,
        obs(rejected_in_row=3, rejection="not finite"),
        "bad_setpoint",
        ["Failsafe(bad_setpoint)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"],
    ),
    (
        P.ARMING,
        obs(mode="HOLD", armed=False, command=C.REFUSED, command_text="DENIED: not ready"),
        "arm_refused",
        ["Failsafe(arm_refused)", "StopStream", "RecordFinal"],
    ),
    (
        P.ENGAGING,
        obs(mode="HOLD", command=C.REFUSED),
        "offboard_refused",
        ["Failsafe(offboard_refused)", "StopStream", "RecordFinal"],
    ),
    (
        P.CONNECT,
        obs(now=31.0, autopilot=False),
        "no_autopilot",
        ["Failsafe(no_autopilot)", "StopStream", "RecordFinal"],
    ),
    (
        P.CONFIGURE,
        obs(now=40.0, estimate_ready=False, hover_thrust_known=False),
        "no_telemetry",
        ["Failsafe(no_telemetry)", "StopStream", "RecordFinal"],
    ),
    (  # a wrong key: nothing verifies, frames fail their signature
        P.CONNECT,
        obs(now=5.5, autopilot=False, signing=True, bad_signatures=40, bad_signature_from=1),
        "bad_key",
        ["Failsafe(bad_key)", "StopStream", "RecordFinal"],
    ),
    (  # no key: the autopilot's frames are signed, and it answers nothing unsigned
        P.CONFIGURE,
        obs(now=6.5, estimate_ready=False, hover_thrust_known=False, signed_in=30),
        "no_key",
        ["Failsafe(no_key)", "StopStream", "RecordFinal"],
    ),
]


@pytest.mark.parametrize(("phase", "o", "kind", "actions"), FAILSAFES)
def test_failsafes(phase: P, o: Observation, kind: str, actions: list[str]) -> None:
    m = machine_in(phase, cfg=dataclasses.replace(CFG, reconnect_window_s=0.0))
    assert kinds(m.step(o)) == actions
    assert m.phase == P.FAILED and m.exit_code == 1
    assert [f.kind for f in m.failsafes] == [kind] and m.failsafes[0].phase == phase.value
    assert m.message.startswith(kind)
    assert m.step(obs(now=o.now + 1.0)) == []  # nothing happens after a failsafe


def test_landed_is_believed_once_a_position_sample_follows_the_ground_report() -> None:
    """EXTENDED_SYS_STATE has no time stamp: "on the ground" in flight is a landing once a
    position sample on the autopilot's clock comes after it; an autopilot that restarted in
    flight says it before its clock is seen to have gone back (its samples are refused), and
    that is told as the restart."""
    m = machine_in(P.FLYING)
    assert m.step(obs(vehicle_t=10.1, on_ground=True, positions=100)) == []
    assert m.phase == P.FLYING
    acts = kinds(m.step(obs(vehicle_t=10.12, on_ground=True, positions=101)))
    assert acts == ["Failsafe(landed)", "StopStream", "RecordFinal"]
    assert [f.kind for f in m.failsafes] == ["landed"]
    r = machine_in(P.FLYING)
    assert r.step(obs(vehicle_t=10.1, on_ground=True, positions=100)) == []
    said = "its clock went back from 70.0 s to 0.1 s: the autopilot restarted"
    r.step(obs(vehicle_t=10.12, on_ground=True, positions=100, autopilot_restarted=said))
    assert [f.kind for f in r.failsafes] == ["autopilot_restarted"]


NOT_FAILSAFES = [
    (P.CONNECT, obs(now=5.0, autopilot=False, heartbeat_age_s=99.0, telemetry_stale=True)),
    (P.FLYING, obs(heartbeat_age_s=2.9, position_age_s=0.49)),
    (P.FLYING, obs(rejected_in_row=2)),
    (P.ENGAGING, obs(mode="HOLD", command=C.PENDING)),  # not in OFFBOARD yet: no mode change
    # the heartbeat that arrived before OFFBOARD was accepted still says HOLD
    (P.FLYING, obs(now=3.3, vehicle_t=10.1, mode="HOLD", heartbeat_age_s=0.5)),
]


#: What a heartbeat says, and the failsafe it is once a second heartbeat says it again; both
#: command nothing (someone else has the vehicle, or it is disarmed).
HEARTBEAT_FAILSAFES = [
    (obs(now=3.5, vehicle_t=10.3, mode="POSCTL"), "mode_changed"),  # someone else took it
    (obs(now=3.5, vehicle_t=10.3, armed=False), "disarmed"),
]


@pytest.mark.parametrize(("o", "kind"), HEARTBEAT_FAILSAFES)
def test_a_heartbeat_failsafe_fires_on_the_second_heartbeat(o: Observation, kind: str) -> None:
    m = machine_in(P.FLYING)
    first = dataclasses.replace(o, heartbeats=5)
    assert kinds(m.step(first)) == ["ConfirmHeartbeat"]  # ask the autopilot again, fly on
    assert m.phase == P.FLYING and not m.failsafes
    assert m.step(dataclasses.replace(first, now=first.now + 0.5)) == []  # asked once
    second = dataclasses.replace(first, now=first.now + 0.6, heartbeats=6)
    assert m.step(second) == []  # no position sample on the autopilot's clock since the first
    third = dataclasses.replace(second, now=second.now + 0.02, positions=second.positions + 1)
    assert kinds(m.step(third)) == [f"Failsafe({kind})", "StopStream", "RecordFinal"]
    assert m.phase == P.FAILED and m.exit_code == 1 and m.message.startswith(kind)


@pytest.mark.parametrize(("o", "kind"), HEARTBEAT_FAILSAFES)
def test_one_heartbeat_that_the_next_denies_ends_nothing(o: Observation, kind: str) -> None:
    """One stray or spoofed heartbeat (a datagram on an unsigned link) is doubted, and the next
    one, in OFFBOARD and armed, clears it; a later one saying it again is doubted afresh."""
    m = machine_in(P.FLYING)
    assert kinds(m.step(dataclasses.replace(o, heartbeats=5))) == ["ConfirmHeartbeat"]
    assert m.step(obs(now=o.now + 0.1, vehicle_t=10.4, heartbeats=6)) == []
    assert kinds(m.step(dataclasses.replace(o, now=o.now + 1.0, heartbeats=7))) == [
        "ConfirmHeartbeat"
    ]
    assert m.step(obs(now=o.now + 1.1, vehicle_t=11.4, heartbeats=8)) == []
    assert m.phase == P.FLYING and not m.failsafes, kind


def test_other_failsafes_fire_while_a_heartbeat_is_doubted() -> None:
    m = machine_in(P.FLYING)
    m.step(obs(now=3.5, vehicle_t=10.3, mode="POSCTL", heartbeats=5))
    acts = m.step(obs(now=3.6, vehicle_t=10.4, mode="POSCTL", heartbeats=5, tilt_deg=55.0))
    assert kinds(acts) == ["Failsafe(tilt)", "StopStream", "RecordFinal", "SetMode(HOLD, final)"]


def test_a_mode_change_before_the_first_offboard_heartbeat_is_caught() -> None:
    m = machine_in(P.FLYING)  # engaged at local 3.2, the last heartbeat (HOLD) before that
    assert m.step(obs(now=3.3, vehicle_t=10.1, mode="HOLD", heartbeat_age_s=0.5)) == []
    heard = obs(now=3.5, vehicle_t=10.3, mode="POSCTL", heartbeat_age_s=0.1, heartbeats=2)
    assert kinds(m.step(heard)) == ["ConfirmHeartbeat"]  # heard 3.4
    again = dataclasses.replace(heard, now=3.52, heartbeat_age_s=0.01, heartbeats=3, positions=1)
    assert kinds(m.step(again)) == ["Failsafe(mode_changed)", "StopStream", "RecordFinal"]


@pytest.mark.parametrize(("phase", "o"), NOT_FAILSAFES)
def test_what_is_not_a_failsafe(phase: P, o: Observation) -> None:
    m = machine_in(phase)
    m.step(o)
    assert m.phase != P.FAILED and not m.failsafes


def test_an_autopilot_gone_silent_is_lost_even_as_its_attitude_goes_stale_first() -> None:
    """The autopilot stops mid-burst: its last attitude came just before its last position, so
    the telemetry goes stale on the attitude while the position is 0.49 s old; nothing at all
    has come since. That is a silent autopilot (wait for it), not stale telemetry (HOLD)."""
    m = machine_in(P.FLYING)
    gone = obs(
        telemetry_stale=True, telemetry_age_s=0.501, position_age_s=0.49, autopilot_age_s=0.49
    )
    assert kinds(m.step(gone)) == ["StopStream"] and m.phase == P.WAITING and not m.failsafes


def _heard_after(m: fl.FlightStateMachine, quiet_s: float) -> None:
    """Telemetry until 0.52 s ago, then no frame at all for ``quiet_s`` of it, and now a frame
    (a heartbeat) without telemetry."""
    assert m.step(obs(vehicle_t=10.1, telemetry_age_s=0.02, autopilot_age_s=0.02)) == []
    assert m.step(obs(vehicle_t=10.1, telemetry_age_s=0.42, autopilot_age_s=quiet_s)) == []
    m.step(obs(vehicle_t=10.1, telemetry_stale=True, telemetry_age_s=0.52, autopilot_age_s=0.05))


def test_an_autopilot_silent_then_heard_without_its_telemetry_is_lost_not_stale() -> None:
    """Killed and started again: nothing for 0.4 s, then the new autopilot's heartbeats, and no
    telemetry (its streams are not asked for yet). It went silent (wait for it, configure it
    again: there its restart is told), not stale telemetry (HOLD). A gap that short while
    frames flow is not that."""
    m = machine_in(P.FLYING)
    _heard_after(m, 0.42)
    assert m.phase == P.WAITING and not m.failsafes
    s = machine_in(P.FLYING, cfg=dataclasses.replace(CFG, reconnect_window_s=0.0))
    _heard_after(s, 0.15)
    assert [f.kind for f in s.failsafes] == ["telemetry_stale"]


def test_positions_without_an_attitude_yet_are_no_silent_autopilot() -> None:
    """A lossy link (40 %): the first position is in, the first attitude not yet, frames flow;
    that is neither a lost autopilot (no wait, no rejoin) nor a failsafe."""
    m = machine_in(P.CONFIGURE)
    lossy = obs(now=1.2, mode="HOLD", armed=False, estimate_ready=False, telemetry_stale=True)
    assert m.step(dataclasses.replace(lossy, position_age_s=0.01, autopilot_age_s=0.01)) == []
    assert m.phase == P.CONFIGURE and not m.failsafes and not m.outages


def test_an_autopilot_lost_before_engaging_means_a_fresh_start_on_its_return() -> None:
    """Lost while configuring: once it is back, the launch is flown (nothing to join yet)."""
    m = machine_in(P.CONFIGURE, LAUNCHED)
    gone = obs(now=1.2, mode="HOLD", armed=False, autopilot_age_s=3.5, heartbeat_age_s=3.5)
    assert kinds(m.step(gone)) == ["StopStream"] and m.phase == P.WAITING
    assert kinds(m.step(obs(now=2.0, mode="HOLD", armed=False))) == ["RequestStreams"]
    m.step(obs(now=2.1, mode="HOLD", armed=False))  # the estimate: prestream
    assert kinds(m.step(obs(now=4.0, mode="HOLD", armed=False))) == ["Arm"]
    assert kinds(m.step(obs(now=4.1, mode="HOLD", command=C.ACCEPTED))) == ["SetMode(OFFBOARD)"]
    assert kinds(m.step(obs(now=4.2, vehicle_t=9.0, command=C.ACCEPTED))) == ["Launch"]


def test_a_lost_ack_is_made_good_by_the_heartbeat_heard_after_the_command() -> None:
    """On a lossy link the COMMAND_ACK may never come: a heartbeat heard after the command that
    shows it done (armed; OFFBOARD and armed) is as good; one heard before it is not."""
    m = machine_in(P.ARMING)  # armed at local 3.0
    timed_out = obs(now=5.1, mode="HOLD", command=C.REFUSED, command_text="command 400 -> TIMEOUT")
    assert kinds(m.step(dataclasses.replace(timed_out, heartbeat_age_s=0.3))) == [
        "SetMode(OFFBOARD)"
    ]
    assert m.phase == P.ENGAGING  # since local 5.1
    before = obs(now=5.3, command=C.PENDING, heartbeat_age_s=0.3)  # heard at 5.0: before it
    assert m.step(before) == [] and m.phase == P.ENGAGING
    after = obs(now=7.2, command=C.REFUSED, command_text="command 176 -> TIMEOUT")
    assert kinds(m.step(dataclasses.replace(after, heartbeat_age_s=0.5))) == ["StartScenario"]
    assert m.phase == P.FLYING and not m.failsafes
    unheard = machine_in(P.ENGAGING)
    stale = obs(now=5.0, command=C.REFUSED, command_text="TIMEOUT", heartbeat_age_s=2.0)
    unheard.step(stale)  # the OFFBOARD it shows was heard before the command: no evidence
    assert [f.kind for f in unheard.failsafes] == ["offboard_refused"]


def test_leaving_offboard_by_our_own_command_is_not_a_mode_change() -> None:
    m = machine_in(P.FLYING)
    m.step(obs(stop_requested="SIGINT"))
    assert m.phase == P.ENDING and m.stop_reason == "SIGINT"
    m.step(obs(mode="HOLD", command=C.PENDING))
    assert m.phase == P.DONE and not m.failsafes
    assert m.exit_code == fl.EXIT_INTERRUPTED  # a flight cut short is not a success


def test_a_stop_request_ends_with_the_signal_action() -> None:
    m = fl.FlightStateMachine(dataclasses.replace(CFG, signal_action="land"), AIR)
    m.start(0.0)
    m.step(obs(now=1.0))
    m.step(obs(now=1.1))
    acts = m.step(obs(now=1.2, stop_requested="SIGTERM"))
    assert kinds(acts) == ["RecordFinal", "StopStream", "SetMode(LAND, final)"]
    before = fl.FlightStateMachine(CFG, AIR)
    before.start(0.0)
    assert kinds(before.step(obs(autopilot=False, stop_requested="SIGINT"))) == [
        "RecordFinal",
        "StopStream",
    ]
    assert before.phase == P.DONE  # nothing to command before the autopilot is found


def test_a_lost_heartbeat_while_ending_is_the_end_not_a_failsafe() -> None:
    m = machine_in(P.FLYING)
    m.step(obs(vehicle_t=30.0))
    m.step(obs(heartbeat_age_s=5.0, autopilot_age_s=5.0, command=C.PENDING))
    assert m.phase == P.DONE and not m.failsafes


def test_a_divergence_ends_the_flight_only_when_it_lasts() -> None:
    m = machine_in(P.FLYING)  # divergence_m 0.5 m for 0.5 s by default
    assert m.step(obs(now=100.0, vehicle_t=11.0, divergence_m=0.8)) == []
    assert m.step(obs(now=100.3, vehicle_t=11.3, divergence_m=0.1)) == []  # came back: reset
    assert m.step(obs(now=100.4, vehicle_t=11.4, divergence_m=0.8)) == []
    acts = m.step(obs(now=100.95, vehicle_t=11.95, divergence_m=0.8))
    assert kinds(acts) == [
        "Failsafe(divergence)",
        "StopStream",
        "RecordFinal",
        "SetMode(HOLD, final)",
    ]


def test_the_quality_failsafes_command_the_configured_action() -> None:
    cfg = dataclasses.replace(CFG, failsafes=dataclasses.replace(CFG.failsafes, action="land"))
    m = machine_in(P.FLYING, cfg=cfg)
    assert kinds(m.step(obs(tilt_deg=60.0)))[-1] == "SetMode(LAND, final)"


def test_the_end_outside_the_tolerance_exits_3() -> None:
    m = machine_in(P.FLYING)
    m.step(obs(vehicle_t=20.0, target_error_m=0.05, speed_m_s=0.0))
    m.step(obs(vehicle_t=20.1, command=C.ACCEPTED))
    assert m.phase == P.DONE and m.exit_code == fl.EXIT_OUT_OF_TOLERANCE
    assert "5.0 cm" in m.message


REFUSALS = [
    # (phase's observation at the end of the prestream, target, the refusal)
    (obs(now=3.0, mode="RETURN"), AIR, "autopilot_failsafe"),
    (obs(now=3.0, mode="LAND"), AIR, "autopilot_failsafe"),
    (obs(now=3.0, mode="POSCTL"), dataclasses.replace(AIR, resume=True), "not_in_hold"),
    (obs(now=3.0, mode="HOLD", target_error_m=60.0), AIR, "out_of_range"),
]


@pytest.mark.parametrize(("o", "target", "kind"), REFUSALS)
def test_what_the_daemon_refuses_to_take(o: Observation, target: DaemonTarget, kind: str) -> None:
    m = machine_in(P.PRESTREAM, target)
    acts = m.step(o)
    assert kinds(acts) == [f"Failsafe({kind})", "StopStream", "RecordFinal"]  # no command


def test_a_resumed_flight_joins_from_where_the_vehicle_is() -> None:
    resume = dataclasses.replace(LAUNCHED, resume=True)
    m = machine_in(P.PRESTREAM, resume)
    assert kinds(m.step(obs(now=3.0, mode="HOLD"))) == ["SetMode(OFFBOARD)"]
    assert kinds(m.step(obs(now=3.1, mode="HOLD", command=C.ACCEPTED))) == ["StartScenario"]
    assert m.phase == P.FLYING and m.launch_t0 is None  # no second launch
    took = machine_in(P.PRESTREAM, dataclasses.replace(LAUNCHED, resume=True, take_over=True))
    assert kinds(took.step(obs(now=3.0, mode="POSCTL"))) == ["SetMode(OFFBOARD)"]


def test_an_autopilot_that_comes_back_within_the_window_is_joined_again() -> None:
    m = machine_in(P.FLYING)  # reconnect_window_s 10 s by default
    assert kinds(m.step(obs(now=200.0, autopilot_age_s=3.5, heartbeat_age_s=3.5))) == ["StopStream"]
    assert m.phase == P.WAITING and not m.failsafes
    assert m.step(obs(now=205.0, autopilot_age_s=8.5, heartbeat_age_s=8.5)) == []
    assert kinds(m.step(obs(now=206.0, heartbeat_age_s=0.1, mode="HOLD"))) == ["RequestStreams"]
    assert m.phase == P.CONFIGURE and m.outages == [(200.0, 206.0)]
    m.step(obs(now=206.1, mode="HOLD"))  # the estimate is in: prestream
    assert kinds(m.step(obs(now=208.0, mode="HOLD"))) == ["SetMode(OFFBOARD)"]
    assert kinds(m.step(obs(now=208.1, mode="HOLD", command=C.ACCEPTED))) == ["StartScenario"]


def test_an_autopilot_that_stays_away_is_a_failsafe_after_the_window() -> None:
    m = machine_in(P.FLYING)
    m.step(obs(now=200.0, autopilot_age_s=3.5, heartbeat_age_s=3.5))
    acts = m.step(obs(now=210.5, autopilot_age_s=14.0, heartbeat_age_s=14.0))
    assert kinds(acts) == [
        "Failsafe(autopilot_lost)",
        "StopStream",
        "RecordFinal",
        "SetMode(HOLD, final)",
    ]


def test_a_key_mismatch_is_named_after_five_seconds_not_before() -> None:
    m = machine_in(P.CONNECT)
    wrong = {"autopilot": False, "signing": True, "bad_signatures": 12, "bad_signature_from": 1}
    assert m.step(obs(now=4.5, **wrong)) == []  # frames that fail: not yet said
    m.step(obs(now=5.5, **wrong))
    assert "frames arrive from system 1 but fail their signature (12 refused): wrong key?" in (
        m.message
    )
    # a signed daemon that hears signed frames is not told it has no key
    m = machine_in(P.CONFIGURE)
    m.step(obs(now=7.0, signing=True, signed_in=30, hover_thrust_known=False, estimate_ready=False))
    assert m.phase == P.CONFIGURE
    # nor an unsigned one whose autopilot answered (MPC_THR_HOVER known)
    m = machine_in(P.CONFIGURE)
    m.step(obs(now=7.0, signed_in=30, hover_thrust_known=True, estimate_ready=False))
    assert m.phase == P.CONFIGURE


def test_no_key_is_named() -> None:
    m = machine_in(P.CONFIGURE)
    m.step(obs(now=7.0, signed_in=30, hover_thrust_known=False, estimate_ready=False))
    assert m.phase == P.FAILED
    assert "the autopilot signs its frames (30 signed)" in m.message and "no signing key?" in (
        m.message
    )


def test_a_restarted_autopilot_is_named_as_such_not_as_stale_telemetry() -> None:
    """Back after a restart (its clock began again, the old boot's samples now stale): the
    flight holds with the reason that is true."""
    m = machine_in(P.PRESTREAM)
    said = "its clock went back from 62.0 s to 0.2 s: the autopilot restarted"
    acts = m.step(obs(autopilot_restarted=said, telemetry_stale=True, position_age_s=1.9))
    assert kinds(acts)[0] == "Failsafe(autopilot_restarted)" and m.phase == P.FAILED
    assert m.failsafes[0].detail == said
