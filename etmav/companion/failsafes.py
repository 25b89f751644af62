"""The failsafe rules: ``(phase, observation) -> the first rule it breaks``, checked before the
phase's own transition on every step of the flight state machine.

- ``autopilot_lost``: no valid frame of the autopilot (any message counts: a lossy link that
  still carries telemetry is alive) for ``session.heartbeat_timeout_s``, or none at all while
  the telemetry is stale; the flight state machine waits ``session.reconnect_window_s`` for it
  before this is a failsafe;
- ``mode_changed``: someone else (a pilot, a ground station, PX4's own failsafe) took the vehicle
  out of OFFBOARD: let go, command nothing;
- ``telemetry_stale``: the newest position or attitude sample is older than
  ``telemetry.stale_after_s``;
- ``bad_setpoint``: three setpoints in a row were rejected (non-finite or out of limits);
- ``disarmed`` / ``landed``: the vehicle disarmed or landed while the controller flew it;
- ``tilt``: the measured tilt beyond ``limits.max_tilt_deg`` + ``failsafes.tilt_margin_deg``;
- ``divergence``: the position farther than ``failsafes.divergence_m`` from the plan for longer
  than ``failsafes.divergence_s``;
- ``latency``: the link's one-way delay estimate beyond ``failsafes.max_latency_s``;
- ``envelope``: holding station against the estimated disturbance needs more tilt or thrust
  than the limits allow, for ``failsafes.envelope_s``: the air asks for more than the vehicle
  has (the detail names the limit);
- ``floor``: lower than ``failsafes.floor_m`` above the take-off point (armed once the vehicle
  has been above it: the take-off leaves the ground through it);
- ``vertical_speed``: descending faster than ``failsafes.max_descent_m_s`` or climbing faster
  than ``failsafes.max_ascent_m_s``;
- ``oscillation``: the swings of one axis' velocity grow (:class:`OscillationMonitor`): plans
  that oscillate with the vehicle close to them would otherwise fly it into the ground.

``mode_changed`` and ``disarmed`` read the heartbeat, and one heartbeat is one datagram (a stray
or spoofed one on an unsigned link): they fire on the second heartbeat in a row that says so;
at the first, :attr:`FailsafeMemory.doubted_at` is set and the flight state machine asks the
autopilot for a heartbeat now (PX4 answers MAV_CMD_REQUEST_MESSAGE for it within a round
trip; its 1 Hz one confirms or clears it otherwise). The other rules go on meanwhile.

The quality rules (``tilt`` on): they command ``failsafes.action`` (HOLD or LAND); the
link's and the autopilot's command HOLD, or nothing where the autopilot already took over.
Pure: values in, a verdict out.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from etmav.companion.observation import Observation, Phase
from etmav.core.daemon_config import DaemonConfig

#: Rejected setpoints in a row that end the flight.
REJECTED_IN_A_ROW_LIMIT = 3


@dataclass(frozen=True)
class FailsafeRule:
    """A failsafe's verdict: which, why, and the mode to command (None: command nothing)."""

    kind: str
    detail: str
    mode: str | None


@dataclass
class FailsafeMemory:
    """What the rules remember between steps."""

    last_mode: str | None = None
    leaving: bool = False  # the daemon itself commanded the vehicle out of OFFBOARD
    engaged_at: float = math.inf  # local time OFFBOARD was accepted
    diverging_since: float | None = None
    #: the heartbeat count at the first heartbeat that broke a heartbeat rule (None: none did)
    doubted_at: int | None = None
    #: ... and the position samples taken then: a change is believed once one more is taken
    doubted_positions: int = 0
    #: the longest the autopilot was quiet (no frame at all) since the newest telemetry sample
    #: (s), and that sample's age at the last step (a younger one: a new sample came)
    quiet_s: float = 0.0
    telemetry_age_s: float = math.inf
    #: the position samples taken when the autopilot first said "on the ground" in the air
    ground_doubted_at: int | None = None
    #: the take-off point's down coordinate (the ground the vehicle stood on; 0, the local
    #: frame's origin, for a vehicle first seen in the air) and whether the floor is armed
    ground_down_m: float | None = None
    floor_armed: bool = False
    #: the lowest height above the take-off point in the launch and the scenario (m)
    min_height_m: float = math.inf
    outside_envelope_since: float | None = None
    #: the swings of the phase being flown (each phase's own: a take-off's climb, its move to
    #: the launch's start and the launch are planned swings, not an oscillation's)
    oscillation: OscillationMonitor | None = None
    oscillation_phase: Phase | None = None


@dataclass
class OscillationMonitor:
    """Growing swings of each axis' velocity: a swing is the largest |v| between two sign
    changes (with a dead band, so noise about zero makes none); ``growth`` each over the one
    before, ``count`` in a row, each at least half of ``min_m_s`` and the last faster than
    it, is an oscillation that grows. (Without the floor on every swing, a hover's few cm/s
    of wobble followed by one planned move, a launch into a moving state, read as growing:
    seen in a 6 m/s wind, 0.06, 0.09, 0.15 then 1 m/s.)"""

    growth: float
    min_m_s: float
    count: int = 4
    dead_band_m_s: float = 0.05
    _sign: list[int] = dataclasses.field(default_factory=lambda: [0, 0, 0])
    _peak: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    _swings: list[list[float]] = dataclasses.field(default_factory=lambda: [[], [], []])

    def update(self, vel: tuple[float, float, float]) -> str:
        """A velocity sample; the growing swings said in words ('' if none)."""
        for i, v in enumerate(vel):
            sign = 1 if v > self.dead_band_m_s else -1 if v < -self.dead_band_m_s else 0
            if sign and sign != self._sign[i]:
                if self._sign[i]:
                    swings = self._swings[i]
                    swings.append(self._peak[i])
                    del swings[: -self.count]
                self._sign[i], self._peak[i] = sign, 0.0
            self._peak[i] = max(self._peak[i], abs(v))
            swings = [*self._swings[i], self._peak[i]]
            last = swings[-self.count :]
            if (
                len(last) == self.count
                and last[-1] > self.min_m_s
                and min(last) >= 0.5 * self.min_m_s
                and all(b > self.growth * a for a, b in zip(last, last[1:], strict=False))
            ):
                said = ", ".join(f"{x:.2f}" for x in last)
                return f"the {'ned'[i]} velocity's swings grow: {said} m/s"
        return ""


def failsafe(
    phase: Phase, obs: Observation, cfg: DaemonConfig, mem: FailsafeMemory
) -> FailsafeRule | None:
    """The first failsafe rule that ``obs`` breaks in ``phase``, None if none does."""
    if phase in (Phase.FAILED, Phase.DONE, Phase.CONNECT, Phase.ENDING, Phase.WAITING):
        return None
    if obs.on_ground and obs.speed_m_s != math.inf and not phase.controlled:
        mem.ground_down_m = obs.down_m  # the take-off point, before the controller flies
    said = _heartbeat_rule(phase, obs, mem)
    if said is None:
        mem.doubted_at = None
    else:
        if mem.doubted_at is None:
            mem.doubted_at, mem.doubted_positions = obs.heartbeats, obs.positions
        # a second heartbeat, and a position sample on the autopilot's clock since the first:
        # the first heartbeats of an autopilot that restarted in flight say HOLD and disarmed
        # before enough of its samples have come to show its clock began again (measured: the
        # restart told as `mode_changed` in 2 of 3 runs of tests/test_restart_signed.py)
        if obs.heartbeats > mem.doubted_at and obs.positions > mem.doubted_positions:
            return said
    rule = _link_rules(phase, obs, cfg, mem)
    if rule is None and phase.controlled:
        rule = _quality_rules(phase, obs, cfg, mem)
    return rule


def _heartbeat_rule(phase: Phase, obs: Observation, mem: FailsafeMemory) -> FailsafeRule | None:
    """The heartbeat rule the newest heartbeat breaks (confirmed or not), None if none."""
    # any heartbeat heard after OFFBOARD was accepted must show it (PX4 switches before it
    # acknowledges): a change within the first second is caught too
    heard_since_engaged = obs.now - obs.heartbeat_age_s > mem.engaged_at
    away = obs.mode is not None and obs.mode != "OFFBOARD"
    if (
        phase.streaming
        and not mem.leaving
        and away
        and (mem.last_mode == "OFFBOARD" or (phase.controlled and heard_since_engaged))
    ):
        detail = f"mode changed to {obs.mode} by someone else: control relinquished"
        return FailsafeRule("mode_changed", detail, None)
    # (a heartbeat from before arming says disarmed)
    if phase.controlled and heard_since_engaged and not obs.armed:
        return FailsafeRule("disarmed", "the vehicle disarmed while the controller flew it", None)
    return None


def _link_rules(
    phase: Phase, obs: Observation, cfg: DaemonConfig, mem: FailsafeMemory
) -> FailsafeRule | None:
    # the telemetry stale, and nothing else heard well after its older half (position or
    # attitude, whichever went stale first: a burst's attitude comes before its position): the
    # autopilot is silent (an attitude not yet or no longer in while positions come is no
    # silence: a lossy link, or the first position in before its attitude)
    # ... or was silent so since then, and what it sends now is not the telemetry (a restarted
    # autopilot's heartbeats before its streams: measured, 0.4 s after it was killed)
    if obs.telemetry_age_s < mem.telemetry_age_s:
        mem.quiet_s = 0.0  # a new sample: the silence, if any, is over
    mem.telemetry_age_s = obs.telemetry_age_s
    mem.quiet_s = max(mem.quiet_s, obs.autopilot_age_s)
    quiet = max(obs.autopilot_age_s, mem.quiet_s)
    silent = obs.telemetry_stale and quiet > obs.telemetry_age_s - 0.5 * cfg.stale_after_s
    if obs.autopilot and (silent or obs.autopilot_age_s > cfg.heartbeat_timeout_s):
        # nothing at all from the autopilot (not just no position): it is gone, not blind
        detail = f"no frame from the autopilot for {obs.autopilot_age_s:.1f} s"
        return FailsafeRule("autopilot_lost", detail, "HOLD")
    if obs.autopilot_restarted:  # before staleness: the old boot's samples are what is stale
        return FailsafeRule("autopilot_restarted", obs.autopilot_restarted, "HOLD")
    if phase.streaming and obs.hover_thrust_known and obs.telemetry_stale:
        detail = f"newest position sample {obs.position_age_s:.2f} s old"
        return FailsafeRule("telemetry_stale", detail, "HOLD")
    if obs.rejected_in_row >= REJECTED_IN_A_ROW_LIMIT:
        return FailsafeRule("bad_setpoint", obs.rejection, "HOLD")
    lat = cfg.failsafes.max_latency_s
    if phase.streaming and obs.latency_s > lat:
        detail = (
            f"the link's delay is {obs.latency_s * 1e3:.0f} ms one way (limit {lat * 1e3:.0f} ms)"
        )
        return FailsafeRule("latency", detail, _quality_mode(cfg))
    return None


def internal_error(cfg: DaemonConfig, detail: str) -> FailsafeRule:
    """The daemon itself failed (an exception in its loop): the stream stops, the autopilot is
    told to hold (or land, by ``failsafes.action``) rather than left to its offboard-loss
    failsafe."""
    return FailsafeRule("internal_error", detail, _quality_mode(cfg))


def _quality_mode(cfg: DaemonConfig) -> str:
    return "LAND" if cfg.failsafes.action == "land" else "HOLD"


def _quality_rules(
    phase: Phase, obs: Observation, cfg: DaemonConfig, mem: FailsafeMemory
) -> FailsafeRule | None:
    fs = cfg.failsafes
    if _landed(phase, obs, mem):
        return FailsafeRule("landed", "the vehicle landed while the controller flew it", None)
    limit = math.degrees(cfg.limits.max_tilt_rad) + fs.tilt_margin_deg
    if obs.tilt_deg > limit:
        detail = f"tilt {obs.tilt_deg:.1f} deg beyond {limit:.1f} deg"
        return FailsafeRule("tilt", detail, _quality_mode(cfg))
    rule = _vehicle_rules(phase, obs, cfg, mem)
    if rule is not None:
        return rule
    if obs.divergence_m <= fs.divergence_m:
        mem.diverging_since = None
        return None
    if mem.diverging_since is None:
        mem.diverging_since = obs.now
    if obs.now - mem.diverging_since >= fs.divergence_s:
        detail = (
            f"{obs.divergence_m:.2f} m from the plan for {obs.now - mem.diverging_since:.2f} s "
            f"(limit {fs.divergence_m:g} m for {fs.divergence_s:g} s)"
        )
        return FailsafeRule("divergence", detail, _quality_mode(cfg))
    return None


def _landed(phase: Phase, obs: Observation, mem: FailsafeMemory) -> bool:
    """The autopilot says "on the ground" in the launch or the scenario, and a position sample
    on its clock came after it said so. (EXTENDED_SYS_STATE has no time stamp: the first frames
    of an autopilot that restarted in flight say "on the ground", before enough of its samples
    have come to show that its clock began again; those samples are not taken, so the restart
    is told, not a landing. Measured: 3 of 3 in a loaded run of tests/test_restart_signed.py.)"""
    if not (phase in (Phase.LAUNCH, Phase.FLYING) and obs.on_ground):
        mem.ground_doubted_at = None
        return False
    if mem.ground_doubted_at is None:
        mem.ground_doubted_at = obs.positions
    return obs.positions > mem.ground_doubted_at


def _vehicle_rules(
    phase: Phase, obs: Observation, cfg: DaemonConfig, mem: FailsafeMemory
) -> FailsafeRule | None:
    """The rules that watch the vehicle itself, whatever the plan says: the envelope, the
    floor, the vertical speed, growing oscillations."""
    fs = cfg.failsafes
    mode = _quality_mode(cfg)
    if obs.envelope_exceeded:
        if mem.outside_envelope_since is None:
            mem.outside_envelope_since = obs.now
        if obs.now - mem.outside_envelope_since >= fs.envelope_s:
            return FailsafeRule("envelope", obs.envelope_exceeded, mode)
    else:
        mem.outside_envelope_since = None
    if obs.speed_m_s == math.inf:  # no position in this phase's observation
        return None
    ground = 0.0 if mem.ground_down_m is None else mem.ground_down_m
    height = ground - obs.down_m
    if height > fs.floor_m:
        mem.floor_armed = True
    if phase in (Phase.LAUNCH, Phase.FLYING):
        mem.min_height_m = min(mem.min_height_m, height)
    if mem.floor_armed and height < fs.floor_m:
        detail = f"{height:.2f} m above the take-off point, below the floor of {fs.floor_m:g} m"
        return FailsafeRule("floor", detail, mode)
    vd = obs.vel_ned_m_s[2]
    if vd > fs.max_descent_m_s or -vd > fs.max_ascent_m_s:
        down = vd > 0
        which = "descending" if down else "climbing"
        limit = fs.max_descent_m_s if down else fs.max_ascent_m_s
        detail = f"{which} at {abs(vd):.2f} m/s (limit {limit:g} m/s)"
        return FailsafeRule("vertical_speed", detail, mode)
    if mem.oscillation is None or mem.oscillation_phase is not phase:
        mem.oscillation = OscillationMonitor(fs.oscillation_growth, fs.oscillation_min_m_s)
        mem.oscillation_phase = phase
    said = mem.oscillation.update(obs.vel_ned_m_s)
    if said:
        return FailsafeRule("oscillation", said, mode)
    return None
