"""The PX4 session without sockets: STATUSTEXT chunks reassembled, only the autopilot's frames and
only ACKs meant for us heard, YAML 1.2 numbers in the configs."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from etmav.core.config_reader import parse_yaml
from etmav.mav.session import Px4Session, custom_mode_of

RX = mavlink.MAVLink(None)


def _from(sysid: int, compid: int, build: Any) -> Any:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return RX.decode(bytearray(build(mav).pack(mav)))


def _session() -> tuple[Px4Session, list[Any]]:
    sent: list[Any] = []
    s = Px4Session(mavlink.MAVLink(None, srcSystem=245, srcComponent=191), sent.append)
    hold = custom_mode_of("HOLD")
    s.on_message(_from(1, 1, lambda m: m.heartbeat_encode(2, 12, 157, hold, 4)), 0.0)
    assert s.vehicle is not None
    return s, sent


def test_long_statustexts_are_reassembled_from_their_chunks() -> None:
    s, _ = _session()
    text = "Preflight Fail: " + "x" * 70 + " end"  # 90 bytes: two chunks of id 7
    chunks = [text[:50].encode(), text[50:].encode()]
    for k, c in enumerate(chunks):
        s.on_message(_from(1, 1, lambda m, c=c, k=k: m.statustext_encode(3, c, 7, k)), 1.0)
    short = b"Takeoff detected"
    s.on_message(_from(1, 1, lambda m: m.statustext_encode(6, short, 0, 0)), 1.1)
    assert [t for _, _, t in s.statustexts] == [text, "Takeoff detected"]


def test_only_the_autopilot_component_and_acks_for_us_count() -> None:
    s, _ = _session()
    cmd = s.set_mode(2.0, "OFFBOARD")
    # a camera of the same system, and an ACK to a ground station behind the same router
    s.on_message(_from(1, 100, lambda m: m.command_ack_encode(176, 0)), 2.1)
    s.on_message(_from(1, 1, lambda m: m.command_ack_encode(176, 0, 0, 0, 255, 190)), 2.2)
    assert cmd.pending
    s.on_message(_from(1, 1, lambda m: m.command_ack_encode(176, 0, 0, 0, 245, 191)), 2.3)
    assert cmd.accepted
    s.on_message(_from(1, 100, lambda m: m.param_value_encode(b"MPC_THR_HOVER", 0.9, 9, 1, 0)), 3.0)
    assert "MPC_THR_HOVER" not in s.params


def test_yaml_reads_exponents_without_a_dot_as_numbers() -> None:
    data = parse_yaml("a: 1e9\nb: -2E-3\nc: +1e3\nd: 1.5\ne: 7\nf: v1e3\n", "test")
    assert data == {"a": 1e9, "b": -0.002, "c": 1000.0, "d": 1.5, "e": 7, "f": "v1e3"}
