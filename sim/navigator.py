"""What the vehicle flies in the modes that are not OFFBOARD, as PX4's navigator and flight tasks
do for a multicopter (written from scratch after navigator/*.cpp):

* Hold (and Position, Manual: no sticks here): hold the position where the mode began, or the
  take-off point after a take-off, or the target of a DO_REPOSITION (MAVSDK's goto_location);
* Takeoff: climb at MPC_TKO_SPEED to the altitude given once by NAV_TAKEOFF (one-shot), else
  MIS_TAKEOFF_ALT above home, which is also the least it climbs to; PX4's texts "Using default
  takeoff altitude: %.2f m", "Using minimum takeoff altitude: %.2f m" and "Already higher than
  takeoff altitude"; then Hold there;
* Land: descend where the mode began with PX4's landing speed profile (:mod:`sim.flight_limits`);
* Return (rtl_direct.cpp): climb to the return altitude (RTL_RETURN_ALT above home, lowered inside
  the RTL_CONE_ANG cone within RTL_MIN_DIST, never below the current altitude), fly home, descend
  to RTL_DESCEND_ALT, wait RTL_LAND_DELAY (-1: for ever), land at home;
* Mission: :mod:`sim.mission_runner`;
* Orbit (DO_ORBIT): circle a centre at a radius and speed, facing the centre.

:meth:`Navigator.update` returns the mode the navigator hands over to (Hold after a take-off,
Return after a mission's RTL item), or None.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass
from enum import Enum

from sim.actuator import Actuator, StateView
from sim.flight_context import FlightContext
from sim.flight_limits import auto_limits, landing_speed, takeoff_limits
from sim.mission import MissionStore
from sim.mission_runner import Leg, MissionRunner
from sim.modes import HOLD_LIKE, MAV_SEVERITY_CRITICAL, MAV_SEVERITY_INFO, Mode
from sim.position_control import NAN, MotionLimits, TrajectorySetpoint
from sim.rotation import Vec3, yaw_from_quat

TAKEOFF_REACHED_TOLERANCE_M = 0.2  # take-off is complete this close to the target altitude
TAKEOFF_TEXT_TOLERANCE_M = 0.1  # PX4 does not complain about a difference smaller than this
FACE_TARGET_MIN_DISTANCE_M = 1.0  # closer than this a "face the way" yaw keeps the heading
ORBIT_MAX_RADIUS_M = 10000.0  # PX4's FlightTaskOrbit limits
ORBIT_MIN_RADIUS_M = 1.0
ORBIT_DEFAULT_SPEED_M_S = 1.0


class ReturnPhase(Enum):
    CLIMB = 1
    MOVE = 2
    DESCEND = 3
    LOITER = 4
    LAND = 5


@dataclass(frozen=True)
class Orbit:
    center_ned_m: Vec3
    radius_m: float  # > 0 clockwise seen from above (MAVLink DO_ORBIT)
    speed_m_s: float
    face_center: bool


@dataclass
class _Return:
    phase: ReturnPhase
    return_down_m: float
    phase_since_s: float


class Navigator:
    """One vehicle's auto modes; drives the :class:`~sim.actuator.Actuator` with trajectories."""

    def __init__(
        self,
        ctx: FlightContext,
        actuator: Actuator,
        mission: MissionStore,
        *,
        name: str = "vehicle 1",
        logger: logging.Logger | None = None,
    ) -> None:
        self.params, self.geo, self.home, self.say = ctx.params, ctx.geo, ctx.home, ctx.say
        self.actuator = actuator
        self.name = name
        self.log = logger or logging.getLogger("sim.navigator")
        self.mission = MissionRunner(mission, ctx)
        self.cruise_m_s: float | None = None  # DO_CHANGE_SPEED / DO_REPOSITION
        self._takeoff_alt_amsl: float | None = None  # one-shot NAV_TAKEOFF param 7
        self._hold: tuple[Vec3, float] | None = None
        self._hold_next: tuple[Vec3, float] | None = None  # after take-off / reposition
        self._return: _Return | None = None
        self._orbit: Orbit | None = None
        self._orbit_angle = 0.0
        self._land_xy: tuple[float, float] = (0.0, 0.0)
        self._last_leg: Leg | None = None
        self._sent: object = None

    # -- requests from commands ----------------------------------------------------------------
    def set_takeoff_altitude(self, alt_amsl_m: float | None) -> None:
        """NAV_TAKEOFF's altitude (AMSL), used by the next take-off only."""
        self._takeoff_alt_amsl = alt_amsl_m

    def reposition(self, target_ned_m: Vec3, yaw_rad: float, speed_m_s: float | None) -> None:
        """DO_REPOSITION: the next Hold flies to ``target_ned_m``."""
        if speed_m_s is not None:
            self.cruise_m_s = speed_m_s
        self._hold_next = (target_ned_m, yaw_rad)

    def orbit(self, orbit: Orbit) -> None:
        self._orbit = orbit

    def invalidate(self) -> None:
        """Something else drove the actuator: send the next trajectory even if unchanged."""
        self._sent = None

    # -- the modes -----------------------------------------------------------------------------
    def enter(self, mode: Mode, now: float, state: StateView) -> None:
        """Set up ``mode``, which is now in force (armed or not)."""
        p, yaw = state.pos_ned_m, yaw_from_quat(state.quat_wxyz)
        if mode in HOLD_LIKE:
            self._hold = self._hold_next or ((p[0], p[1], p[2]), yaw)
            self._hold_next = None
        elif mode is Mode.TAKEOFF:
            self._hold = None  # set when the take-off starts: PX4's navigator runs only armed
        elif mode is Mode.LAND:
            self._land_xy = (p[0], p[1])
        elif mode is Mode.RETURN:
            self._start_return(now, state)
        elif mode is Mode.MISSION:
            self._last_leg = None
            self.mission.start(now, state)
        elif mode is Mode.ORBIT and self._orbit is not None:
            c = self._orbit.center_ned_m
            self._orbit_angle = math.atan2(p[1] - c[1], p[0] - c[0])

    def update(self, mode: Mode, now: float, state: StateView, dt: float) -> Mode | None:
        """Fly ``mode`` for one commander tick (armed); the mode to hand over to, or None."""
        if mode in HOLD_LIKE or mode is Mode.TAKEOFF:
            if self._hold is None and mode is Mode.TAKEOFF:
                p, yaw = state.pos_ned_m, yaw_from_quat(state.quat_wxyz)
                self._hold = ((p[0], p[1], self._takeoff_down(state)), yaw)
            elif self._hold is None:
                self.enter(mode, now, state)
            assert self._hold is not None
            limits = takeoff_limits(self.params) if mode is Mode.TAKEOFF else self._auto()
            self._fly(TrajectorySetpoint(pos_ned_m=self._hold[0], yaw_rad=self._hold[1]), limits)
            if mode is Mode.TAKEOFF and self._takeoff_reached(state):
                self._hold_next = self._hold
                return Mode.HOLD
            return None
        if mode is Mode.LAND:
            self._fly_land(self._land_xy, state)
        elif mode is Mode.RETURN:
            self._fly_return(now, state)
        elif mode is Mode.MISSION:
            return self._fly_mission(now, state)
        elif mode is Mode.ORBIT:
            self._fly_orbit(state, dt)
        return None

    # -- output --------------------------------------------------------------------------------
    def _auto(self, cruise_m_s: float | None = None) -> MotionLimits:
        return auto_limits(self.params, cruise_m_s if cruise_m_s is not None else self.cruise_m_s)

    def _fly(self, sp: TrajectorySetpoint, limits: MotionLimits) -> None:
        key = (sp, limits)
        if key != self._sent:
            self.actuator.command_trajectory(sp, limits)
            self._sent = key

    def _fly_land(self, xy: tuple[float, float], state: StateView) -> None:
        height = self.home.pos_ned_m[2] - state.pos_ned_m[2]
        v = landing_speed(self.params, height)
        self._fly(
            TrajectorySetpoint(pos_ned_m=(xy[0], xy[1], NAN), vel_ned_m_s=(NAN, NAN, v)),
            self._auto(),
        )

    def _face(self, target: Vec3, state: StateView, yaw: float) -> float:
        if not math.isnan(yaw):
            return yaw
        p = state.pos_ned_m
        if math.hypot(target[0] - p[0], target[1] - p[1]) < FACE_TARGET_MIN_DISTANCE_M:
            return NAN
        return math.atan2(target[1] - p[1], target[0] - p[0])

    # -- take-off ------------------------------------------------------------------------------
    def _takeoff_down(self, state: StateView) -> float:
        """The take-off target as world NED down, with PX4's texts (set_takeoff_position)."""
        home_alt = self.home.alt_amsl_m
        min_alt = home_alt + self.params["MIS_TAKEOFF_ALT"]
        wanted, self._takeoff_alt_amsl = self._takeoff_alt_amsl, None  # one-shot
        if wanted is not None:
            alt = wanted
            if alt < min_alt:
                if alt < min_alt - TAKEOFF_TEXT_TOLERANCE_M:
                    self.say(
                        MAV_SEVERITY_CRITICAL,
                        f"Using minimum takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.2f} m",
                    )
                alt = min_alt
        else:
            alt = min_alt
            self.say(
                MAV_SEVERITY_INFO,
                f"Using default takeoff altitude: {self.params['MIS_TAKEOFF_ALT']:.2f} m",
            )
        current_alt = self.geo.alt_amsl_m - state.pos_ned_m[2]
        if alt < current_alt:
            alt = current_alt
            self.say(MAV_SEVERITY_CRITICAL, "Already higher than takeoff altitude")
        return self.geo.alt_amsl_m - alt

    def _takeoff_reached(self, state: StateView) -> bool:
        assert self._hold is not None
        return abs(state.pos_ned_m[2] - self._hold[0][2]) < TAKEOFF_REACHED_TOLERANCE_M

    # -- return --------------------------------------------------------------------------------
    def return_altitude_down(self, state: StateView) -> float:
        """RtlDirect's return altitude (as world NED down): RTL_RETURN_ALT above home, inside
        RTL_MIN_DIST lowered to the RTL_CONE_ANG cone, at least twice the distance within
        NAV_ACC_RAD, and never below the current altitude."""
        prm = self.params
        h, p = self.home.pos_ned_m, state.pos_ned_m
        dist = math.hypot(h[0] - p[0], h[1] - p[1])
        acc_rad = prm["NAV_ACC_RAD"]
        height = prm["RTL_RETURN_ALT"]
        if dist <= acc_rad:
            height = 2.0 * dist
        else:
            cone = prm["RTL_CONE_ANG"]
            if cone > 0 and dist <= prm["RTL_MIN_DIST"]:
                half = math.radians(max(1.0, min(89.0, cone)))
                height = min(dist / math.tan(half), height)
            height = max(height, 2.0 * acc_rad)
        return min(h[2] - height, p[2])

    def _start_return(self, now: float, state: StateView) -> None:
        down = self.return_altitude_down(state)
        phase = ReturnPhase.LAND if state.landed else ReturnPhase.CLIMB
        self._return = _Return(phase, down, now)
        above = self.home.pos_ned_m[2] - down
        alt = self.geo.alt_amsl_m - down
        self.say(
            MAV_SEVERITY_INFO,
            f"RTL: start return at {math.ceil(alt)} m ({math.ceil(above)} m above destination)",
        )

    def _fly_return(self, now: float, state: StateView) -> None:
        r = self._return
        if r is None:
            self._start_return(now, state)
            r = self._return
        assert r is not None
        h, p = self.home.pos_ned_m, state.pos_ned_m
        alt_rad, acc_rad = self.params["NAV_MC_ALT_RAD"], self.params["NAV_ACC_RAD"]
        if r.phase is ReturnPhase.CLIMB:
            self._fly(TrajectorySetpoint(pos_ned_m=(p[0], p[1], r.return_down_m)), self._auto())
            if abs(p[2] - r.return_down_m) <= alt_rad:
                self._next_phase(r, ReturnPhase.MOVE, now)
                self._last_leg = Leg("goto", (p[0], p[1], r.return_down_m))
        elif r.phase is ReturnPhase.MOVE:
            target = (h[0], h[1], r.return_down_m)
            yaw = self._face(target, state, NAN)
            self._fly(TrajectorySetpoint(pos_ned_m=target, yaw_rad=yaw), self._auto())
            if math.hypot(h[0] - p[0], h[1] - p[1]) <= acc_rad:
                # down to RTL_DESCEND_ALT above home, never up to it
                r.return_down_m = max(r.return_down_m, h[2] - self.params["RTL_DESCEND_ALT"])
                self._next_phase(r, ReturnPhase.DESCEND, now)
        elif r.phase is ReturnPhase.DESCEND:
            self._fly(TrajectorySetpoint(pos_ned_m=(h[0], h[1], r.return_down_m)), self._auto())
            if abs(p[2] - r.return_down_m) <= alt_rad:
                self._next_phase(r, ReturnPhase.LOITER, now)
        elif r.phase is ReturnPhase.LOITER:
            delay = self.params["RTL_LAND_DELAY"]
            if delay >= 0.0 and now - r.phase_since_s >= delay:
                self.say(MAV_SEVERITY_INFO, "RTL: land at destination")
                self._next_phase(r, ReturnPhase.LAND, now)
        else:
            self._fly_land((h[0], h[1]), state)

    def _next_phase(self, r: _Return, phase: ReturnPhase, now: float) -> None:
        self.log.info("%s: return %s -> %s", self.name, r.phase.name, phase.name)
        r.phase = phase
        r.phase_since_s = now

    @property
    def return_phase(self) -> ReturnPhase | None:
        return None if self._return is None else self._return.phase

    @property
    def leg_kind(self) -> str | None:
        """The kind of the mission leg being flown (``goto``, ``takeoff``, ``land``)."""
        return None if self._last_leg is None else self._last_leg.kind

    def leave_return(self) -> None:
        self._return = None

    # -- mission and orbit -----------------------------------------------------------------------
    def _fly_mission(self, now: float, state: StateView) -> Mode | None:
        leg = self.mission.update(now, state)
        if leg == "return":
            return Mode.RETURN
        if leg is None or isinstance(leg, str):
            leg = self._last_leg
            if leg is None:
                p = state.pos_ned_m
                leg = Leg("goto", (p[0], p[1], p[2]))
        self._last_leg = leg
        if leg.kind == "land":
            self._fly_land((leg.target_ned_m[0], leg.target_ned_m[1]), state)
        elif leg.kind == "takeoff":
            self._fly(
                TrajectorySetpoint(pos_ned_m=leg.target_ned_m, yaw_rad=leg.yaw_rad),
                takeoff_limits(self.params),
            )
        else:
            cruise = leg.cruise_m_s if leg.cruise_m_s is not None else self.mission.cruise_m_s
            yaw = self._face(leg.target_ned_m, state, leg.yaw_rad)
            self._fly(
                TrajectorySetpoint(pos_ned_m=leg.target_ned_m, yaw_rad=yaw), self._auto(cruise)
            )
        return None

    def _fly_orbit(self, state: StateView, dt: float) -> None:
        o = self._orbit
        if o is None:
            return
        omega = o.speed_m_s / o.radius_m  # rad/s, clockwise positive (north -> east)
        self._orbit_angle += omega * dt
        a = self._orbit_angle
        c = o.center_ned_m
        r = abs(o.radius_m)
        target = (c[0] + r * math.cos(a), c[1] + r * math.sin(a), c[2])
        sign = 1.0 if o.radius_m > 0 else -1.0
        vel = (-o.speed_m_s * math.sin(a) * sign, o.speed_m_s * math.cos(a) * sign, 0.0)
        centripetal = o.speed_m_s**2 / r  # towards the centre, fed forward
        acc = (-centripetal * math.cos(a), -centripetal * math.sin(a), NAN)
        yaw = math.atan2(c[1] - target[1], c[0] - target[0]) if o.face_center else NAN
        sp = TrajectorySetpoint(pos_ned_m=target, vel_ned_m_s=vel, accel_ned_m_s2=acc, yaw_rad=yaw)
        limits = auto_limits(self.params, max(abs(o.speed_m_s) * 1.5, 1.0))
        self._fly(sp, dataclasses.replace(limits, smooth=False))  # the circle is smooth already
