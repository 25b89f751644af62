"""What a daemon behind a router hears and ignores, without sockets: other senders' heartbeats
(a ground station, a camera of the vehicle, another vehicle), ACKs addressed to someone else,
and the autopilot's frames before and after it is known; each kind counted and logged once; the
companion's own ids checked (``etmav fly --source-system/--source-component``)."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink

from etmav.core.errors import ConfigError
from etmav.mav.ignored import MAX_KINDS, OVERFLOW_KIND, IgnoredTraffic
from etmav.mav.session import Px4Session, custom_mode_of
from etmav.tools.fly import _check_source

RX = mavlink.MAVLink(None)
HOLD = custom_mode_of("HOLD")


def _from(sysid: int, compid: int, build: Any) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return RX.decode(bytearray(build(mav).pack(mav)))


@pytest.fixture
def heard(caplog: pytest.LogCaptureFixture) -> Iterator[pytest.LogCaptureFixture]:
    """caplog on etmav's loggers, which another library's logging set-up may have disabled
    (dask's dictConfig disables the loggers that exist when it runs)."""
    loggers = [logging.getLogger(n) for n in ("etmav.session", "etmav.fly")]
    was = [lg.disabled for lg in loggers]
    for lg in loggers:
        lg.disabled = False
    yield caplog
    for lg, d in zip(loggers, was, strict=True):
        lg.disabled = d


def _session(target: int | None = None) -> Px4Session:
    return Px4Session(
        mavlink.MAVLink(None, srcSystem=1, srcComponent=191), lambda m: None, target_system=target
    )


def test_others_heartbeats_are_ignored_by_kind_and_the_autopilot_found() -> None:
    s = _session(target=2)
    s.on_message(_from(250, 190, lambda m: m.heartbeat_encode(6, 8, 0, 0, 4)), 0.0)  # a GCS
    s.on_message(_from(2, 100, lambda m: m.heartbeat_encode(30, 8, 0, 0, 4)), 0.1)  # a camera
    s.on_message(_from(2, 1, lambda m: m.heartbeat_encode(2, 12, 157, HOLD, 4)), 0.2)
    s.on_message(_from(1, 1, lambda m: m.heartbeat_encode(2, 12, 29, HOLD, 3)), 0.3)  # not ours
    assert s.vehicle is not None and (s.vehicle.system_id, s.vehicle.component_id) == (2, 1)
    assert s.ignored.counts == {
        "HEARTBEAT from 250/190: MAV_TYPE 6: not a vehicle": 1,
        "HEARTBEAT from 2/100: MAV_TYPE 30: not a vehicle": 1,
        "HEARTBEAT from 1/1: system 1, not the autopilot's 2": 1,
    }


def test_acks_for_others_and_frames_of_others_are_ignored_and_named(
    heard: pytest.LogCaptureFixture,
) -> None:
    caplog = heard
    s = _session()
    s.on_message(_from(1, 1, lambda m: m.heartbeat_encode(2, 12, 157, HOLD, 4)), 0.0)
    cmd = s.set_message_interval(1.0, 32, 50.0)
    with caplog.at_level(logging.INFO, logger="etmav.session"):
        for t in (1.1, 1.2, 1.3):  # the same command id, answered to a ground station
            s.on_message(_from(1, 1, lambda m: m.command_ack_encode(511, 0, 0, 0, 250, 190)), t)
        s.on_message(_from(1, 154, lambda m: m.param_value_encode(b"CAM_X", 1.0, 9, 1, 0)), 1.4)
    assert cmd.pending  # none of them was ours
    s.on_message(_from(1, 1, lambda m: m.command_ack_encode(511, 0, 0, 0, 1, 191)), 1.5)
    assert cmd.accepted
    assert s.ignored.counts == {
        "COMMAND_ACK from 1/1: addressed to 250/190": 3,
        "PARAM_VALUE from 1/154: not the autopilot": 1,
    }
    logged = [r.getMessage() for r in caplog.records if r.getMessage().startswith("ignored")]
    assert logged == [  # each kind once
        "ignored COMMAND_ACK from 1/1: addressed to 250/190 (counted from now on, logged once)",
        "ignored PARAM_VALUE from 1/154: not the autopilot (counted from now on, logged once)",
    ]


def test_before_the_autopilot_is_known_its_frames_are_not_called_ignored() -> None:
    s = _session()
    s.on_message(_from(1, 1, lambda m: m.param_value_encode(b"MPC_THR_HOVER", 0.5, 9, 1, 0)), 0.0)
    assert s.ignored.total == 0


def test_a_flood_of_kinds_is_bounded() -> None:
    ign = IgnoredTraffic(logging.getLogger("test"))
    for k in range(MAX_KINDS + 50):
        ign.note("HEARTBEAT", (k % 256, 190), "forged")
    assert len(ign.counts) == MAX_KINDS + 1 and ign.counts[OVERFLOW_KIND] == 50
    assert ign.total == MAX_KINDS + 50


@pytest.mark.parametrize(
    ("system", "component", "rule"),
    [(0, 191, "1..255"), (256, 191, "1..255"), (1, 1, "the autopilot"), (1, 0, "broadcast")],
)
def test_own_ids_that_would_mislead_are_refused(system: int, component: int, rule: str) -> None:
    with pytest.raises(ConfigError, match=rule):
        _check_source(system, component)


def test_an_id_outside_the_onboard_computers_is_allowed_with_a_warning(
    heard: pytest.LogCaptureFixture,
) -> None:
    caplog = heard
    with caplog.at_level(logging.WARNING, logger="etmav.fly"):
        _check_source(1, 191)
        assert not caplog.records
        _check_source(1, 200)
    assert "not an onboard computer's id" in caplog.records[0].getMessage()
