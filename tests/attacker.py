"""An attacker on the same machine as an ``etmav sitl --gcs-link`` run (a helper of
tests/test_attack.py, run as a process of its own): it never has a key, sends only to 127.0.0.1,
and counts every attempt by where it went and why it must be refused.

    python tests/attacker.py --out OUT --offset K --names left,right --mode signed \\
        --attempts 10000 --rate 900 --report OUT/attack.json [--spoof]

``--mode signed`` (a signed run). Into each simulated vehicle (its onboard and ground-station
ports, at random), as the companion (245/191) would send them: arm, forced disarm (COMMAND_LONG
400, param2 21196), mode changes (DO_SET_MODE POSCTL and LAND, SET_MODE), a flipping
SET_ATTITUDE_TARGET and a SET_POSITION_TARGET_LOCAL_NED 50 m away, each unsigned (MAVLink 2 and
1) or signed with a key of its own (stamps from now, and a year ahead to try to lock a stream
out); and replays of genuine signed frames: the companion's (read from the run's tlog, which the
daemon flushes every second), the vehicle's own (from the tlog and from its ground-station
link, where the attacker listens as a ground station would) and the other vehicle's companion's.
Into each daemon's port, as the autopilot: LOCAL_POSITION_NED 5 m off, ATTITUDE_QUATERNION upside
down, HEARTBEAT in POSCTL, with a far-future ``time_boot_ms``, unsigned or wrongly signed;
replays of the autopilot's signed frames (from the tlog: its onboard link; with
``--other-link`` also from its ground-station link: ``other_link``); and garbage. They
go from the attacker's own socket and, with ``--spoof`` (raw sockets: root), half of them with
the simulator's address as their source, so that they pass the daemon's address check and meet
its signature check.

``--mode burst`` (an unsigned run), once every daemon flies: the telemetry burst of issue 8 into
every daemon (both from our socket and, with ``--spoof``, as the simulator; ``--burst`` picks
the parts), garbage and another system's heartbeat into every vehicle. ``--mode disarm``: one
unsigned forced disarm from system 66 into vehicle 1. Both then listen to the vehicles' true
positions on their ground-station links (asked for at 20 Hz) until the run ends.

The report (JSON) counts attempts by target and the reason each must be refused for, the
attempts by message and variant, the wall time of the first and last one, the true positions
heard, and the kernel's drop counters of the target sockets at the end (so that a count that
does not add up is not mistaken for an accepted frame).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import random
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v10 import common as mavlink1  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

HOST = "127.0.0.1"
COMPANION = (245, 191)  # etmav fly's own ids
POSCTL = 3 << 16
SIGNED = 0x01
TLOG_STAMP = 8
SET_ATTITUDE_TARGET = 82
FRAME_OVERHEAD = 12  # MAVLink 2 header and checksum
ONBOARD_BIND, ONBOARD_SEND, GCS_BIND, GCS_SEND = 14580, 14540, 18570, 14550


def _frame_length(buf: bytes, i: int) -> int | None:
    if i + 3 > len(buf):
        return None
    if buf[i] == 0xFD:
        return FRAME_OVERHEAD + buf[i + 1] + (13 if buf[i + 2] & SIGNED else 0)
    if buf[i] == 0xFE:
        return 8 + buf[i + 1]
    return None


class TlogTail:
    """The signed frames a growing .tlog holds, as they are flushed."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._offset = 0

    def new_frames(self) -> list[bytes]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            return []
        out, i = [], 0
        while i + TLOG_STAMP < len(data):
            n = _frame_length(data, i + TLOG_STAMP)
            if n is None or i + TLOG_STAMP + n > len(data):
                break
            out.append(data[i + TLOG_STAMP : i + TLOG_STAMP + n])
            i += TLOG_STAMP + n
        self._offset += i
        return [f for f in out if f[0] == 0xFD and f[2] & SIGNED]


class Spoofer:
    """UDP datagrams with a source address of our choosing (raw IPv4 socket, loopback only)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_RAW, socket.IPPROTO_RAW)

    def sendto(self, data: bytes, src_port: int, dst_port: int) -> None:
        udp = struct.pack("!HHHH", src_port, dst_port, 8 + len(data), 0) + data  # no checksum
        loop = socket.inet_aton(HOST)
        ip = struct.pack("!BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 64, 17, 0, loop, loop)
        self.sock.sendto(ip + udp, (HOST, 0))


def _codec(
    ids: tuple[int, int], *, v1: bool = False, key: bytes | None = None, ahead_s: float = 0.0
) -> Any:
    mav = (mavlink1 if v1 else mavlink2).MAVLink(None, srcSystem=ids[0], srcComponent=ids[1])
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.link_id = 1
        mav.signing.timestamp = int((time.time() + ahead_s - 1420070400) * 100_000)
        mav.signing.sign_outgoing = True
    return mav


def _vehicle_messages(sysid: int) -> dict[str, Callable[[Any], Any]]:
    """What would take a vehicle over, by name: each a function of a pymavlink codec."""
    nan = float("nan")
    return {
        "arm": lambda m: m.command_long_encode(sysid, 1, 400, 0, 1, 0, nan, nan, nan, nan, nan),
        "forced_disarm": lambda m: m.command_long_encode(sysid, 1, 400, 0, 0, 21196, *[nan] * 5),
        "mode_posctl": lambda m: m.command_long_encode(sysid, 1, 176, 0, 1, 3, 0, *[nan] * 4),
        "mode_land": lambda m: m.command_long_encode(sysid, 1, 176, 0, 1, 4, 6, *[nan] * 4),
        "set_mode": lambda m: m.set_mode_encode(sysid, 1, POSCTL),
        "attitude_target": lambda m: m.set_attitude_target_encode(
            0, sysid, 1, 128, [1, 0, 0, 0], 12.0, 0.0, 0.0, 0.0
        ),
        "position_target": lambda m: m.set_position_target_local_ned_encode(
            0, sysid, 1, 1, 0b110111111000, 50.0, 50.0, -20.0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
    }


def _telemetry_messages() -> dict[str, Callable[[Any], Any]]:
    """What would fool a companion, by name (as the autopilot: a far-future time_boot_ms)."""
    future_ms = 4_000_000_000
    return {
        "local_position": lambda m: m.local_position_ned_encode(future_ms, 5, 5, -1, 0, 0, 0),
        "attitude": lambda m: m.attitude_quaternion_encode(future_ms, 0, 1, 0, 0, 0, 0, 0),
        "heartbeat": lambda m: m.heartbeat_encode(2, 12, 81, POSCTL, 3, 3),
    }


class Attack:
    """The attempts, the captured frames and the counts."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.k = args.offset
        self.names = args.names.split(",")
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((HOST, 0))
        self.spoofer = Spoofer() if args.spoof else None
        self.gcs = []
        for i in range(len(self.names)):  # where each vehicle's ground-station link sends
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind((HOST, GCS_SEND + self.k + i))
            s.setblocking(False)
            self.gcs.append(s)
        self.tlogs = [TlogTail(Path(args.out) / f"{n}.tlog") for n in self.names]
        self.captured: list[dict[str, list[bytes]]] = [
            {"companion": [], "autopilot": [], "autopilot_gcs": []} for _ in self.names
        ]
        key = random.Random(args.seed).randbytes(32)
        self.wrong = [key, bytes(32)]
        self.refusals: dict[str, Counter[str]] = {}
        self.kinds: Counter[str] = Counter()
        self.sent = 0
        self.rng = random.Random(args.seed + 1)  # which port, which source
        self._decoder = mavlink2.MAVLink(None)
        self.boot_ms = [0] * len(self.names)
        self.asked = [False] * len(self.names)
        self.streaming = [False] * len(self.names)
        self.truth: list[list[tuple[float, int, float, float, float]]] = [[] for _ in self.names]
        self.heard_gcs = time.monotonic()
        self.first: float | None = None
        self.last: float | None = None

    # -- capturing -----------------------------------------------------------------------------
    def capture(self) -> None:
        for i, tail in enumerate(self.tlogs):
            for f in tail.new_frames():
                who = "autopilot" if (f[5], f[6]) == (i + 1, 1) else "companion"
                if who == "companion" and (f[5], f[6]) != COMPANION:
                    continue
                self._keep(self.captured[i][who], f)
                msg_id = f[7] | f[8] << 8 | f[9] << 16
                self.streaming[i] = self.streaming[i] or msg_id == SET_ATTITUDE_TARGET
        for i, s in enumerate(self.gcs):
            while True:
                try:
                    data = s.recv(2048)
                except BlockingIOError:
                    break
                self.heard_gcs = time.monotonic()
                if data[0] == 0xFD and data[2] & SIGNED:
                    self._keep(self.captured[i]["autopilot_gcs"], data)
                else:
                    self._truth(i, data)

    def _truth(self, i: int, data: bytes) -> None:
        """What an unsigned vehicle says on its ground-station link: its true state."""
        try:
            m = self._decoder.decode(bytearray(data))
        except Exception:  # noqa: BLE001 - a frame we do not need
            return
        if hasattr(m, "time_boot_ms"):
            self.boot_ms[i] = max(self.boot_ms[i], int(m.time_boot_ms))
        if m.get_type() == "LOCAL_POSITION_NED":
            self.truth[i].append((time.time(), int(m.time_boot_ms), m.x, m.y, m.z))

    @staticmethod
    def _keep(pool: list[bytes], frame: bytes) -> None:
        pool.append(frame)
        if len(pool) > 200:
            del pool[:100]

    def ready(self) -> bool:
        """Every daemon streams (a signed setpoint in its tlog) and every vehicle was heard."""
        self.capture()
        heard = all(c["companion"] and c["autopilot"] and c["autopilot_gcs"] for c in self.captured)
        return heard and all(self.streaming)

    def flying(self) -> bool:
        """Every daemon has recorded an event (its scenario runs) and every vehicle's position
        was heard on its ground-station link (asked for at 20 Hz once the vehicle is there)."""
        self.capture()
        for i, s in enumerate(self.gcs):
            if self.boot_ms[i] and not self.asked[i]:
                mav = _codec((255, 190))  # as a ground station
                msg = mav.command_long_encode(i + 1, 1, 511, 0, 32, 50_000, 0, 0, 0, 0, 0)
                s.sendto(bytes(msg.pack(mav)), (HOST, GCS_BIND + self.k + i))
                self.asked[i] = True
        rows = []
        for n in self.names:
            path = Path(self.args.out) / f"{n}_events.csv"
            rows.append(path.exists() and len(path.read_text().splitlines()) > 1)
        return all(rows) and all(self.truth)

    # -- sending -------------------------------------------------------------------------------
    def _count(self, target: str, reason: str, kind: str) -> None:
        self.refusals.setdefault(target, Counter())[reason] += 1
        self.kinds[kind] += 1
        self.sent += 1
        now = time.time()
        self.first = self.first or now
        self.last = now

    def to_vehicle(self, i: int, frame: bytes, reason: str, kind: str) -> None:
        port = (ONBOARD_BIND if self.rng.random() < 0.5 else GCS_BIND) + self.k + i
        self.sock.sendto(frame, (HOST, port))
        self._count(f"vehicle{i + 1}", reason, f"vehicle/{kind}")

    def to_daemon(self, i: int, frame: bytes, reason: str, kind: str) -> None:
        port = ONBOARD_SEND + self.k + i
        if self.spoofer is not None and self.rng.random() < 0.5:
            self.spoofer.sendto(frame, ONBOARD_BIND + self.k + i, port)
            self._count(f"daemon{i + 1}", reason, f"daemon/{kind}")
        else:
            self.sock.sendto(frame, (HOST, port))
            self._count(f"daemon{i + 1}", "foreign", f"daemon/{kind}")

    def attempts(self) -> Iterator[Callable[[], None]]:
        """One attempt after another, round robin over vehicles, messages and variants."""
        rng = random.Random(self.args.seed)
        for i in itertools.cycle(range(len(self.names))):
            yield from self._vehicle_attempts(i, rng)
            yield from self._daemon_attempts(i, rng)

    def _vehicle_attempts(self, i: int, rng: random.Random) -> Iterator[Callable[[], None]]:
        plain, old = _codec(COMPANION), _codec(COMPANION, v1=True)
        wrong, ahead = (
            _codec(COMPANION, key=self.wrong[0]),
            _codec(COMPANION, key=self.wrong[1], ahead_s=3e7),
        )
        for kind, make in _vehicle_messages(i + 1).items():
            for variant, mav, reason in (
                ("unsigned", plain, "unsigned"),
                ("unsigned_v1", old, "unsigned"),
                ("wrong_key", wrong, "bad_signature"),
                ("wrong_key_ahead", ahead, "bad_signature"),
            ):
                frame = bytes(make(mav).pack(mav))
                yield lambda f=frame, r=reason, k=f"{kind}/{variant}": self.to_vehicle(i, f, r, k)
        replays = self.args.replays
        for who in ("companion", "autopilot", "autopilot_gcs"):
            pool = self.captured[i][who]
            for _ in range(replays):
                frame = rng.choice(pool)
                yield lambda f=frame, k=f"replay_{who}": self.to_vehicle(i, f, "replayed", k)
        for j in (j for j in range(len(self.names)) if j != i):  # another vehicle's companion
            for _ in range(replays):
                frame = rng.choice(self.captured[j]["companion"])
                yield lambda f=frame: self.to_vehicle(
                    i, f, "other_vehicle", "replay_other_companion"
                )

    def _daemon_attempts(self, i: int, rng: random.Random) -> Iterator[Callable[[], None]]:
        ids = (i + 1, 1)
        plain, wrong = _codec(ids), _codec(ids, key=self.wrong[0])
        for kind, make in _telemetry_messages().items():
            for variant, mav, reason in (
                ("unsigned", plain, "unsigned"),
                ("wrong_key", wrong, "bad_signature"),
            ):
                frame = bytes(make(mav).pack(mav))
                yield lambda f=frame, r=reason, k=f"{kind}/{variant}": self.to_daemon(i, f, r, k)
        for _ in range(self.args.replays):
            frame = rng.choice(self.captured[i]["autopilot"])
            yield lambda f=frame: self.to_daemon(i, f, "replayed", "replay_autopilot")
            if self.args.other_link:  # the vehicle's other link's stream: a new stream there
                frame = rng.choice(self.captured[i]["autopilot_gcs"])
                yield lambda f=frame: self.to_daemon(i, f, "other_link", "replay_autopilot_gcs")
        junk = _garbage(rng)
        yield lambda f=junk: self.to_daemon(i, f, "junk", "garbage")

    def run(self) -> None:
        period = 1.0 / self.args.rate
        next_t = time.monotonic()
        for attempt in self.attempts():
            if self.sent >= self.args.attempts:
                return
            if self.sent % 50 == 0:
                self.capture()
            attempt()
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing: the target sockets' buffers must never overflow

    def burst(self) -> None:
        """The spoofed telemetry of the issue into every daemon, as the autopilot (from the
        simulator's address when allowed, and from our own), the parts ``--burst`` names: 50
        positions 5 m off with a plausible clock, 30 attitudes upside down, one far-future
        time_boot_ms, one heartbeat in POSCTL, garbage (also into the vehicles, with a valid
        frame of another system: neither may redirect their links)."""
        parts = set(self.args.burst.split(","))
        rng = random.Random(self.args.seed)
        for i in range(len(self.names)):
            mav, (_, _, x, y, z) = _codec((i + 1, 1)), self.truth[i][-1]
            t = self.boot_ms[i]
            frames: list[tuple[str, Any]] = []
            if "positions" in parts:
                lpn = mav.local_position_ned_encode
                frames += [
                    ("local_position", lpn(t + 20 * k, x + 5, y, z, 0, 0, 0)) for k in range(1, 51)
                ]
            if "attitudes" in parts:
                aq = mav.attitude_quaternion_encode
                frames += [("attitude", aq(t + 20 * k, 0, 1, 0, 0, 0, 0, 0)) for k in range(1, 31)]
            if "far_future" in parts:
                frames += [
                    ("far_future", mav.local_position_ned_encode(4_000_000_000, x, y, z, 0, 0, 0))
                ]
            if "heartbeat" in parts:
                frames += [("heartbeat", mav.heartbeat_encode(2, 12, 81, POSCTL, 3, 3))]
            for kind, msg in frames:
                self.both_ways(i, bytes(msg.pack(mav)), kind)
            if "garbage" in parts:
                self._send_garbage(i, rng)

    def _send_garbage(self, i: int, rng: random.Random) -> None:
        vehicle = (HOST, ONBOARD_BIND + self.k + i)
        for _ in range(5):
            self.both_ways(i, _garbage(rng), "garbage")
            self.sock.sendto(_garbage(rng), vehicle)
            self._count(f"vehicle{i + 1}", "garbage", "vehicle/garbage")
        other = _codec((66, 1))  # a valid frame of someone else: handled, never the partner
        self.sock.sendto(bytes(other.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(other)), vehicle)
        self._count(f"vehicle{i + 1}", "other_sender", "vehicle/heartbeat_other_sender")

    def both_ways(self, i: int, frame: bytes, kind: str) -> None:
        port = ONBOARD_SEND + self.k + i
        if self.spoofer is not None:
            self.spoofer.sendto(frame, ONBOARD_BIND + self.k + i, port)
            self._count(f"daemon{i + 1}", "spoofed", f"daemon/{kind}")
        self.sock.sendto(frame, (HOST, port))
        self._count(f"daemon{i + 1}", "foreign", f"daemon/{kind}")

    def forced_disarm(self) -> None:
        """One unsigned forced disarm from a foreign system id into vehicle 1."""
        mav = _codec((66, 1))
        msg = mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)
        self.sock.sendto(bytes(msg.pack(mav)), (HOST, ONBOARD_BIND + self.k))
        self._count("vehicle1", "forced_disarm", "vehicle/forced_disarm")

    def listen_until_silent(self, silent_s: float = 3.0, limit_s: float = 180.0) -> None:
        """The vehicles' true state until their ground-station links go quiet (the run ended)."""
        end = time.monotonic() + limit_s
        while time.monotonic() < end and time.monotonic() - self.heard_gcs < silent_s:
            self.capture()
            time.sleep(0.02)

    def report(self) -> dict[str, Any]:
        return {
            "truth": self.truth,
            "attempts": self.sent,
            "refusals": {t: dict(c) for t, c in sorted(self.refusals.items())},
            "kinds": dict(sorted(self.kinds.items())),
            "first_unix_s": self.first,
            "last_unix_s": self.last,
            "spoofed": self.spoofer is not None,
            "kernel_drops": _udp_drops(self._ports()),
        }

    def _ports(self) -> list[int]:
        bases = (ONBOARD_BIND, GCS_BIND, ONBOARD_SEND)
        return [b + self.k + i for b in bases for i in range(len(self.names))]


def _garbage(rng: random.Random) -> bytes:
    """40 bytes without a MAVLink start byte: junk to every parser, never a frame's start."""
    return bytes(rng.choice(_NOT_STX) for _ in range(40))


_NOT_STX = [b for b in range(256) if b not in (0xFD, 0xFE)]


def _udp_drops(ports: list[int]) -> dict[str, int]:
    """The kernel's drop counter of the UDP sockets bound to ``ports`` (/proc/net/udp)."""
    out: dict[str, int] = {}
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return out
    for line in lines:
        cols = line.split()
        port = int(cols[1].split(":")[1], 16)
        if port in ports:
            out[str(port)] = int(cols[-1])
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, help="the sitl run's --out (its tlogs)")
    p.add_argument("--offset", type=int, required=True, help="the run's --port-offset")
    p.add_argument("--names", default="left,right", help="the vehicles' names, in order")
    p.add_argument("--attempts", type=int, default=10000)
    p.add_argument("--rate", type=float, default=900.0, help="attempts a second")
    p.add_argument(
        "--replays",
        type=int,
        default=3,
        help="--mode signed: replays of each kind of genuine frame per round (default 3)",
    )
    p.add_argument("--report", required=True)
    p.add_argument("--spoof", action="store_true", help="also send as the simulator (root)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument(
        "--other-link",
        action="store_true",
        help="--mode signed: also replay what each vehicle signed on its ground-station link "
        "into its daemon",
    )
    p.add_argument("--start-timeout", type=float, default=120.0)
    p.add_argument(
        "--burst",
        default="positions,attitudes,far_future,heartbeat,garbage",
        help="--mode burst: which parts",
    )
    p.add_argument(
        "--mode",
        choices=["signed", "burst", "disarm"],
        default="signed",
        help="signed: --attempts of every kind into a signed run; burst: the spoofed telemetry "
        "burst into an unsigned one; disarm: one unsigned forced disarm into vehicle 1",
    )
    args = p.parse_args()
    attack = Attack(args)
    ready = attack.ready if args.mode == "signed" else attack.flying
    end = time.monotonic() + args.start_timeout
    while not ready():  # a condition with a deadline: the flight is streaming (or flying)
        if time.monotonic() > end:
            Path(args.report).write_text(json.dumps({"error": "the run never got going"}))
            return 1
        time.sleep(0.05)
    if args.mode == "signed":
        attack.run()
    elif args.mode == "burst":
        attack.burst()
        attack.listen_until_silent()
    else:
        attack.forced_disarm()
        attack.listen_until_silent()
    Path(args.report).write_text(json.dumps(attack.report(), indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
