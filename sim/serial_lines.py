"""``--serial``: every vehicle's onboard link on a serial line of its own (a tty given by path, or a
pseudo-terminal the simulator creates and prints), the ground-station links on UDP; and the
lines' counters printed when the simulator stops.

The printed lines are the interface to whoever started the simulator (``etmav sitl --serial``,
tests): one ``sim: onboard link of system N on serial PATH at B baud`` per vehicle when the lines
are open, one ``sim: serial line of system N: {JSON counters}`` per vehicle when it stops.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Sequence
from typing import Any

from etmav.core.clock import MonotonicClock
from etmav.core.errors import ConfigError
from sim.config import LinkConfig, SimConfig
from sim.mav.link import Transport
from sim.mav.serial_link import BAUD_RATES, LineNoise, SerialTransport, open_pty, open_tty
from sim.runtime import TransportFactory, udp_transports

OPEN_LINE = "sim: onboard link of system {sysid} on serial {path} at {baud} baud"
REPORT_LINE = "sim: serial line of system {sysid}: {counters}"
#: What the report keeps of a line's counters.
LINE_COUNTERS = (
    "tx_packets",
    "tx_bytes",
    "tx_overflow",
    "tx_errors",
    "tx_line_frames",
    "tx_corrupted_frames",
    "tx_corrupted_bytes",
    "rx_bytes",
    "rx_corrupted_bytes",
    "rx_bad_frames",
    "rx_junk_bytes",
)


def serial_transports(
    spec: str, baud: int, cfg: SimConfig, noise: LineNoise | None = None
) -> TransportFactory:
    """The transports of ``--serial spec``: ``pty`` (a new pseudo-terminal per vehicle) or one
    tty path per vehicle, comma-separated. Prints where each line is (see the module)."""
    if baud not in BAUD_RATES:
        raise ConfigError("--baud", f"must be one of {sorted(BAUD_RATES)}, got {baud}")
    paths = [p for p in spec.split(",") if p] if spec != "pty" else []
    if spec != "pty" and len(paths) != cfg.vehicles:
        raise ConfigError(
            "--serial", f"needs one tty per vehicle ({cfg.vehicles}), got {len(paths)}: {spec!r}"
        )
    fds: list[int] = []
    try:
        for i in range(cfg.vehicles):
            if paths:
                fd, path = open_tty(paths[i], baud), paths[i]
            else:
                fd, path = open_pty()
            fds.append(fd)
            print(OPEN_LINE.format(sysid=i + 1, path=path, baud=baud), flush=True)
    except (OSError, ValueError) as exc:
        for fd in fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        raise ConfigError("--serial", f"cannot open the serial line: {exc}") from exc
    udp = udp_transports(cfg)
    clock = MonotonicClock().now

    def make(lc: LinkConfig, index: int) -> Transport:
        if lc.name != "onboard":
            return udp(lc, index)
        line_noise = None if noise is None else LineNoise(noise.probability, noise.seed + index)
        return SerialTransport(fds[index], baud, clock, noise=line_noise)

    return make


def line_report(per_vehicle: Sequence[dict[str, Any]]) -> list[str]:
    """One line per vehicle: its onboard serial line's counters (from the run's summary)."""
    out = []
    for v in per_vehicle:
        counters = v["links"].get("onboard", {})
        kept = {k: int(counters.get(k, 0)) for k in LINE_COUNTERS}
        out.append(REPORT_LINE.format(sysid=v["system_id"], counters=json.dumps(kept)))
    return out
