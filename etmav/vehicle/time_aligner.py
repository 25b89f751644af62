"""Vehicle time to local time: the least-latency offset of the telemetry's samples, with TIMESYNC
round trips as a cross-check. Pure: times in, an offset out."""

from __future__ import annotations

from collections import deque

#: Samples kept for :meth:`TimeAligner.recent_offset_s`, and its window (local s).
RECENT_KEPT = 64
RECENT_S = 0.2


class TimeAligner:
    """Vehicle time (s since boot) to local time (s): ``local = vehicle + offset``.

    The offset is the least ``local_rx - vehicle`` among the samples of the last ``window_s``
    (the least-latency sample: a smooth clock that ignores delivery jitter, and that follows a
    drifting, rebooted or stalled vehicle clock within one window). TIMESYNC round trips give an
    independent estimate, ``(sent + received) / 2 - remote`` at the shortest round trip of the
    last few, kept as :attr:`timesync_offset_s`: a cross-check, not the time base (the
    controller runs on the samples' own stamps, so the offset it needs is the one between those
    stamps and their arrival; the daemon raises an alarm when the two disagree).
    """

    def __init__(self, window_s: float = 1.0, syncs: int = 8) -> None:
        if not window_s > 0:
            raise ValueError(f"window_s must be > 0, got {window_s!r}")
        self.window_s = window_s
        self._minima: deque[tuple[float, float]] = deque()  # (local_rx, candidate), ascending
        self._syncs: deque[tuple[float, float]] = deque(maxlen=syncs)  # (rtt, offset)
        self._recent: deque[tuple[float, float]] = deque(maxlen=RECENT_KEPT)  # (local_rx, cand.)

    def observe_sample(self, vehicle_s: float, local_rx_s: float) -> None:
        candidate = local_rx_s - vehicle_s
        self._recent.append((local_rx_s, candidate))
        q = self._minima
        while q and q[-1][1] >= candidate:
            q.pop()
        q.append((local_rx_s, candidate))
        while q[0][0] < local_rx_s - self.window_s:
            q.popleft()

    def observe_timesync(self, local_sent_s: float, remote_s: float, local_rx_s: float) -> None:
        rtt = local_rx_s - local_sent_s
        if rtt < 0:
            return
        self._syncs.append((rtt, 0.5 * (local_sent_s + local_rx_s) - remote_s))

    @property
    def offset_s(self) -> float | None:
        return self._minima[0][1] if self._minima else None

    def recent_offset_s(self, now_s: float, window_s: float = RECENT_S) -> float | None:
        """The least ``local_rx - vehicle`` of the samples received in the last ``window_s``
        before ``now_s`` (None if there were none): the offset now, for a comparison with a
        TIMESYNC round trip that ended now. The window's least is the offset as it was at the
        window's start when the two clocks run at different rates (a simulator behind its
        speed: 13 % under load at speed 2, 55 % at speed 4 on this 2-core machine; 130 ms and
        550 ms over a 1 s window, measured), so the window is kept to the round trip and a
        sample period or two."""
        lo = now_s - window_s
        got = [c for t, c in self._recent if lo <= t <= now_s]
        return min(got) if got else None

    @property
    def timesync_offset_s(self) -> float | None:
        return min(self._syncs)[1] if self._syncs else None

    @property
    def disagreement_s(self) -> float | None:
        """Least-latency offset minus TIMESYNC's (about the telemetry's least one-way delay)."""
        off, ts = self.offset_s, self.timesync_offset_s
        return None if off is None or ts is None else off - ts

    def to_local(self, vehicle_s: float) -> float:
        off = self.offset_s
        if off is None:
            raise ValueError("no sample seen yet: cannot map vehicle time")
        return vehicle_s + off
