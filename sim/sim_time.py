"""The simulator's one rule for comparing times on the vehicle's clock.

Event times (a stream message due, a delayed packet's release, a commander tick) are sums of
float intervals and the vehicle's time is ``steps * dt``; the two never agree to the last bit. An
event is due when it lies at most :data:`TIME_TOLERANCE_S` after now, so that an event at a
multiple of the physics step is served at that step instead of waiting for a step that never
comes (the livelock of issue 8: a fault ``delay_s`` of 0.05 s at 400 Hz).
"""

from __future__ import annotations

#: 1 us: far below the physics step (>= 0.5 ms), far above float rounding of seconds.
TIME_TOLERANCE_S = 1e-6


def is_due(event_s: float, now_s: float) -> bool:
    return event_s <= now_s + TIME_TOLERANCE_S
