"""The shared channel: one message at a time at its capacity, a queue that makes messages late,
FIFO or plans first with stale messages dropped, seeded loss, every message accounted."""

from __future__ import annotations

import pytest

from etmav.core.errors import ParameterError
from etmav.scheduler.channel import PLAN, REPORT, Channel, ChannelConfig, Message


def _msg(kind: str, t: float, vehicle: int = 1, axis: int = 0, size: int = 100) -> Message:
    return Message(kind, vehicle, axis, size, None, t)


def test_messages_wait_their_turn_at_the_channels_capacity() -> None:
    ch = Channel(ChannelConfig(capacity_bytes_s=1000.0, latency_s=0.01))
    for k in range(5):  # five 100-byte messages at once: 0.1 s each on the air
        ch.submit(_msg(REPORT, 0.0, axis=k % 3, vehicle=k))
    assert ch.deliver(0.109) == []
    got = ch.deliver(0.51)
    assert [m.vehicle for m in got] == [0, 1, 2, 3, 4]
    assert [m.delivered_s for m in got] == pytest.approx([0.11, 0.21, 0.31, 0.41, 0.51])
    assert [m.queue_delay_s for m in got] == pytest.approx([0.0, 0.1, 0.2, 0.3, 0.4])
    assert ch.next_event_s() == float("inf")
    assert len(ch.finished()) == 5 and not ch.records


def test_priority_sends_plans_first_and_drops_a_stale_message_of_the_same_axis() -> None:
    ch = Channel(ChannelConfig(capacity_bytes_s=1000.0, latency_s=0.0, policy="priority"))
    ch.submit(_msg(REPORT, 0.0, vehicle=1))  # on the air at once
    ch.submit(_msg(REPORT, 0.01, vehicle=2))
    ch.submit(_msg(REPORT, 0.02, vehicle=2))  # the newer report of the same axis replaces it
    ch.submit(_msg(PLAN, 0.03, vehicle=3))
    got = ch.deliver(1.0)
    assert [(m.kind, m.vehicle) for m in got] == [(REPORT, 1), (PLAN, 3), (REPORT, 2)]
    assert got[2].enqueued_s == 0.02
    fates = sorted(m.fate for m in ch.finished())
    assert fates == ["delivered", "delivered", "delivered", "dropped"]


def test_loss_is_seeded_and_lost_messages_still_take_air_time() -> None:
    def run(seed: int) -> list[str]:
        ch = Channel(ChannelConfig(capacity_bytes_s=1e4, loss=0.3, seed=seed))
        for k in range(200):
            ch.submit(_msg(PLAN, 0.001 * k, axis=k % 3))
        ch.deliver(100.0)
        return [m.fate for m in ch.finished()]

    a = run(1)
    assert a == run(1) and a != run(2)
    assert 40 <= a.count("lost") <= 80


def test_a_bad_channel_config_names_the_value() -> None:
    with pytest.raises(ParameterError, match="capacity_bytes_s"):
        ChannelConfig(capacity_bytes_s=0.0)
    with pytest.raises(ParameterError, match="policy"):
        ChannelConfig(policy="lifo")
