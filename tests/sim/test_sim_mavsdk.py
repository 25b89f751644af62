"""The simulator flown by a client no one here wrote: MAVSDK 4.x (the C++ library behind ctypes).

The flight of the issue's acceptance test: discover, health_all_ok, arm, attitude-rate setpoints at
the reported hover thrust, offboard start, climb and hover (altitude within 0.2 m for 5 s), offboard
stop (HOLD), land, auto-disarm. Runs at 5x: MAVSDK's own timers (its 20 Hz setpoint stream, 3 s
heartbeat and offboard checks, 0.5 s command retries) stay on wall time, and at 5x its stream is
still 4 setpoints per simulated second, well inside COM_OF_LOSS_T.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

mavsdk = pytest.importorskip("mavsdk")
from conftest import MavClient  # noqa: E402 - after the importorskip
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402 - after the importorskip
from mavsdk.plugins.action import Action  # noqa: E402 - after the importorskip
from mavsdk.plugins.offboard import AttitudeRate, Offboard, OffboardError  # noqa: E402 - after the importorskip
from mavsdk.plugins.param import Param  # noqa: E402 - after the importorskip
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402 - after the importorskip

from sim.airframe import Airframe  # noqa: E402 - after the importorskip

pytestmark = pytest.mark.sitl

SPEED = 5.0


def _quiet(level: Any, message: str, file: Any, line: int) -> bool:
    return True  # silence the library's own printing


@pytest.fixture
def drone(sim_process: Callable[..., Any]) -> Iterator[tuple[Any, Any]]:
    sim = sim_process(vehicles=1, speed=SPEED)
    mavsdk.log_subscribe(_quiet)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(f"udpin://127.0.0.1:{sim.onboard_port()}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK did not discover the simulator\n" + sim.log_text()
        yield sim, system
    finally:
        m.destroy()


def _until(pred: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def test_mavsdk_flies_offboard_rates_hover_hold_land_disarm(drone: tuple[Any, Any]) -> None:
    sim, system = drone
    tel, act, off, par = Telemetry(system), Action(system), Offboard(system), Param(system)

    _until(tel.health_all_ok, 15.0, "health_all_ok")
    hover = par.get_param_float("MPC_THR_HOVER")
    assert hover == pytest.approx(Airframe().hover_thrust_norm, abs=1e-5)
    assert tel.flight_mode() == FlightMode.HOLD

    act.arm()
    _until(tel.armed, 5.0, "armed")

    off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
    off.start()
    _until(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0, "OFFBOARD")

    # climb above 2 m, then hover at the reported hover thrust
    off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, min(1.0, hover + 0.12)))
    _until(lambda: tel.position_velocity_ned().position.down_m < -2.0, 10.0, "climb to 2 m")
    off.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, hover))
    _until(
        lambda: tel.in_air() and abs(tel.position_velocity_ned().velocity.down_m_s) < 0.02,
        15.0,
        "vertical speed to settle",
    )

    # 5 s of vehicle time, read from the simulator's ground-station link (ATTITUDE time_boot_ms)
    clock = MavClient(sim.gcs_port())
    try:
        t0 = clock.wait("ATTITUDE", 5.0).time_boot_ms
        start = tel.position_velocity_ned().position.down_m
        worst = 0.0
        while clock.last_time_boot_ms - t0 < 5000:
            worst = max(worst, abs(tel.position_velocity_ned().position.down_m - start))
            assert tel.flight_mode() == FlightMode.OFFBOARD
            clock.recv(0.01)
    finally:
        clock.close()
    assert worst < 0.2, f"altitude moved {worst:.3f} m at hover thrust"

    off.stop()
    _until(lambda: tel.flight_mode() == FlightMode.HOLD, 5.0, "HOLD after offboard.stop()")

    act.land()
    _until(lambda: tel.landed_state() == LandedState.ON_GROUND, 20.0, "landed")
    _until(lambda: not tel.armed(), 10.0, "auto-disarm after landing")
    assert sim.proc.poll() is None


def test_mavsdk_offboard_start_refused_without_setpoints(drone: tuple[Any, Any]) -> None:
    _, system = drone
    tel, act, off = Telemetry(system), Action(system), Offboard(system)
    _until(tel.health_all_ok, 15.0, "health_all_ok")
    act.arm()
    _until(tel.armed, 5.0, "armed")
    # MAVSDK refuses locally without a setpoint; the simulator must also refuse the mode itself
    with pytest.raises(OffboardError):
        off.start()
    assert tel.flight_mode() == FlightMode.HOLD
    act.disarm()
    _until(lambda: not tel.armed(), 5.0, "disarmed")


def test_mavsdk_takeoff_return_and_params(drone: tuple[Any, Any]) -> None:
    """Action's takeoff (MIS_TAKEOFF_ALT, then HOLD) and return (at home: lands where it is)."""
    _, system = drone
    tel, act, par = Telemetry(system), Action(system), Param(system)
    _until(tel.health_all_ok, 15.0, "health_all_ok")
    assert act.get_takeoff_altitude() == pytest.approx(2.5)
    par.set_param_float("COM_OF_LOSS_T", 0.8)
    assert par.get_param_float("COM_OF_LOSS_T") == pytest.approx(0.8)
    assert par.get_param_int("MAV_SYS_ID") == 1
    act.arm()
    act.takeoff()
    _until(lambda: tel.position_velocity_ned().position.down_m < -2.3, 20.0, "take-off altitude")
    _until(lambda: tel.flight_mode() == FlightMode.HOLD, 10.0, "HOLD after take-off")
    assert tel.in_air()
    act.return_to_launch()
    _until(lambda: tel.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 5.0, "RETURN")
    _until(lambda: not tel.armed(), 30.0, "landed and disarmed")
    assert tel.landed_state() == LandedState.ON_GROUND


def test_mavsdk_finds_each_vehicle_on_its_shifted_port(sim_process: Callable[..., Any]) -> None:
    """PX4 multi-vehicle SITL: instance i is system i+1 on port 14540 + i."""
    sim = sim_process(vehicles=2, speed=SPEED)
    mavsdk.log_subscribe(_quiet)
    instances = []
    try:
        for i in range(2):
            m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
            instances.append(m)
            m.add_any_connection(f"udpin://127.0.0.1:{sim.onboard_port(i)}")
            system = m.first_autopilot(20.0)
            assert system is not None, f"vehicle {i + 1} not discovered\n" + sim.log_text()
            tel, par = Telemetry(system), Param(system)
            _until(tel.health_all_ok, 15.0, f"health_all_ok of vehicle {i + 1}")
            assert par.get_param_int("MAV_SYS_ID") == i + 1
    finally:
        for m in instances:
            m.destroy()
