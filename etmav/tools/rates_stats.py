"""What ``etmav rates`` accumulates over a tlog, chunk by chunk, in memory that does not grow with
the file: per stream (message type and sender) counts, wire bytes, an inter-arrival histogram and
its longest gaps; per sender the sequence-number losses; per message type the messages in each
plot window (growing with the log's duration over the window, not with its size).

Inter-arrival quantiles come from a histogram with :data:`BINS_PER_DECADE` logarithmic bins per
decade of microseconds, so a quantile is the centre of the bin that holds it: within 0.24 % of the
nearest-rank quantile of the exact inter-arrival times (the bin's half width), and exact for the
maximum. Sequence losses are counted as pymavlink's ``mavloss.py`` counts them: per (system,
component), over the messages pymavlink decodes (no unknown ids, no BAD_DATA, nothing from the
SiK radio's 51:68), ``(seq - last - 1) mod 256`` at every step.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from etmav.tools.rates_scan import BAD, MESSAGE, Definitions, Records

BINS_PER_DECADE = 480
DECADES = 12  # 1 us .. 1e12 us (11.6 days)
#: bin 0 holds zero inter-arrivals (equal stamps), the last bin everything above 1e12 us
N_BINS = 2 + BINS_PER_DECADE * DECADES
#: Longest gaps kept per stream (for the plot).
TOP_GAPS = 8
#: pymavlink skips the SiK radio's RADIO_STATUS sender ('3', 'D') in its loss counts.
RADIO_SENDER = (ord("3"), ord("D"))


def gap_bins(dt_us: np.ndarray) -> np.ndarray:
    """Histogram bin of each inter-arrival time (microseconds, >= 0)."""
    out = np.zeros(len(dt_us), dtype=np.int64)
    pos = dt_us > 0
    logs = np.log10(dt_us[pos].astype(np.float64)) * BINS_PER_DECADE
    out[pos] = np.minimum(1 + np.floor(logs).astype(np.int64), N_BINS - 1)
    return out


def bin_centre_us(b: int) -> float:
    """The value a quantile in bin ``b`` is reported as (microseconds)."""
    return 0.0 if b == 0 else 10.0 ** ((b - 0.5) / BINS_PER_DECADE)


@dataclass
class Stream:
    """One message type from one sender."""

    msg_id: int
    system: int
    component: int
    count: int = 0
    frame_bytes: int = 0
    first_us: int = -1
    last_us: int = -1
    max_gap_us: int = -1
    max_gap_start_us: int = -1
    hist: np.ndarray = field(default_factory=lambda: np.zeros(N_BINS, dtype=np.int64))
    gaps: list[tuple[int, int]] = field(default_factory=list)  # min-heap of (gap, start)

    def quantile_s(self, q: float) -> float | None:
        """The nearest-rank q-quantile of the inter-arrival times (s), None without any."""
        n = int(self.hist.sum())
        if n == 0:
            return None
        b = int(np.searchsorted(np.cumsum(self.hist), max(1, math.ceil(q * n))))
        value = bin_centre_us(b)
        return min(value, float(self.max_gap_us)) * 1e-6

    def _add_gaps(self, dts: np.ndarray, starts: np.ndarray) -> None:
        if len(dts) == 0:
            return
        k = int(np.argmax(dts))
        if dts[k] > self.max_gap_us:
            self.max_gap_us, self.max_gap_start_us = int(dts[k]), int(starts[k])
        top = np.argsort(dts)[-TOP_GAPS:]
        for i in top.tolist():
            item = (int(dts[i]), int(starts[i]))
            if len(self.gaps) < TOP_GAPS:
                heapq.heappush(self.gaps, item)
            elif item > self.gaps[0]:
                heapq.heapreplace(self.gaps, item)


@dataclass
class Sender:
    """Sequence-number accounting of one (system, component), as mavloss does it."""

    count: int = 0
    lost: int = 0
    last_seq: int = -1


@dataclass(frozen=True)
class TimeWindow:
    """Records kept: stamps in [since, until) (microseconds; relative to the file's first stamp
    unless ``absolute``); None for no bound."""

    since_us: int | None = None
    until_us: int | None = None
    absolute: bool = False

    def bounds(self, first_us: int) -> tuple[int | None, int | None]:
        shift = 0 if self.absolute else first_us
        since = None if self.since_us is None else self.since_us + shift
        until = None if self.until_us is None else self.until_us + shift
        return since, until


class FileStats:
    """Everything ``etmav rates`` reports of one tlog; :meth:`add` each chunk's records."""

    def __init__(
        self, defs: Definitions, window: TimeWindow | None = None, plot_window_s: float = 0.0
    ) -> None:
        self.defs = defs
        self.window = window or TimeWindow()
        self.plot_window_us = int(round(plot_window_s * 1e6))
        self.records = 0
        self.bad = 0
        self.first_bad_offset = -1
        self.unknown = 0
        self.out_of_order = 0
        self.file_first_us = -1
        self.first_us = -1
        self.last_us = -1
        self.streams: dict[tuple[int, int, int], Stream] = {}
        self.senders: dict[tuple[int, int], Sender] = {}
        self.silence = Stream(-1, 0, 0)  # gaps between any two messages
        self.windows: dict[str, np.ndarray] = {}

    @property
    def messages(self) -> int:
        return sum(s.count for s in self.streams.values())

    def add(self, r: Records) -> None:
        """Account one chunk (records in file order)."""
        if not len(r):
            return
        self.records += len(r)
        if self.file_first_us < 0:
            self.file_first_us = int(r.stamp_us[0])
        bad = r.status == BAD
        if bad.any():
            self.bad += int(bad.sum())
            if self.first_bad_offset < 0:
                self.first_bad_offset = int(r.offset[np.argmax(bad)])
        keep = ~bad
        since, until = self.window.bounds(self.file_first_us)
        if since is not None:
            keep &= r.stamp_us >= since
        if until is not None:
            keep &= r.stamp_us < until
        counted = r.select(keep)
        if not len(counted):
            return
        self.unknown += int((counted.status != MESSAGE).sum())
        if self.first_us < 0:
            self.first_us = int(counted.stamp_us[0])
        self.last_us = int(counted.stamp_us[-1])
        self._silence(counted.stamp_us)
        self._streams(counted)
        self._senders(counted.select(counted.status == MESSAGE))
        if self.plot_window_us > 0:
            self._windows(counted)

    def _silence(self, stamps: np.ndarray) -> None:
        s = self.silence
        prev = np.concatenate(([s.last_us], stamps[:-1])) if s.last_us >= 0 else stamps[:-1]
        cur = stamps if s.last_us >= 0 else stamps[1:]
        dts = cur - prev
        self.out_of_order += int((dts < 0).sum())
        s._add_gaps(np.maximum(dts, 0), prev)
        s.last_us = int(stamps[-1])

    def _streams(self, r: Records) -> None:
        keys = r.msg_id << 16 | r.system.astype(np.int64) << 8 | r.component.astype(np.int64)
        order = np.argsort(keys, kind="stable")
        ks, ts, fb = keys[order], r.stamp_us[order], r.frame_bytes[order]
        uniq, starts = np.unique(ks, return_index=True)
        ends = np.append(starts[1:], len(ks))
        dts = np.maximum(np.diff(ts), 0)
        bins = gap_bins(dts)
        for key, a, b in zip(uniq.tolist(), starts.tolist(), ends.tolist(), strict=True):
            ident = (key >> 16, (key >> 8) & 0xFF, key & 0xFF)
            s = self.streams.get(ident)
            if s is None:
                s = self.streams[ident] = Stream(*ident)
                s.first_us = int(ts[a])
            seg_dts, seg_starts, seg_bins = dts[a : b - 1], ts[a : b - 1], bins[a : b - 1]
            if s.last_us >= 0:
                first = np.array([max(int(ts[a]) - s.last_us, 0)], dtype=np.int64)
                seg_dts = np.concatenate((first, seg_dts))
                seg_starts = np.concatenate(([s.last_us], seg_starts))
                seg_bins = np.concatenate((gap_bins(first), seg_bins))
            s.hist += np.bincount(seg_bins, minlength=N_BINS)
            s._add_gaps(seg_dts, seg_starts)
            s.count += b - a
            s.frame_bytes += int(fb[a:b].sum())
            s.last_us = int(ts[b - 1])

    def _senders(self, r: Records) -> None:
        if not len(r):
            return
        keys = r.system.astype(np.int64) << 8 | r.component.astype(np.int64)
        order = np.argsort(keys, kind="stable")
        ks, seqs = keys[order], r.seq[order].astype(np.int64)
        uniq, starts = np.unique(ks, return_index=True)
        ends = np.append(starts[1:], len(ks))
        for key, a, b in zip(uniq.tolist(), starts.tolist(), ends.tolist(), strict=True):
            ident = (key >> 8, key & 0xFF)
            if ident == RADIO_SENDER:
                continue
            s = self.senders.setdefault(ident, Sender())
            seg = seqs[a:b]
            if s.last_seq >= 0:
                seg = np.concatenate(([s.last_seq], seg))
            s.lost += int(((np.diff(seg) - 1) % 256).sum())
            s.count += b - a
            s.last_seq = int(seqs[b - 1])

    def _windows(self, r: Records) -> None:
        idx = np.maximum(r.stamp_us - self.first_us, 0) // self.plot_window_us
        for msg_id in np.unique(r.msg_id).tolist():
            counts = np.bincount(idx[r.msg_id == msg_id])
            name = self.defs.name(msg_id)
            old = self.windows.get(name, np.zeros(0, dtype=np.int64))
            if len(old) < len(counts):
                old = np.concatenate((old, np.zeros(len(counts) - len(old), dtype=np.int64)))
            old[: len(counts)] += counts
            self.windows[name] = old
