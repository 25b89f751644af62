"""The time-base monitor: TIMESYNC as a cross-check of the controller's time base.

The controller needs the vehicle's clock as the samples carry it (time_boot_ms, time_usec):
plans, the trigger's timer and the scenario's length are all on it, and "vehicle now" is the
newest sample's clock carried forward by the least-latency offset
(:class:`~etmav.vehicle.estimation.TimeAligner`). A TIMESYNC round trip measures the same offset
another way (PX4 answers with its boot clock in ns); when the two disagree by more than
``alarm_s`` (with a round trip short enough to tell), the vehicle's clock or the link is not
what the controller assumes (a reply on another clock, a delay building up in a queue): an
alarm, logged and reported, not a failsafe (stale telemetry is one). Pure: times in.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

log = logging.getLogger("etmav.companion.timebase")

#: TIMESYNC's offset and the telemetry's least-latency offset may differ by this much (s).
TIMESYNC_ALARM_S = 0.05
#: A reply further off than this is on another clock altogether: not fed to the aligner.
SAME_CLOCK_S = 1.0
REQUEST_PERIOD_S = 1.0
#: Until the first comparison and a full window of round trips: requests this often (the
#: preflight checklist waits for the comparison, the latency failsafe for the window).
FIRST_PERIOD_S = 0.25
OUTSTANDING = 8
#: Round trips kept: the link's delay is the median of the newest, and unknown until there are
#: this many (one slow reply is no trend: a router still starting up may hold the first one).
RTT_KEPT = 3


@dataclass(frozen=True)
class TimeAlarm:
    vehicle_t: float | None
    disagreement_s: float
    rtt_s: float


@dataclass
class TimeBaseMonitor:
    alarm_s: float = TIMESYNC_ALARM_S
    disagreement_s: float | None = None
    #: the newest round trips (s), for the link's delay
    rtts_s: list[float] = field(default_factory=list)
    alarms: list[TimeAlarm] = field(default_factory=list)
    #: half the median of ``rtts_s`` once it is full (kept: read with every setpoint)
    _one_way_s: float | None = None
    _sent: dict[int, float] = field(default_factory=dict)
    _next: float = -math.inf
    _alarm_on: bool = False

    def request(self, now: float) -> int | None:
        """The ts1 (ns) of a TIMESYNC request to send now, None if none is due."""
        if now < self._next:
            return None
        self._next = now + (REQUEST_PERIOD_S if self._settled else FIRST_PERIOD_S)
        ns = int(now * 1e9)
        self._sent[ns] = now
        if len(self._sent) > OUTSTANDING:
            self._sent.pop(next(iter(self._sent)))
        return ns

    def awaits(self, ts1_ns: int) -> bool:
        """Whether ``ts1_ns`` is one of our requests still unanswered (behind a router, replies
        to others' requests arrive too)."""
        return ts1_ns in self._sent

    def on_reply(
        self,
        ts1_ns: int,
        remote_s: float,
        now: float,
        offset_s: float | None,
        vehicle_t: float | None,
    ) -> tuple[float, float] | None:
        """A reply to one of our requests. Returns (sent, remote) when the reply is on the
        vehicle's boot clock (for the aligner's record), else None."""
        sent = self._sent.pop(ts1_ns, None)
        if sent is None:
            return None
        rtt = now - sent
        if rtt < 0:
            return None
        self.rtts_s = [*self.rtts_s[-(RTT_KEPT - 1) :], rtt]
        if len(self.rtts_s) == RTT_KEPT:
            self._one_way_s = 0.5 * sorted(self.rtts_s)[RTT_KEPT // 2]
        if offset_s is None:
            return None
        d = offset_s - (0.5 * (sent + now) - remote_s)
        self.disagreement_s = d
        if self._settled:  # compared, and a full window: one a second from now on
            self._next = max(self._next, sent + REQUEST_PERIOD_S)
        if rtt <= self.alarm_s:
            self._judge(d, rtt, vehicle_t)
        return (sent, remote_s) if abs(d) < SAME_CLOCK_S else None

    @property
    def _settled(self) -> bool:
        return self.disagreement_s is not None and len(self.rtts_s) == RTT_KEPT

    @property
    def one_way_delay_s(self) -> float | None:
        """Half the median of the newest ``RTT_KEPT`` round trips (None until there are as many)."""
        return self._one_way_s

    def _judge(self, d: float, rtt: float, vehicle_t: float | None) -> None:
        if abs(d) > self.alarm_s and not self._alarm_on:
            self._alarm_on = True
            self.alarms.append(TimeAlarm(vehicle_t, d, rtt))
            log.warning(
                "TIMESYNC disagrees with the telemetry's time stamps by %.3f s (round trip %.3f "
                "s): check the autopilot's clock and the link",
                d,
                rtt,
            )
        elif abs(d) < 0.5 * self.alarm_s and self._alarm_on:
            self._alarm_on = False
            log.info("TIMESYNC agrees again (%.4f s)", d)
