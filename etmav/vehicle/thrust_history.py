"""The thrust commands sent, and the thrust the rotors make from them.

The thrust model compares the IMU with the thrust in force when the sample was taken, not with
the newest command: the rotors follow a command through a first-order lag (``time_constant_s``),
and a sample is compared with the command that acted on it. Pure: times in (vehicle seconds).
"""

from __future__ import annotations

import math
from collections import deque


class ThrustHistory:
    """The newest commands with the lagged thrust just before each: the thrust at any recent
    time, exact for piecewise-constant commands."""

    def __init__(self, time_constant_s: float, default: float, kept: int = 32) -> None:
        self.time_constant_s = time_constant_s
        self.default = default  # before any command: what the rotors are assumed to make
        # (vehicle time sent, command, lagged thrust just before it)
        self._hist: deque[tuple[float, float, float]] = deque(maxlen=kept)
        self.newest: float | None = None  # the newest command

    def record(self, t: float, thrust_norm: float) -> None:
        """The command ``thrust_norm`` sent at vehicle time ``t`` (non-finite: ignored; a time
        before the newest command's is taken as that one's: sends are in order)."""
        if not math.isfinite(thrust_norm):
            return
        if self._hist and t < self._hist[-1][0]:
            t = self._hist[-1][0]
        before = self.at(t) if self._hist else float(thrust_norm)
        self._hist.append((t, float(thrust_norm), before))
        self.newest = float(thrust_norm)

    def at(self, t: float) -> float:
        """The rotors' normalised thrust at vehicle time t: the command then in force, through
        the first-order lag."""
        hist = self._hist
        if not hist:
            return self.default
        k = len(hist) - 1
        while k > 0 and hist[k][0] > t:
            k -= 1
        ts, cmd, before = hist[k]
        tau = self.time_constant_s
        if t < ts:  # older than the whole history: the first command's predecessor
            return before
        if tau <= 0:
            return cmd
        return cmd + (before - cmd) * math.exp(-(t - ts) / tau)
