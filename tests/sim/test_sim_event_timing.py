"""Events on the vehicle's clock: delayed packets whose release falls on a physics step, streams,
commander ticks. A fault delay that is a multiple of the physics step once livelocked the loop
(issue 8: ``delay_s: 0.05`` at 400 Hz, which also ignored SIGTERM); here every delay and jitter
of a sweep must be served on time, on memory transports, with no socket and no process.
"""

from __future__ import annotations

import itertools
import math

import pytest
from conftest import pack
from pymavlink.dialects.v20 import common as mavlink2

from sim.config import SimConfig
from sim.faults import FaultSpec
from sim.mav.link import MemoryTransport
from sim.runtime import VehicleRuntime
from sim.sim_time import TIME_TOLERANCE_S, is_due

STEP_S = 1.0 / 400.0
DELAYS_S = sorted(
    {k * STEP_S for k in (1, 2, 3, 4, 7, 20, 40, 80, 120)} | {0.05, 0.1, 0.2, 0.3, 0.0125}
)
JITTERS_S = (0.0, STEP_S, 0.01)


def _runtime(delay_s: float, jitter_s: float) -> tuple[VehicleRuntime, MemoryTransport]:
    faults = FaultSpec(delay_s=delay_s, jitter_s=jitter_s)
    base = SimConfig(physics_hz=400.0, seed=7)
    onboard = base.onboard
    cfg = base.with_overrides(
        onboard=type(onboard)(
            onboard.name,
            onboard.bind_port,
            onboard.send_port,
            onboard.rates_hz,
            onboard.enabled,
            uplink=faults,
            downlink=faults,
        )
    )
    transports: list[MemoryTransport] = []

    def make(lc: object, index: int) -> MemoryTransport:
        transports.append(MemoryTransport())
        return transports[-1]

    rt = VehicleRuntime(cfg, 0, boot_unix_s=0.0, transport_for=make)
    return rt, transports[0]


def test_is_due_tolerates_rounding_but_not_a_step() -> None:
    t = 20 * STEP_S  # 0.05 as a float sum differs from 20 * 0.0025 in the last bits
    s = sum(itertools.repeat(STEP_S, 20))
    assert is_due(s, t) and is_due(t, s)
    assert not is_due(t + STEP_S / 2, t)
    assert TIME_TOLERANCE_S < STEP_S / 100


@pytest.mark.parametrize(("delay_s", "jitter_s"), list(itertools.product(DELAYS_S, JITTERS_S)))
def test_any_delay_and_jitter_is_served_without_livelock(delay_s: float, jitter_s: float) -> None:
    rt, transport = _runtime(delay_s, jitter_s)
    link = rt.links[0]
    replies: dict[int, int] = {}
    mav = mavlink2.MAVLink(None)
    try:
        for k in range(8):
            # a TIMESYNC request every 0.125 s; its answer carries the vehicle time it was handled
            transport.inject(pack(mavlink2.MAVLink_timesync_message(0, 1000 + k)))
            rt.receive(link)
            rt.advance_to(rt.time_s + 0.125)
        rt.advance_to(rt.time_s + 2 * (delay_s + jitter_s) + 0.1)  # up and down again
    finally:
        rt.close()
    assert rt.time_s == pytest.approx(1.0 + 2 * (delay_s + jitter_s) + 0.1, abs=2 * STEP_S)
    for frame, _addr in transport.sent:
        for m in mav.parse_buffer(frame) or []:
            if m.get_type() == "TIMESYNC" and m.tc1 != 0:
                replies[m.ts1 - 1000] = m.tc1
    assert sorted(replies) == list(range(8)), "every request answered"
    for k, tc1 in replies.items():
        sent_at = k * 0.125
        handled = tc1 * 1e-9 - sent_at  # the uplink delay, served at the step it falls on
        assert delay_s - jitter_s - STEP_S <= handled <= delay_s + jitter_s + STEP_S, (k, handled)
    heartbeats = [
        m
        for frame, _ in transport.sent
        for m in (mav.parse_buffer(frame) or [])
        if m.get_type() == "HEARTBEAT"
    ]
    assert len(heartbeats) >= math.floor(1.0 - delay_s)  # the streams went on meanwhile
