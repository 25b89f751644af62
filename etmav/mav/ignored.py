"""What the daemon heard and did not act on. Behind a MAVLink router the autopilot link carries
everyone's traffic: a ground station's heartbeats, the answers to its parameter requests and
commands (COMMAND_ACKs addressed to it, TIMESYNC replies to its requests), other components of
the vehicle, other vehicles. Each is counted by what it was, whose and why it was not ours; the
first of each kind is logged (INFO), so that the log shows what was ignored without one line per
frame.
"""

from __future__ import annotations

import logging

#: Kinds kept apart; beyond this many (a flood of forged senders) they are counted as one.
MAX_KINDS = 128
OVERFLOW_KIND = "other traffic (beyond the kinds counted one by one)"


class IgnoredTraffic:
    """Counts by kind (``'COMMAND_ACK from 1/1: addressed to 250/190'``); logs each kind once."""

    def __init__(self, log: logging.Logger) -> None:
        self._log = log
        self.counts: dict[str, int] = {}

    def note(self, what: str, sender: tuple[int, int], why: str) -> None:
        kind = f"{what} from {sender[0]}/{sender[1]}: {why}"
        n = self.counts.get(kind)
        if n is None:
            if len(self.counts) >= MAX_KINDS:
                kind = OVERFLOW_KIND
                n = self.counts.get(kind, 0)
            else:
                self._log.info("ignored %s (counted from now on, logged once)", kind)
                n = 0
        self.counts[kind] = n + 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())
