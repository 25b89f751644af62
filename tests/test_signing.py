"""MAVLink 2 signing: key files kept private, signatures checked before a stream moves on (a
forged far-future frame cannot lock a stream out, which pymavlink's own check allows), replays
and wrong keys refused, and a signed link that sends only signed frames and hears only them."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from etmav.core.errors import ConfigError
from etmav.mav import wire
from etmav.mav.link import Link
from etmav.mav.signing import (
    Verifier,
    derive_key,
    follow_clock,
    read_key,
    sign_with,
    timestamp,
    write_key,
)

KEY = bytes(range(32))


def _signer(key: bytes, now: float, sysid: int = 1, link_id: int = 2) -> Any:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    sign_with(mav, key, link_id, now)
    return mav


def _frame(mav: Any, k: int = 0) -> bytes:
    buf = bytes(mav.heartbeat_encode(2, 12, 29, k, 3).pack(mav))
    mav.seq = (mav.seq + 1) % 256
    return buf


def test_a_key_file_is_private_and_its_errors_never_show_the_key(tmp_path: Path) -> None:
    path = tmp_path / "k"
    key = write_key(path)
    assert os.stat(path).st_mode & 0o777 == 0o600 and read_key(path, "--signing-key") == key
    path.chmod(0o644)
    with pytest.raises(ConfigError, match="readable by others") as err:
        read_key(path, "--signing-key")
    assert key.hex() not in str(err.value)
    path.write_text("not hex\n")
    path.chmod(0o600)
    with pytest.raises(ConfigError, match="64 hex digits"):
        read_key(path, "--signing-key")


def test_the_verifier_takes_pymavlinks_signatures_and_refuses_replays_and_other_keys() -> None:
    now = time.time()
    tx, v = _signer(KEY, now), Verifier(KEY, now)
    frames = [_frame(tx, k) for k in range(5)]
    assert all(v.check(f) for f in frames)
    assert not any(v.check(f) for f in frames)  # replayed
    assert v.replayed == 5
    other = _frame(_signer(bytes(32), now))
    tampered = bytearray(_frame(tx))
    tampered[12] ^= 1
    assert not v.check(other) and not v.check(bytes(tampered)) and v.bad == 2
    stale = _frame(_signer(KEY, now - 600.0, sysid=7))  # a new stream ten minutes old
    assert not v.check(stale)


def test_a_forged_far_future_frame_does_not_lock_the_stream_out() -> None:
    now = time.time()
    genuine, v = _signer(KEY, now), Verifier(KEY, now)
    forger = _signer(bytes(32), now + 3600.0 * 24 * 365)  # the same stream, a wrong key
    assert not v.check(_frame(forger))
    assert v.check(_frame(genuine))  # pymavlink's check_signature would refuse this one
    rx = mavlink2.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = genuine.signing.timestamp
    rx.check_signature(bytearray(_frame(forger)), 1, 1)
    assert not rx.check_signature(bytearray(_frame(genuine)), 1, 1)  # why we check ourselves


@pytest.mark.sitl
def test_a_signed_link_sends_signed_and_hears_only_signed_frames() -> None:
    now = time.time()
    link = Link("udpin:127.0.0.1:0", signing=(KEY, 3, now), wanted_ids=frozenset({0}))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.connect(("127.0.0.1", link.local_port))
    ap = _signer(KEY, now)
    unsigned = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    pos = bytes(ap.local_position_ned_encode(1000, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0).pack(ap))
    peer.send(pos)
    peer.send(
        bytes(unsigned.local_position_ned_encode(1001, 9.0, 9.0, 9.0, 0, 0, 0).pack(unsigned))
    )
    peer.send(pos)  # the same signed frame again: a replay
    got = []
    for _ in range(3):
        assert link.wait(2.0)
        got.extend(link.recv_one() or [])
    assert [type(m) for m in got] == [wire.LocalPositionNed] and got[0].x == 1.0
    c = link.counters.wire
    assert c.unsigned == 1 and c.replayed == 1 and c.bad_signature == 0
    link.pin_peer(peer.getsockname())
    spec = wire.spec("SET_ATTITUDE_TARGET")
    link.send_values(spec, (5, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.5, 1, 1, 128))
    data = peer.recv(512)
    assert wire.is_signed(data) and Verifier(KEY, now).check(data)
    decoded = mavlink2.MAVLink(None).decode(bytearray(data))
    assert decoded.get_type() == "SET_ATTITUDE_TARGET" and decoded.thrust == pytest.approx(0.5)
    link.close()
    peer.close()


@pytest.mark.sitl
def test_a_pinned_signed_link_takes_only_its_peers_link_id() -> None:
    """The autopilot's other links sign with other link ids (PX4: one per MAVLink instance):
    their frames, replayed with the autopilot's address, are a stream the daemon never heard
    from its peer and are refused (``other_link``), however fresh."""
    now = time.time()
    link = Link("udpin:127.0.0.1:0", signing=(KEY, 3, now))
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.connect(("127.0.0.1", link.local_port))
    onboard, gcs = _signer(KEY, now, link_id=1), _signer(KEY, now, link_id=0)
    hb = bytes(onboard.heartbeat_encode(2, 12, 0, 0, 4).pack(onboard))
    peer.send(hb)
    assert link.wait(2.0) and len(link.recv_one() or []) == 1
    link.pin_peer(peer.getsockname())
    other = bytes(gcs.heartbeat_encode(2, 12, 0, 0, 4).pack(gcs))
    again = bytes(onboard.heartbeat_encode(2, 12, 0, 0, 4).pack(onboard))
    peer.send(other)
    peer.send(again)
    got = []
    for _ in range(2):
        assert link.wait(2.0)
        got.extend(link.recv_one() or [])
    assert len(got) == 1 and link.counters.wire.other_link == 1
    link.close()
    peer.close()


def _stamp(frame: bytes) -> int:
    return int.from_bytes(frame[-12:-6], "little")


def test_the_signing_timestamp_follows_the_clock_and_never_goes_back() -> None:
    t0 = 1.8e9
    mav = _signer(KEY, t0)
    first = _stamp(_frame(mav))
    follow_clock(mav, t0 + 70.0)  # a minute and more of slow traffic: pymavlink adds 1 a frame
    later = _stamp(_frame(mav))
    assert first == timestamp(t0) and later == timestamp(t0 + 70.0)
    follow_clock(mav, t0)  # a clock stepped back: the stamps still grow
    assert _stamp(_frame(mav)) == later + 1


@pytest.mark.sitl
def test_a_link_quiet_for_a_minute_is_taken_by_an_autopilot_started_again() -> None:
    now = [time.time()]
    link = Link("udpin:127.0.0.1:0", signing=(KEY, 3, now[0]), wall_clock=lambda: now[0])
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    link.pin_peer(peer.getsockname())
    spec = wire.spec("SET_ATTITUDE_TARGET")
    values = (5, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, 0.5, 1, 1, 128)
    link.send_values(spec, values)
    before = peer.recv(512)
    now[0] += 70.0  # the autopilot is restarted 70 s later: its verifier starts at its clock
    link.send_values(spec, values)
    link.send(mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    after, heartbeat = peer.recv(512), peer.recv(512)
    restarted = Verifier(KEY, now[0])
    assert not restarted.check(before)  # over a minute old: a replayer's
    assert restarted.check(after) and restarted.check(heartbeat)
    assert _stamp(heartbeat) > _stamp(after) >= timestamp(now[0])
    link.close()
    peer.close()


def test_derived_keys_are_the_vehicles_own_and_one_opens_no_other_link() -> None:
    left, right = derive_key(KEY, "left"), derive_key(KEY, "right")
    assert left == derive_key(KEY, "left") and len({left, right, KEY}) == 3
    assert derive_key(bytes(32), "left") != left  # the secret matters, not only the name
    now = time.time()
    frames = [_frame(_signer(left, now), k) for k in range(3)]
    at_right = Verifier(right, now)
    assert not any(at_right.check(f) for f in frames) and at_right.bad == 3
    assert all(Verifier(left, now).check(f) for f in frames[:1])
    with pytest.raises(ValueError, match="32 bytes"):
        derive_key(b"short", "left")


def test_keygen_derives_a_vehicles_key_from_the_fleets_secret(tmp_path: Path) -> None:
    import argparse

    from etmav.tools import keygen

    secret = tmp_path / "fleet.secret"
    write_key(secret, KEY)
    args = argparse.Namespace(
        file=str(tmp_path / "left.key"), force=False, secret=str(secret), vehicle="left", plan=False
    )
    assert keygen.run(args) == 0
    assert read_key(tmp_path / "left.key", "k") == derive_key(KEY, "left")
    with pytest.raises(ConfigError, match="exists"):
        keygen.run(args)
    lone = argparse.Namespace(
        file=str(tmp_path / "x.key"), force=False, secret=None, vehicle="x", plan=False
    )
    with pytest.raises(ConfigError, match="--from.*must be given with --vehicle"):
        keygen.run(lone)
    plan = argparse.Namespace(
        file=str(tmp_path / "left.plan.key"),
        force=False,
        secret=str(secret),
        vehicle="left",
        plan=True,
    )
    assert keygen.run(plan) == 0
    assert read_key(tmp_path / "left.plan.key", "k") == derive_key(KEY, "left", role="plan")
    plan_alone = argparse.Namespace(
        file=str(tmp_path / "y.key"), force=False, secret=None, vehicle=None, plan=True
    )
    with pytest.raises(ConfigError, match="--plan.*must be given with --from"):
        keygen.run(plan_alone)


def test_a_vehicles_plan_link_key_is_neither_its_autopilot_key_nor_another_vehicles() -> None:
    keys = {
        (name, role): derive_key(KEY, name, role=role)
        for name in ("left", "right")
        for role in ("vehicle", "plan")
    }
    assert len(set(keys.values()) | {KEY}) == 5
    assert keys["left", "vehicle"] == derive_key(KEY, "left")  # the autopilot link's, as before
    with pytest.raises(ValueError, match="role must be one of vehicle, plan"):
        derive_key(KEY, "left", role="planner")
