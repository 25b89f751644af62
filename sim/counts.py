"""Counts by name: what a link, a fault channel or an endpoint saw, each outcome under its own key.

A plain ``dict[str, int]`` underneath, so that summaries serialise as they are; :meth:`Counts.add`
is the one way to count.
"""

from __future__ import annotations


class Counts(dict[str, int]):
    """``counts.add("rx_bad_crc")``; a key never counted reads as absent (``counts.get(k, 0)``)."""

    def add(self, key: str, n: int = 1) -> None:
        self[key] = self.get(key, 0) + n
