"""Flights a MAVSDK user would fly, against the simulator: offboard by position, velocity and both
at once; a four-waypoint mission with every item reported reached; goto_location, orbit and
Return home; land, disarm, arm again and take off again. MAVSDK 4.x (the C++ library behind
ctypes) drives; a pymavlink client on the ground-station link watches what MAVSDK does not show
(STATUSTEXTs, MISSION_ITEM_REACHED, the raw heartbeat). Every MAVSDK call that waits for the
vehicle is timed: none may take a second (no client time-out anywhere).

The issue's figures: set_position_ned to a point 5 m away is reached within 0.2 m;
set_velocity_ned holds 1 m/s within 0.1 m/s.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import pytest

mavsdk = pytest.importorskip("mavsdk")
from conftest import MavClient, SimProcess  # noqa: E402
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action, OrbitYawBehavior  # noqa: E402
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan  # noqa: E402
from mavsdk.plugins.offboard import (  # noqa: E402
    Attitude,
    Offboard,
    PositionGlobalYaw,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.plugins.param import Param  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState, Telemetry  # noqa: E402

pytestmark = pytest.mark.sitl

NAN = math.nan
M_PER_DEG_LAT = 111194.93  # 6371 km Earth radius, as the simulator's projection
MAX_CALL_S = 1.0  # the issue: every MAVSDK call answers within 1 s
ORBIT_CUSTOM_MODE = (3 << 16) | (1 << 24)  # POSCTL, sub mode ORBIT


def _quiet(level: Any, message: str, file: Any, line: int) -> bool:
    return True


@dataclass
class Watch:
    """The ground-station link, read without blocking between MAVSDK's own waits."""

    client: MavClient
    texts: list[str] = field(default_factory=list)
    reached: list[int] = field(default_factory=list)
    heartbeat: Any = None

    def pump(self) -> None:
        while True:
            m = self.client.conn.recv_match(blocking=False)
            if m is None:
                return
            kind = m.get_type()
            if kind == "STATUSTEXT":
                self.texts.append(m.text)
            elif kind == "MISSION_ITEM_REACHED":
                self.reached.append(m.seq)
            elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
                self.heartbeat = m


@dataclass
class Drone:
    sim: SimProcess
    system: Any
    watch: Watch
    calls: list[tuple[str, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        s = self.system
        self.tel, self.act, self.off = Telemetry(s), Action(s), Offboard(s)
        self.mis, self.par = Mission(s), Param(s)

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        t0 = time.monotonic()
        try:
            return fn(*args)
        finally:
            self.calls.append((fn.__name__, time.monotonic() - t0))

    def until(self, pred: Callable[[], bool], timeout_s: float, what: str) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.watch.pump()
            if pred():
                return
            time.sleep(0.02)  # polling the condition until its deadline
        raise AssertionError(f"timed out waiting for {what}\n" + self.sim.log_text()[-2000:])

    def ned(self) -> tuple[float, float, float]:
        p = self.tel.position_velocity_ned().position
        return p.north_m, p.east_m, p.down_m

    def vel(self) -> tuple[float, float, float]:
        v = self.tel.position_velocity_ned().velocity
        return v.north_m_s, v.east_m_s, v.down_m_s

    def near(self, target: tuple[float, float, float], tol: float) -> bool:
        return math.dist(self.ned(), target) < tol

    def slowest_call(self) -> tuple[str, float]:
        return max(self.calls, key=lambda c: c[1])


def _drone(sim_process: Callable[..., SimProcess], speed: float) -> Iterator[Drone]:
    sim = sim_process(vehicles=1, speed=speed)
    mavsdk.log_subscribe(_quiet)
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(f"udpin://127.0.0.1:{sim.onboard_port()}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK did not discover the simulator\n" + sim.log_text()
        d = Drone(sim, system, Watch(sim.client(sim.gcs_port())))
        d.until(d.tel.health_all_ok, 15.0, "health_all_ok")
        yield d
        name, took = d.slowest_call()
        print(f"slowest MAVSDK call: {name} {took * 1000:.1f} ms of {len(d.calls)}")
        assert took < MAX_CALL_S, f"MAVSDK {name} took {took:.2f} s"
    finally:
        m.destroy()


@pytest.fixture
def drone5(sim_process: Callable[..., SimProcess]) -> Iterator[Drone]:
    """At 5x: MAVSDK's wall-clock setpoint stream (20 Hz) is still 4 Hz of vehicle time."""
    yield from _drone(sim_process, 5.0)


@pytest.fixture
def drone10(sim_process: Callable[..., SimProcess]) -> Iterator[Drone]:
    yield from _drone(sim_process, 10.0)


def _stays(d: Drone, pred: Callable[[], bool], wall_s: float, what: str) -> None:
    end = time.monotonic() + wall_s
    while time.monotonic() < end:
        assert pred(), what
        time.sleep(0.02)  # sampling the state for a while


def test_offboard_position_velocity_and_both(drone5: Drone) -> None:
    d = drone5
    d.call(d.act.arm)
    d.off.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0))
    d.call(d.off.start)
    d.until(lambda: d.tel.flight_mode() == FlightMode.OFFBOARD, 3.0, "OFFBOARD")
    d.until(lambda: d.near((0.0, 0.0, -3.0), 0.2), 10.0, "climb to 3 m")

    # a point 5 m away: reached within 0.2 m and held there
    d.off.set_position_ned(PositionNedYaw(5.0, 0.0, -3.0, 0.0))
    d.until(lambda: d.near((5.0, 0.0, -3.0), 0.2), 10.0, "5 m north within 0.2 m")
    d.until(lambda: d.near((5.0, 0.0, -3.0), 0.05), 10.0, "settled on the point")
    _stays(d, lambda: d.near((5.0, 0.0, -3.0), 0.2), 1.0, "left the point")

    # 1 m/s north: held within 0.1 m/s once it got there
    d.off.set_velocity_ned(VelocityNedYaw(1.0, 0.0, 0.0, 0.0))
    d.until(lambda: math.dist(d.vel(), (1.0, 0.0, 0.0)) < 0.1, 5.0, "1 m/s north")
    _stays(d, lambda: math.dist(d.vel(), (1.0, 0.0, 0.0)) < 0.1, 1.5, "speed left 1 +- 0.1 m/s")

    # position and velocity at once, facing east; then 1 m/s forward in the body frame is east
    target = (12.0, 4.0, -4.0)
    d.off.set_position_velocity_ned(
        PositionNedYaw(*target, 90.0), VelocityNedYaw(0.0, 0.0, 0.0, 90.0)
    )
    d.until(lambda: d.near(target, 0.2), 15.0, "position + velocity setpoint")
    d.until(lambda: abs(d.tel.attitude_euler().yaw_deg - 90.0) < 2.0, 5.0, "facing east")
    d.off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0))
    d.until(lambda: math.dist(d.vel(), (0.0, 1.0, 0.0)) < 0.1, 5.0, "body forward = east")

    # a global position (SET_POSITION_TARGET_GLOBAL_INT, altitude above home)
    home = d.tel.home()
    lat = home.latitude_deg - 3.0 / M_PER_DEG_LAT
    lon = home.longitude_deg + 2.0 / (M_PER_DEG_LAT * math.cos(math.radians(home.latitude_deg)))
    rel = PositionGlobalYaw.AltitudeType.REL_HOME
    d.off.set_position_global(PositionGlobalYaw(lat, lon, 6.0, 0.0, rel))
    d.until(lambda: d.near((-3.0, 2.0, -6.0), 0.2), 15.0, "global position setpoint")

    # an attitude (SET_ATTITUDE_TARGET with a quaternion) at the hover thrust: level, facing -45
    hover = d.call(d.par.get_param_float, "MPC_THR_HOVER")
    d.off.set_attitude(Attitude(0.0, 0.0, -45.0, hover))
    d.until(lambda: abs(d.tel.attitude_euler().yaw_deg + 45.0) < 2.0, 5.0, "attitude yaw -45")
    assert (
        abs(d.tel.attitude_euler().roll_deg) < 2.0 and abs(d.tel.attitude_euler().pitch_deg) < 2.0
    )

    d.call(d.off.stop)
    d.until(lambda: d.tel.flight_mode() == FlightMode.HOLD, 3.0, "HOLD after offboard.stop()")
    assert d.watch.heartbeat is not None and d.watch.heartbeat.base_mode == 157  # armed auto


def _square(d: Drone, side_m: float, alt_m: float) -> list[MissionItem]:
    home = d.tel.position()
    lat0, lon0 = home.latitude_deg, home.longitude_deg
    dlat = side_m / M_PER_DEG_LAT
    dlon = side_m / (M_PER_DEG_LAT * math.cos(math.radians(lat0)))
    corners = [(dlat, 0.0), (dlat, dlon), (0.0, dlon), (0.0, 0.0)]
    return [
        MissionItem(
            lat0 + a,
            lon0 + b,
            alt_m,
            5.0,
            True,
            NAN,
            NAN,
            MissionItem.CameraAction.NONE,
            NAN,
            NAN,
            NAN,
            NAN,
            NAN,
            MissionItem.VehicleAction.NONE,
        )  # fmt: skip
        for a, b in corners
    ]


def test_mission_of_four_waypoints_reports_each_reached(drone10: Drone) -> None:
    d = drone10
    items = _square(d, 20.0, 10.0)
    d.call(d.mis.upload_mission, MissionPlan(items))
    back = d.call(d.mis.download_mission).mission_items
    got = [x for i in back for x in (i.latitude_deg, i.longitude_deg, i.relative_altitude_m)]
    sent = [x for i in items for x in (i.latitude_deg, i.longitude_deg, i.relative_altitude_m)]
    assert got == pytest.approx(sent, abs=1e-7)
    d.call(d.act.arm)
    d.call(d.mis.start_mission)
    d.until(lambda: d.tel.flight_mode() == FlightMode.MISSION, 3.0, "MISSION")
    seen: list[int] = []

    def progress() -> bool:
        p = d.mis.mission_progress()
        if not seen or seen[-1] != p.current:
            seen.append(p.current)
        return bool(d.mis.is_mission_finished())

    d.until(progress, 60.0, "mission finished")
    assert seen[-1] == 4 and [s for s in (1, 2, 3, 4) if s in seen] == [1, 2, 3, 4], seen
    # MAVSDK sends a DO_CHANGE_SPEED with each waypoint: 8 items, every one reported reached
    d.until(lambda: sorted(set(d.watch.reached)) == list(range(8)), 3.0, "all items reached")
    # reached within NAV_ACC_RAD; then it holds at the last corner, over home at 10 m
    d.until(lambda: d.near((0.0, 0.0, -10.0), 0.5), 10.0, "holding at the last waypoint")
    assert "Mission finished, loitering\t" in d.watch.texts
    d.call(d.act.land)
    d.until(lambda: not d.tel.armed(), 30.0, "landed and disarmed")


def test_goto_location_orbit_and_return_home(drone10: Drone) -> None:
    d = drone10
    d.call(d.par.set_param_float, "RTL_RETURN_ALT", 8.0)
    d.call(d.act.arm)
    d.call(d.act.takeoff)
    d.until(lambda: d.tel.flight_mode() == FlightMode.TAKEOFF, 3.0, "Takeoff")
    d.until(lambda: d.tel.flight_mode() == FlightMode.HOLD, 20.0, "Hold after the take-off")
    assert "Using default takeoff altitude: 2.50 m\t" in d.watch.texts
    home = d.tel.home()
    north, east = 15.0, 10.0
    lat = home.latitude_deg + north / M_PER_DEG_LAT
    lon = home.longitude_deg + east / (M_PER_DEG_LAT * math.cos(math.radians(home.latitude_deg)))
    d.call(d.act.goto_location, lat, lon, home.absolute_altitude_m + 5.0, 0.0)
    d.until(lambda: d.near((north, east, -5.0), 0.5), 20.0, "goto_location")
    assert d.tel.flight_mode() == FlightMode.HOLD

    d.call(
        d.act.do_orbit, 4.0, 2.0, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, lat, lon,
        home.absolute_altitude_m + 5.0,
    )  # fmt: skip
    d.until(lambda: d.watch.heartbeat.custom_mode == ORBIT_CUSTOM_MODE, 3.0, "Orbit mode")
    d.until(lambda: abs(math.dist(d.ned()[:2], (north, east)) - 4.0) < 0.3, 20.0, "on the circle")
    speeds = []
    for _ in range(20):
        d.watch.pump()
        assert abs(math.dist(d.ned()[:2], (north, east)) - 4.0) < 0.5
        # at the altitude asked (AMSL, as MAVSDK sends it in a relative frame and PX4 reads it)
        assert abs(-d.ned()[2] - 5.0) < 0.5, d.ned()
        speeds.append(math.hypot(*d.vel()[:2]))
        time.sleep(0.05)  # sampling the orbit
    assert sum(speeds) / len(speeds) == pytest.approx(2.0, abs=0.3)

    d.call(d.act.return_to_launch)
    d.until(lambda: d.tel.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 3.0, "RETURN")
    d.until(lambda: -d.ned()[2] > 7.5, 20.0, "climb to RTL_RETURN_ALT (8 m)")
    d.until(lambda: math.dist(d.ned()[:2], (0.0, 0.0)) < 1.0, 30.0, "back over home")
    d.until(lambda: not d.tel.armed(), 40.0, "landed at home and disarmed")
    assert math.dist(d.ned()[:2], (0.0, 0.0)) < 0.5  # at home, not where Return began
    assert any(t.startswith("RTL: start return at") for t in d.watch.texts)


def test_land_disarm_arm_again_and_take_off_again(drone10: Drone) -> None:
    d = drone10
    c = d.watch.client
    home_alt = d.tel.home().absolute_altitude_m
    # a take-off altitude given once (6 m above home, NAV_TAKEOFF param 7 AMSL) ...
    d.call(d.act.arm)
    assert c.command_ack(22, *([NAN] * 6), home_alt + 6.0).result == 0
    d.until(lambda: d.tel.flight_mode() == FlightMode.HOLD and -d.ned()[2] > 5.5, 20.0, "6 m")
    d.call(d.act.land)
    d.until(lambda: d.tel.landed_state() == LandedState.ON_GROUND, 30.0, "landed")
    d.until(lambda: not d.tel.armed(), 10.0, "auto-disarm")
    d.until(lambda: d.tel.flight_mode() == FlightMode.HOLD, 3.0, "Hold again after disarming")
    # ... and a landed vehicle arms again at once; the next take-off uses the default
    d.call(d.act.arm)
    d.call(d.act.takeoff)
    d.until(lambda: d.tel.flight_mode() == FlightMode.TAKEOFF, 3.0, "Takeoff again")
    d.until(lambda: d.tel.flight_mode() == FlightMode.HOLD, 20.0, "Hold after the take-off")
    assert -d.ned()[2] == pytest.approx(2.5, abs=0.3)
    assert d.watch.texts.count("Using default takeoff altitude: 2.50 m\t") == 1
    d.call(d.act.land)
    d.until(lambda: not d.tel.armed(), 30.0, "landed and disarmed")
