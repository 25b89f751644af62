"""The setpoint stream's pacing: when the next SET_ATTITUDE_TARGET goes out.

Telemetry samples drive the stream, so that each setpoint answers the newest sample: a sample
sends when it is ``SAMPLE_SEND_PERIODS`` periods newer on the vehicle's clock (where the streams
are periodic whatever the delivery jitter) than the sample behind the last setpoint, and at
least ``SAMPLE_MIN_GAP_PERIODS`` passed locally (a burst of late samples cannot double the
rate). A timer is the fallback when samples are late (``TIMER_FALLBACK_PERIODS``) and the whole
stream before the controller runs (one period); a timer send keeps the timer's grid, so a late
wake-up is not carried on. Pure: times in, decisions out.
"""

from __future__ import annotations

import math

SAMPLE_SEND_PERIODS = 0.9
SAMPLE_MIN_GAP_PERIODS = 0.5
TIMER_FALLBACK_PERIODS = 1.25


class StreamPacer:
    def __init__(self, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.period_s = 1.0 / rate_hz
        self.streaming = False
        self._last_local = -math.inf
        self._last_sample = -math.inf

    def start(self) -> None:
        self.streaming = True

    def stop(self) -> None:
        self.streaming = False

    def sample_due(self, sample_t: float | None, now: float) -> bool:
        """Whether the sample with vehicle time ``sample_t`` arriving at local ``now`` sends."""
        p = self.period_s
        return (
            self.streaming
            and sample_t is not None
            and sample_t >= self._last_sample + SAMPLE_SEND_PERIODS * p
            and now >= self._last_local + SAMPLE_MIN_GAP_PERIODS * p
        )

    def timer_deadline(self, controlled: bool) -> float:
        """Local time by which the timer sends (inf when not streaming)."""
        if not self.streaming:
            return math.inf
        periods = TIMER_FALLBACK_PERIODS if controlled else 1.0
        return self._last_local + periods * self.period_s

    def sent(self, now: float, sample_t: float | None, *, deadline: float | None = None) -> None:
        """A setpoint went out at local ``now`` answering the sample of vehicle time
        ``sample_t``; ``deadline``: the timer deadline it answered, kept as the grid when the
        send was less than a period late."""
        keep_grid = deadline is not None and now - deadline < self.period_s
        self._last_local = deadline if keep_grid and deadline is not None else now
        self._last_sample = sample_t if sample_t is not None else -math.inf
