"""MAVLink 2 signing in the simulator, as PX4's mavlink module does it (MAV_SIGN_CFG): every frame
sent on every link signed (byte for byte pymavlink's signature, the link's own id, a growing
timestamp); unsigned, wrongly signed and replayed frames (also on another link, also the
vehicle's own frames sent back) refused, counted and never acted on; PX4's accept-unsigned list
and mode 0 let through; the partner learned only from a signed frame; the key in no repr, no
summary. Through the real endpoint on memory transports: no socket, no process."""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path
from typing import Any

import pytest
from conftest import GCS_COMPID, GCS_SYSID, REPO, pack
from pymavlink.dialects.v20 import common as mavlink2

from etmav.core.config_reader import Reader
from etmav.core.errors import ConfigError
from etmav.mav import wire
from etmav.mav.signing import Signer, Verifier, read_key, sign_with, timestamp, write_key
from sim import cli
from sim.config import SimConfig, parse_config
from sim.mav.link import MemoryTransport
from sim.mav.link_signing import LINK_IDS, SigningConfig
from sim.runtime import VehicleRuntime

KEY = bytes(range(1, 33))
OTHER_KEY = bytes(32)
NAN = math.nan
PEER = ("127.0.0.1", 14540)
WALL = 1.8e9  # the vehicle's wall clock (Unix s), fixed: stamps then grow by one a frame


def _signed(msg: Any, key: bytes = KEY, unix_s: float = WALL, link_id: int = 7) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    sign_with(mav, key, link_id, unix_s)
    return bytes(msg.pack(mav))


def _arm() -> Any:
    return mavlink2.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


def _rates() -> Any:
    return mavlink2.MAVLink_set_attitude_target_message(
        0, 1, 1, 128, [1, 0, 0, 0], 0.1, 0.0, 0.0, 0.6
    )


class Vehicle:
    """A signed vehicle with both links on memory transports."""

    def __init__(self, mode: int = 1) -> None:
        self.transports: dict[str, MemoryTransport] = {}

        def make(lc: Any, index: int) -> MemoryTransport:
            self.transports[lc.name] = MemoryTransport()
            return self.transports[lc.name]

        cfg = SimConfig(signing=SigningConfig(("k.key",), (KEY,), mode))
        self.rt = VehicleRuntime(
            cfg, 0, boot_unix_s=WALL, transport_for=make, wall_time=lambda: WALL
        )
        self.links = {lk.name: lk for lk in self.rt.links}
        self.counters = self.rt.endpoint.counters

    def feed(self, frame: bytes, link: str = "onboard", addr: tuple[str, int] = PEER) -> list[Any]:
        """One datagram in; what the vehicle answered on that link (decoded)."""
        sent = self.transports[link].sent
        sent.clear()
        self.rt.endpoint.handle_datagram(self.links[link], frame, addr, self.rt.time_s)
        return [mavlink2.MAVLink(None).decode(bytearray(d)) for d, _ in sent]

    def frames_sent(self, link: str) -> list[bytes]:
        return [d for d, _ in self.transports[link].sent]


def test_the_signer_writes_pymavlinks_signature_byte_for_byte() -> None:
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    sign_with(mav, KEY, 3, WALL)
    ref = bytes(mav.attitude_encode(1234, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0).pack(mav))
    s = wire.spec("ATTITUDE")
    signer = Signer(KEY, 3, lambda: WALL - 3600.0)  # a clock behind: the stamps count on
    signer.stamp = int.from_bytes(ref[-12:-6], "little") - 1
    unsigned = wire.encode_v2(s, (1234, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0), 0, 1, 1)
    assert signer.sign(unsigned, s.crc_extra) == ref
    assert repr(signer) == "Signer(link_id=3)"
    with pytest.raises(ValueError, match="unsigned"):
        signer.sign(ref, s.crc_extra)


def test_a_signer_never_falls_behind_the_wall_clock_nor_repeats_a_stamp() -> None:
    now = [WALL]
    signer = Signer(KEY, 1, lambda: now[0])
    s = wire.spec("HEARTBEAT")
    frame = wire.encode_v2(s, (2, 12, 29, 0, 3, 3), 0, 1, 1)
    stamps = [int.from_bytes(signer.sign(frame, s.crc_extra)[-12:-6], "little") for _ in range(3)]
    assert stamps == [timestamp(WALL), timestamp(WALL) + 1, timestamp(WALL) + 2]
    now[0] = WALL + 10.0  # a restart with the same key is newer than before it
    again = Signer(KEY, 1, lambda: now[0]).sign(frame, s.crc_extra)
    assert int.from_bytes(again[-12:-6], "little") == timestamp(WALL + 10.0) > stamps[-1]


def test_every_frame_on_every_link_is_signed_with_the_links_id() -> None:
    v = Vehicle()
    v.rt.advance_to(3.0)  # 3 s of streams on both links
    for name, link_id in LINK_IDS.items():
        frames = v.frames_sent(name)
        assert len(frames) > 30, name
        check = Verifier(KEY, WALL)
        assert all(wire.is_signed(f) and f[-13] == link_id for f in frames), name
        assert all(check.check(f) for f in frames), name  # growing stamps: none a replay
        msgs = [mavlink2.MAVLink(None).decode(bytearray(f)) for f in frames]
        assert {m.get_type() for m in msgs} >= {"HEARTBEAT", "ATTITUDE", "SYS_STATUS"}
    assert Verifier(OTHER_KEY, WALL).check(v.frames_sent("onboard")[0]) is False


def test_a_signed_command_is_taken_and_answered_signed() -> None:
    v = Vehicle()
    (ack,) = v.feed(_signed(mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 2, *[0] * 4)))
    assert (ack.get_type(), ack.command, ack.result) == ("COMMAND_ACK", 176, 0)
    assert wire.is_signed(v.frames_sent("onboard")[0])
    assert v.rt.commander.mode.name == "TAKEOFF"
    assert v.counters["rx_signed"] == 1 and v.counters["rx_commands"] == 1


@pytest.mark.parametrize("message", [_arm, _rates], ids=["arm", "setpoint"])
def test_unsigned_wrong_key_and_replayed_frames_are_refused_and_counted(message: Any) -> None:
    v = Vehicle()
    captured = _signed(message(), unix_s=WALL)  # a genuine frame an attacker kept ...
    interval = mavlink2.MAVLink_command_long_message(1, 1, 511, 0, 33, 1e5, *[0] * 5)
    v.feed(_signed(interval, unix_s=WALL + 1.0))  # ... and a newer one of its stream, taken
    taken = dict(v.counters)
    frames = {
        "unsigned": pack(message()),
        "bad_signature": _signed(message(), key=OTHER_KEY, unix_s=WALL + 2.0),
        "replayed": captured,
    }
    for reason, frame in frames.items():
        for _ in range(3):
            assert v.feed(frame) == [], reason  # not answered: nothing acted on it
        assert v.counters[f"rx_{reason}"] == 3, reason
    tampered = bytearray(_signed(message(), unix_s=WALL + 3.0))
    tampered[12] ^= 0x01  # a payload byte: the signature no longer covers it
    assert v.feed(bytes(tampered)) == [] and v.counters["rx_bad_signature"] == 4
    moved = {k: n for k, n in v.counters.items() if taken.get(k) != n}
    assert moved == {"rx_unsigned": 3, "rx_bad_signature": 4, "rx_replayed": 3}
    assert not v.rt.commander.armed and v.rt.commander.mode.name == "HOLD"


def test_a_frame_taken_on_one_link_is_a_replay_on_the_other() -> None:
    v = Vehicle()
    good = _signed(_arm())
    v.feed(good, link="onboard")
    assert v.feed(good, link="gcs") == [] and v.counters["rx_replayed"] == 1


def test_the_vehicles_own_frames_sent_back_are_replays() -> None:
    v = Vehicle()
    v.rt.advance_to(1.0)
    own = v.frames_sent("onboard")[:5]
    for frame in own:
        assert v.feed(frame, link="gcs") == []
    assert v.counters["rx_replayed"] == 5 and "rx_heartbeats" not in v.counters


def test_a_new_stream_older_than_a_minute_is_refused() -> None:
    v = Vehicle()
    assert v.feed(_signed(_arm(), unix_s=WALL - 120.0)) == []
    assert v.counters["rx_replayed"] == 1


def test_px4s_accept_unsigned_list_and_mode_0() -> None:
    v = Vehicle(mode=1)
    radio = mavlink2.MAVLink_radio_status_message(200, 190, 100, 40, 30, 0, 0)
    assert v.feed(pack(radio)) == []
    assert v.counters["rx_unsigned_accepted"] == 1 and v.counters["rx_ignored"] == 1
    optional = Vehicle(mode=0)  # MAV_SIGN_CFG 0: signed out, everything in
    (ack,) = optional.feed(
        pack(mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 2, *[0] * 4))
    )
    assert ack.result == 0 and optional.counters["rx_unsigned_accepted"] == 1
    assert wire.is_signed(optional.frames_sent("onboard")[0])


def test_the_partner_is_learned_only_from_a_signed_frame() -> None:
    v = Vehicle()
    link = v.links["onboard"]
    v.feed(pack(_arm()), addr=("127.0.0.1", 6000))
    v.feed(_signed(_arm(), key=OTHER_KEY), addr=("127.0.0.1", 6001))
    v.feed(
        pack(mavlink2.MAVLink_radio_status_message(1, 1, 1, 1, 1, 0, 0)), addr=("127.0.0.1", 6002)
    )
    assert not link.peer_heard
    v.feed(_signed(_rates()), addr=("127.0.0.1", 40000))
    assert link.peer == ("127.0.0.1", 40000)


def test_network_signing_in_the_config_and_the_key_in_no_repr_or_summary(tmp_path: Path) -> None:
    key_file = tmp_path / "v.key"
    key = write_key(key_file)
    r = Reader({"network": {"signing": {"key_file": str(key_file), "mode": 2}}}, "", "x.yaml")
    cfg = parse_config(r)
    assert cfg.signing is not None and cfg.signing.keys == (key,) and cfg.signing.mode == 2
    assert key.hex() not in repr(cfg) and str(key) not in repr(cfg)
    rt = VehicleRuntime(cfg, 0, boot_unix_s=WALL, transport_for=lambda lc, i: MemoryTransport())
    text = json.dumps(rt.summary())
    assert key.hex() not in text and rt.summary()["signing"] == {
        "mode": 2,
        "keys": 1,
        "link_ids": LINK_IDS,
    }
    key_file.chmod(0o644)
    with pytest.raises(ConfigError, match=r"network\.signing\.key_file: .*readable by others"):
        parse_config(Reader({"network": {"signing": {"key_file": str(key_file)}}}, "", "x"))
    with pytest.raises(ConfigError, match=r"network\.signing\.mode"):
        parse_config(Reader({"network": {"signing": {"key_file": "k", "mode": 3}}}, "", "x"))


def test_the_command_line_key_and_its_errors(tmp_path: Path) -> None:
    key_file = tmp_path / "v.key"
    write_key(key_file)
    parser = cli.argparse.ArgumentParser()
    cli.configure(parser)
    cfg = cli.build_config(parser.parse_args(["--signing-key", str(key_file)]))
    assert cfg.signing is not None and cfg.signing.mode == 1
    with pytest.raises(ConfigError, match="--signing-key"):
        cli.build_config(parser.parse_args(["--signing-key", str(tmp_path / "none")]))


@pytest.mark.sitl
def test_a_signed_simulator_in_two_workers_signs_refuses_and_writes_its_summary(
    sim_process: Any, tmp_path: Path
) -> None:
    key_file, summary = tmp_path / "v.key", tmp_path / "sim.json"
    key = write_key(key_file)
    args = ["--processes", "2", "--signing-key", str(key_file), "--summary", str(summary)]
    sim = sim_process(vehicles=2, speed=2, args=args)
    for i in range(2):
        c = sim.client(sim.onboard_port(i))
        hb = c.wait_heartbeat()
        raw = bytes(hb.get_msgbuf())
        assert hb.get_srcSystem() == i + 1 and Verifier(key, time.time()).check(raw)
        c.command(400, 1, 0)  # arm, unsigned
        mav = c.conn.mav  # MAVLink 2 since the simulator's first frame
        sign_with(mav, key, 2, time.time())
        mav.command_long_send(i + 1, 1, 511, 0, 33, 1e5, 0, 0, 0, 0, 0)  # signed
        ack = c.wait(lambda m: m.get_type() == "COMMAND_ACK", 10.0)  # the first answer
        assert (ack.command, ack.result) == (511, 0) and wire.is_signed(bytes(ack.get_msgbuf()))
    sim.proc.send_signal(signal.SIGTERM)
    assert sim.proc.wait(15) == 0
    text = summary.read_text()
    vehicles = json.loads(text)["vehicles"]
    assert [v["system_id"] for v in vehicles] == [1, 2]
    for v in vehicles:
        assert v["counters"]["rx_unsigned"] == 1 and not v["armed"], v["counters"]
        assert v["counters"]["rx_signed"] >= 1 and v["signing"]["mode"] == 1
    assert key.hex() not in text and key.hex() not in sim.log_text()


def test_one_key_per_vehicle_and_another_vehicles_frames_are_wrongly_signed(
    tmp_path: Path,
) -> None:
    files = [tmp_path / "a.key", tmp_path / "b.key"]
    keys = [write_key(f) for f in files]
    names = [str(f) for f in files]
    data = {"network": {"signing": {"key_file": names}}, "run": {"vehicles": 2}}
    cfg = parse_config(Reader(data, "", "x"))
    assert cfg.signing is not None and cfg.signing.keys == tuple(keys)
    second = VehicleRuntime(cfg, 1, boot_unix_s=WALL, transport_for=lambda lc, i: MemoryTransport())
    ep = second.endpoint
    ep.handle_datagram(second.links[0], _signed(_arm(), key=keys[0]), PEER, 0.0)
    ep.handle_datagram(second.links[0], _signed(_rates(), key=keys[1]), PEER, 0.0)
    assert ep.counters["rx_bad_signature"] == 1 and ep.counters["rx_signed"] == 1
    with pytest.raises(ConfigError, match="2 keys for 3 vehicles"):
        parse_config(Reader({**data, "run": {"vehicles": 3}}, "", "x"))
    parser = cli.argparse.ArgumentParser()
    cli.configure(parser)
    argv = ["--vehicles", "3", "--signing-key", names[0], "--signing-key", names[1]]
    with pytest.raises(ConfigError, match="--signing-key: 2 keys for 3 vehicles"):
        cli.build_config(parser.parse_args(argv))


def test_etmav_sitl_gives_every_vehicle_a_key_of_its_own(tmp_path: Path) -> None:
    """``etmav sitl --signing``: a new secret and, derived from it and the vehicle's name, a key
    per vehicle, mode 0600 (companions that share a key and their ids would be one stream to
    every vehicle); the same with a planner process (it and the plan links hold the secret) or a
    secret given."""
    from etmav.core.scenario import load_scenario
    from etmav.mav.signing import derive_key
    from etmav.tools.sitl_run import SitlOptions, _signing_keys

    scenario = load_scenario(REPO / "configs" / "docking.yaml")
    assert _signing_keys(scenario, tmp_path, SitlOptions()) is None
    for planner in (False, True):
        out = tmp_path / str(planner)
        out.mkdir()
        files = _signing_keys(scenario, out, SitlOptions(signing=True, planner_process=planner))
        assert files is not None and files.secret == str(out / "signing.key")
        assert files.vehicles == [str(out / f"{v.name}.key") for v in scenario.vehicles]
        secret = read_key(files.secret, "secret")
        keys = [read_key(f, "x") for f in files.vehicles]
        assert keys == [derive_key(secret, v.name) for v in scenario.vehicles]
        assert len({*keys, secret}) == 3
        assert all(Path(f).stat().st_mode & 0o777 == 0o600 for f in [*files.vehicles, files.secret])
    given_dir = tmp_path / "given"
    given_dir.mkdir()
    secret_file = str(tmp_path / "False" / "signing.key")
    given = _signing_keys(scenario, given_dir, SitlOptions(signing=True, signing_key=secret_file))
    assert given is not None and given.secret == secret_file
    assert read_key(given.vehicles[0], "x") == read_key(tmp_path / "False" / "left.key", "x")
    with pytest.raises(ConfigError, match="--signing-key"):
        _signing_keys(scenario, tmp_path, SitlOptions(signing=True, signing_key="/nonexistent"))
