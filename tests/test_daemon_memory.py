"""The daemon's memory over a flight, in process (tests/fake_px4.py: no socket, a manual clock):
a proxy of issue 8's ten-minute figure (``bench/rss.py`` measures the real daemon's RSS against
the simulator) that catches growth per sample, by tracemalloc over half a simulated minute."""

from __future__ import annotations

import dataclasses
import tracemalloc
from pathlib import Path
from typing import Any

from etmav.companion.daemon import Daemon
from etmav.companion.executor import AxisExecutor
from etmav.companion.flight import Phase
from etmav.companion.outputs import OutputsWriter
from etmav.companion.planner import AxisPlanner
from etmav.core.clock import ManualClock
from etmav.core.daemon_config import DaemonConfig
from etmav.core.scenario import DaemonTarget
from tests.fake_px4 import FakeLink, FakePx4

#: issue 8: less than 10 MB over ten minutes
LIMIT_MB_PER_MIN = 1.0


class _Forgetful(FakePx4):
    """A fake PX4 that answers as FakePx4 does but keeps nothing it hears (its own record would
    be the only growth measured)."""

    def hear(self, frame: bytes) -> None:
        super().hear(frame)
        self.received.clear()


def _fly_to(d: Daemon, vehicle_t: float) -> None:
    est = d.telemetry.estimator
    assert est is not None
    while (est.newest_sample_t_s or 0.0) < vehicle_t:
        assert not d.finished, d.flight.message
        d.iterate()


def test_memory_stays_flat_over_a_long_flight(tmp_path: Path) -> None:
    """Telemetry at 50 Hz (three samples), setpoints at 50 Hz, a timer event per axis and second,
    the trace and events written as they come: after a warm-up, 30 simulated seconds keep less
    than 0.35 MB a minute (issue 8 allows 1). Measured: 0.23 MB a minute (26 B a sample: the
    events and the latencies the result keeps); one float more kept per sample: 0.48."""
    cfg = DaemonConfig(hover_thrust=None)
    target = DaemonTarget("t", (0.0, 0.0, -3.0), duration_s=600.0)
    clock = ManualClock(10.0)
    ap: Any = _Forgetful(clock)
    d = Daemon(
        cfg,
        target,
        FakeLink(ap),  # type: ignore[arg-type]
        clock,
        executor=AxisExecutor(cfg),
        planner=AxisPlanner(cfg),
        outputs=OutputsWriter(tmp_path, "t"),
    )
    while d.flight.phase != Phase.FLYING:
        d.iterate()
    est = d.telemetry.estimator
    assert est is not None and est.newest_sample_t_s is not None
    t0 = est.newest_sample_t_s
    _fly_to(d, t0 + 20.0)  # warm-up: every buffer at its size, every code path once
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        samples = dataclasses.replace(est.counters).samples["position"]
        _fly_to(d, t0 + 50.0)
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(before, "filename"))
    flown = est.counters.samples["position"] - samples
    assert flown >= 0.95 * 30 * 50  # half a minute of 50 Hz samples was flown
    assert d.flight.phase == Phase.FLYING and d.result()["failsafes"] == []
    per_min = 2.0 * grown / 1e6
    assert per_min < 0.35 * LIMIT_MB_PER_MIN, (
        f"{per_min:.3f} MB a simulated minute ({grown / (3 * flown):.1f} B a sample)"
    )
