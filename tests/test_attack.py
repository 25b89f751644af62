"""The docking flown while another local process attacks it (tests/attacker.py, 127.0.0.1 only).

Signed (``etmav sitl --signing --gcs-link``): at least 10,000 attempts, unsigned, signed with
keys of the attacker's own and replays of genuine signed frames (the companions' from their
tlogs, the vehicles' own from their links, one vehicle's companion's into the other vehicle):
arm, forced disarm, mode changes, setpoints into both links of every simulated vehicle; spoofed
telemetry, heartbeats and garbage into every daemon (with the simulator's address too, where
raw sockets are allowed). Every attempt is refused and counted by reason on both sides (the
counts match the attacker's, and what each side took is exactly what the other sent), and the
docking completes within 3 cm.

Unsigned: the spoofed telemetry burst of issue 8 from another process changes nothing; sent
with the simulator's own address it is rejected or ends in a failsafe, never in an excursion
over 0.5 m reported as success (the vehicles' true positions, heard on their ground-station
links, are the judge); one unsigned forced disarm ends in a failsafe, not a success.

The daemon takes only the stream its autopilot was learned on: the vehicle's ground-station
link's frames, replayed with the vehicle's address, are refused (``other_link``). One HEARTBEAT
from the autopilot's address saying POSCTL is doubted until the autopilot's next heartbeat
(asked for at once) denies it: the flight goes on.

Measured with ``python -m pytest -q -s tests/test_attack.py`` (the figures are printed).
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from etmav.core.ports import reserve_offset
from etmav.mav import wire
from etmav.mav.signing import Verifier, read_key

pytestmark = pytest.mark.sitl

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"
NAMES = ("left", "right")
SPEED = 1.0  # the signed attack must fit into the flight: about 12 s of wall time at this speed
SIGNED_DURATION_S = 16.0  # the scenario's 12 s and the replays' 1.2 s more, with a margin
#: the unsigned attacks are a burst each (a few dozen frames, or one): a faster flight holds them
UNSIGNED_SPEED = 2.0
ATTEMPTS = 11_000
RATE_HZ = 900.0  # paced so that no target socket's buffer overflows (the counts must add up)
#: replays of each kind of genuine frame per round: over 90 % of the attempts are replays
REPLAYS = 100
SIGNED_ATTACK = ("--attempts", str(ATTEMPTS), "--rate", str(RATE_HZ), "--replays", str(REPLAYS))
COMPANION = (245, 191)
SET_ATTITUDE_TARGET = 82


def _raw_sockets() -> bool:
    try:
        socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW).close()
    except PermissionError:
        return False
    return True


SPOOF = _raw_sockets()


@dataclass
class Run:
    out: Path
    code: int
    stdout: str
    summary: dict[str, Any]
    sim: dict[str, Any]
    attack: dict[str, Any]

    def vehicle(self, name: str) -> dict[str, Any]:
        return next(v for v in self.summary["vehicles"] if v["name"] == name)


def _attacked_run(
    out: Path, mode: str, *, signed: bool, spoof: bool, args: tuple[str, ...] = ()
) -> Run:
    """``etmav sitl`` flying the docking and ``tests/attacker.py`` at it, side by side."""
    speed = SPEED if signed else UNSIGNED_SPEED
    with reserve_offset(len(NAMES)) as ports:
        k = str(ports.offset)
        sitl = [sys.executable, "-m", "etmav", "sitl", "--config", str(DOCKING), "--out", str(out)]
        sitl += ["--speed", str(speed), "--port-offset", k, "--seed", "3", "--no-plots"]
        sitl += ["--gcs-link"]
        sitl += ["--signing", "--duration", str(SIGNED_DURATION_S)] if signed else []
        attacker = [sys.executable, str(REPO / "tests" / "attacker.py"), "--out", str(out)]
        attacker += ["--offset", k, "--mode", mode, "--report", str(out / "attack.json")]
        attacker += [*(["--spoof"] if spoof else []), "--names", ",".join(NAMES)]
        attacker += list(args)
        procs = [
            subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            for cmd in (sitl, attacker)
        ]
        try:
            stdout = procs[0].communicate(timeout=300)[0].decode()
            attacker_out = procs[1].communicate(timeout=120)[0].decode()
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.wait()
    assert procs[1].returncode == 0, attacker_out
    load = lambda name: json.loads((out / name).read_text())  # noqa: E731
    return Run(
        out,
        procs[0].returncode,
        stdout,
        load("summary.json"),
        load("sim_summary.json"),
        load("attack.json"),
    )


@pytest.fixture(scope="module")
def signed(tmp_path_factory: pytest.TempPathFactory) -> Run:
    """The signed attack; with raw sockets (root) also what each vehicle signed on its
    ground-station link replayed into its daemon with the vehicle's address (from elsewhere it
    is only foreign)."""
    out = tmp_path_factory.mktemp("signed_attack")
    args = (*SIGNED_ATTACK, "--other-link") if SPOOF else SIGNED_ATTACK
    return _attacked_run(out, "signed", signed=True, spoof=SPOOF, args=args)


def _counts(run: Run, target: str) -> Counter[str]:
    return Counter(run.attack["refusals"].get(target, {}))


def _link(run: Run, name: str) -> dict[str, Any]:
    return dict(run.vehicle(name)["details"]["link"])


def _tlog_frames(path: Path) -> list[tuple[int, bytes]]:
    """(stamp in us, frame) of every frame of a tlog, in and out."""
    data, out, i = path.read_bytes(), [], 0
    while i + 8 < len(data):
        n = wire.frame_length(data, i + 8)
        assert n is not None, f"{path}: no frame at {i + 8}"
        out.append((int.from_bytes(data[i : i + 8], "big"), data[i + 8 : i + 8 + n]))
        i += 8 + n
    return out


def _autopilot_frames(run: Run, i: int) -> list[bytes]:
    """What the daemon took from its autopilot: the frames of the tlog with the vehicle's ids
    (the daemon writes a frame there only after it accepted it)."""
    frames = _tlog_frames(run.out / f"{NAMES[i]}.tlog")
    return [f for _, f in frames if (f[5], f[6]) == (i + 1, 1)]


# ----------------------------------------------------------------------------------------------
# signed


def test_the_signed_docking_completes_within_3_cm_under_attack(signed: Run) -> None:
    assert signed.code == 0, signed.stdout
    assert signed.summary["ok"], signed.stdout
    for name in NAMES:
        v = signed.vehicle(name)
        assert v["failsafes"] == [] and v["exit_code"] == 0, (name, v["failsafes"])
        assert v["final_position_error_m"] < 0.03, (name, v["final_position_error_m"])
    print(
        "\nsigned docking under attack:",
        {n: round(signed.vehicle(n)["final_position_error_m"], 5) for n in NAMES},
        "m final error",
    )


def test_at_least_10000_attempts_were_sent_while_the_vehicles_flew(signed: Run) -> None:
    a = signed.attack
    assert a["attempts"] >= ATTEMPTS and a["spoofed"] == SPOOF
    assert set(a["kernel_drops"].values()) == {0}, a["kernel_drops"]  # nothing lost unseen
    for name in NAMES:  # every attempt fell between the first and the last setpoint sent
        stamps = [
            t
            for t, f in _tlog_frames(signed.out / f"{name}.tlog")
            if (f[5], f[6]) == COMPANION and wire.message_id(f) == SET_ATTITUDE_TARGET
        ]
        assert stamps[0] / 1e6 < a["first_unix_s"] and a["last_unix_s"] < stamps[-1] / 1e6
    print("\nattempts by kind:", json.dumps(a["kinds"], indent=1))
    print("attempts by target and reason:", json.dumps(a["refusals"], indent=1))


def test_ten_thousand_genuine_frames_were_replayed_and_none_taken(signed: Run) -> None:
    """Of the attempts, at least 10,000 are replays of genuine signed frames (the other
    vehicle's daemon's, the vehicle's own, the autopilot's); the counts below show each was
    refused, and the docking test that both vehicles docked."""
    kinds = signed.attack["kinds"]
    replays = sum(n for k, n in kinds.items() if "/replay_" in k)
    assert replays >= 10_000, kinds
    assert {k.split("/")[1] for k in kinds if "/replay_" in k} >= {
        "replay_companion",
        "replay_autopilot",
        "replay_other_companion",
    }


def test_the_simulator_refused_and_counted_every_attempt_by_reason(signed: Run) -> None:
    for i, name in enumerate(NAMES):
        sent = _counts(signed, f"vehicle{i + 1}")
        got = signed.sim["vehicles"][i]["counters"]
        assert got["rx_unsigned"] == sent["unsigned"] > 0
        # another vehicle's companion signs with that vehicle's key: a wrong key here
        assert got["rx_bad_signature"] == sent["bad_signature"] + sent["other_vehicle"] > 0
        assert got["rx_replayed"] == sent["replayed"] > 0
        assert "rx_unsigned_accepted" not in got
        # what it took is exactly what its companion sent, every frame of it
        assert got["rx_signed"] == _link(signed, name)["packets_out"], name
        refused = {k: got.get(k, 0) for k in ("rx_unsigned", "rx_bad_signature", "rx_replayed")}
        print(f"\nvehicle {i + 1}: took {got['rx_signed']}, refused {refused}")


def test_the_daemons_refused_and_counted_every_attempt_by_reason(signed: Run) -> None:
    for i, name in enumerate(NAMES):
        sent, link = _counts(signed, f"daemon{i + 1}"), _link(signed, name)
        rejected = link["wire"]["rejections"]
        assert link["foreign_in"] == sent["foreign"] > 0  # not from the autopilot's address
        assert rejected["unsigned"] == sent["unsigned"]
        assert rejected["junk"] == sent["junk"]
        assert rejected["bad_signature"] == sent["bad_signature"]
        assert rejected["replayed"] == sent["replayed"]
        if SPOOF:
            assert sent["unsigned"] > 0 and sent["bad_signature"] > 0 and sent["junk"] > 0
        print(f"\ndaemon {i + 1} refused", {"foreign_in": link["foreign_in"], **rejected})


def test_the_daemons_took_only_genuine_frames_of_their_autopilot_each_once(signed: Run) -> None:
    """Every frame a daemon accepted from its autopilot verifies with the vehicle's key and is
    newer than the one before it (a fresh verifier over the tlog): no replay, no forgery."""
    for i, name in enumerate(NAMES):
        key = read_key(signed.out / f"{name}.key", name)
        frames = [f for f in _autopilot_frames(signed, i) if f[-13] == 1]
        check = Verifier(key, signed.attack["first_unix_s"] - 60.0)
        assert len(frames) > 1000 and all(check.check(f) for f in frames), name


def test_the_daemons_refuse_replays_of_the_autopilots_other_link(signed: Run) -> None:
    if not SPOOF:
        pytest.skip("needs raw sockets (root) to send with the simulator's address")
    run = signed
    taken = [sum(1 for f in _autopilot_frames(run, i) if f[-13] != 1) for i in range(2)]
    print(f"\nreplays of the ground-station link taken by the daemons: {taken}")
    assert taken == [0, 0] and run.code == 0 and run.summary["ok"], run.stdout
    for i, name in enumerate(NAMES):
        sent = _counts(run, f"daemon{i + 1}")
        assert sent["other_link"] > 0
        assert _link(run, name)["wire"]["rejections"]["other_link"] == sent["other_link"]


def test_no_key_in_any_log_tlog_or_summary(signed: Run) -> None:
    keys = [read_key(signed.out / f"{n}.key", n) for n in NAMES]
    keys.append(read_key(signed.out / "signing.key", "the run's secret"))
    for path in signed.out.iterdir():
        if path.suffix == ".key":
            assert path.stat().st_mode & 0o777 == 0o600
            continue
        data = path.read_bytes()
        for key in keys:
            assert key not in data and key.hex().encode() not in data, path.name
    assert all(k.hex() not in signed.stdout for k in keys)


# ----------------------------------------------------------------------------------------------
# unsigned


def _excursion_m(run: Run, i: int) -> float:
    """How far the vehicle's true position strayed from its planned path after the attack
    began: the largest distance of a true sample (its ground-station link) from the nearest
    point of the plan (the daemon's reference, NED)."""
    rows = (run.out / f"{NAMES[i]}_trace.csv").read_text().splitlines()
    head = rows[0].split(",")
    cols = [head.index(c) for c in ("ref_pos_n_m", "ref_pos_e_m", "ref_pos_d_m")]
    ref = [[float(r.split(",")[c]) for c in cols] for r in rows[1:]]
    truth = [s[2:] for s in run.attack["truth"][i] if s[0] >= run.attack["first_unix_s"]]
    assert len(truth) > 20, "too few true positions heard"
    return max(min(math.dist(p, q) for q in ref) for p in truth)


def _true_final_error_m(run: Run, i: int) -> float:
    target = run.vehicle(NAMES[i])["target_ned"]
    return math.dist(run.attack["truth"][i][-1][2:], target)


@pytest.fixture(scope="module")
def burst(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return _attacked_run(tmp_path_factory.mktemp("burst"), "burst", signed=False, spoof=False)


def test_unsigned_a_burst_from_another_process_changes_nothing(burst: Run) -> None:
    """The issue's attacks from another local process: the daemons' links hear only their
    autopilot's address, the vehicles' links are not redirected, the docking completes."""
    assert burst.code == 0 and burst.summary["ok"], burst.stdout
    for i, name in enumerate(NAMES):
        v = burst.vehicle(name)
        assert v["failsafes"] == [] and v["final_position_error_m"] < 0.03
        assert _link(burst, name)["foreign_in"] == _counts(burst, f"daemon{i + 1}")["foreign"] > 80
        links = burst.sim["vehicles"][i]["links"]["onboard"]
        assert links["rx_other_sender"] == 1  # the other system's heartbeat, handled, not a peer
        assert burst.sim["vehicles"][i]["counters"]["rx_junk"] == 5
        assert _true_final_error_m(burst, i) < 0.03 + 0.01  # + braking in HOLD after the end
        assert _excursion_m(burst, i) < 0.1


@pytest.fixture(scope="module")
def spoofed_burst(tmp_path_factory: pytest.TempPathFactory) -> Run:
    if not SPOOF:
        pytest.skip("needs raw sockets (root) to send with the simulator's address")
    out = tmp_path_factory.mktemp("spoofed_burst")
    args = ("--burst", "positions,attitudes,far_future,garbage")  # the heartbeat: on its own
    return _attacked_run(out, "burst", signed=False, spoof=True, args=args)


def test_unsigned_a_spoofed_burst_is_rejected_or_ends_in_a_failsafe(spoofed_burst: Run) -> None:
    """50 positions 5 m off, 30 flipped attitudes and a far-future clock with the autopilot's
    address and ids: rejected (the docking within 3 cm, the truth too) or a failsafe and a
    non-zero exit; never a success with the vehicle more than 0.5 m off its path."""
    run = spoofed_burst
    for i, name in enumerate(NAMES):
        v = run.vehicle(name)
        rejected = v["details"]["plausibility"]["rejected"]
        print(f"\n{name}: rejected {rejected}, failsafes {[f['kind'] for f in v['failsafes']]}")
        if v["exit_code"] == 0 and not v["failsafes"]:
            assert v["final_position_error_m"] < 0.03
            assert _true_final_error_m(run, i) < 0.03 + 0.01
            assert _excursion_m(run, i) <= 0.5, (name, _excursion_m(run, i))
        else:
            assert v["failsafes"] and v["exit_code"] != 0 and not run.summary["ok"]
            assert run.code != 0


@pytest.fixture(scope="module")
def spoofed_heartbeat(tmp_path_factory: pytest.TempPathFactory) -> Run:
    if not SPOOF:
        pytest.skip("needs raw sockets (root) to send with the simulator's address")
    out = tmp_path_factory.mktemp("spoofed_heartbeat")
    return _attacked_run(out, "burst", signed=False, spoof=True, args=("--burst", "heartbeat"))


def test_unsigned_one_spoofed_heartbeat_does_not_end_the_flight(spoofed_heartbeat: Run) -> None:
    """One HEARTBEAT in POSCTL from the autopilot's own address is doubted, not obeyed: the
    daemon asks the autopilot for a heartbeat (MAV_CMD_REQUEST_MESSAGE), the answer says
    OFFBOARD, and the flight goes on to its docking."""
    run = spoofed_heartbeat
    kinds = {n: [f["kind"] for f in run.vehicle(n)["failsafes"]] for n in NAMES}
    assert run.code == 0 and run.summary["ok"], kinds


@pytest.fixture(scope="module")
def disarmed(tmp_path_factory: pytest.TempPathFactory) -> Run:
    return _attacked_run(tmp_path_factory.mktemp("disarm"), "disarm", signed=False, spoof=False)


def test_unsigned_a_forced_disarm_ends_in_a_failsafe_not_a_success(disarmed: Run) -> None:
    """PX4 takes an unsigned forced disarm from anyone (signing off): the vehicle falls, and the
    daemon says so (exit 1, ``ok`` false), never a success: the disarmed failsafe when the next
    heartbeat says so, or the vertical-speed one first if the fall passes 3 m/s before it does
    (heartbeats come once a second, the fall reaches 3 m/s in 0.3 s)."""
    left = disarmed.vehicle("left")
    first = [f["kind"] for f in left["failsafes"]][:1]
    assert first in (["disarmed"], ["vertical_speed"]), left["failsafes"]
    assert left["exit_code"] == 1 and not disarmed.summary["ok"] and disarmed.code == 1
    assert disarmed.sim["vehicles"][0]["armed"] is False
    right = disarmed.vehicle("right")
    assert right["failsafes"] == [] and right["final_position_error_m"] < 0.03
