"""An autopilot that restarted, told from its samples' clock: after a restart ``time_boot_ms``
begins again from 0, so every sample is seconds older than the newest one before it, and the
samples keep coming on the new clock. One old sample is not that: a frame reordered on the
link, or an old one replayed (on an unsigned link anyone can send one with the autopilot's
address). Only :data:`RESTART_SAMPLES` such samples in a row (over the kinds: positions,
attitudes, IMU), each more than :data:`RESTART_BACKSTEP_S` older than the newest of its kind and
newer than the one of its kind before it, are a restart. Over the kinds, because the restarted
autopilot sends its streams at their default rates until asked again, and waiting for five
positions let the telemetry go stale first (measured: ``telemetry_stale`` at 0.55 s, the true
reason untold). Pure: times in, a verdict out."""

from __future__ import annotations

#: How much older (vehicle s) than the newest of its kind a sample of a restarted clock is.
RESTART_BACKSTEP_S = 2.0
#: How many such samples in a row, over the kinds, each kind rising, make a restart.
RESTART_SAMPLES = 4


class ClockRestart:
    """Call :meth:`older` for a sample older than the newest of its kind and :meth:`in_order`
    for one that is not; :attr:`went_back` is (the newest time before, the new clock's first)
    once a restart was seen, None until then."""

    def __init__(self) -> None:
        self.went_back: tuple[float, float] | None = None
        self._runs: dict[str, list[float]] = {}

    def older(self, kind: str, newest_s: float, sample_s: float) -> None:
        run = self._runs.setdefault(kind, [])
        if sample_s >= newest_s - RESTART_BACKSTEP_S or (run and sample_s <= run[-1]):
            run.clear()  # reordered, replayed, or not rising: no new clock
            if sample_s >= newest_s - RESTART_BACKSTEP_S:
                return
        run.append(sample_s)
        if sum(len(r) for r in self._runs.values()) >= RESTART_SAMPLES and self.went_back is None:
            self.went_back = (newest_s, run[0])

    def in_order(self, kind: str) -> None:
        """A sample newer than the newest of its kind: the clock goes on, no restart."""
        self._runs.clear()
