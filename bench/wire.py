"""The wire module's paths against pymavlink's, in one run: per-message cost in microseconds and
the ratio to pymavlink on the same machine and data.

    python bench/wire.py [--n 20000]

Paths: the setpoint and three telemetry messages encoded (:func:`etmav.mav.wire.encode_v2` vs
pymavlink's ``MAVLink_message.pack``); the three hot samples decoded (``decode_lean`` vs
pymavlink's ``MAVLink.decode`` of the same frame, and vs ``parse_buffer`` of the datagram, the
path the daemon took before the lean decoder); a 5-frame datagram split; a byte stream framed
(``StreamFramer`` vs pymavlink's ``parse_buffer`` on the same bytes); the checksum (fastcrc vs
pymavlink's ``x25crc``).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402
from pymavlink.generator.mavcrc import x25crc  # noqa: E402

from etmav.mav import wire  # noqa: E402


def per_call_us(fn: Callable[[], object], n: int, repeats: int = 5) -> float:
    """Median over ``repeats`` of the mean cost of ``fn`` over ``n`` calls, in microseconds."""
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        out.append((time.perf_counter() - t0) / n * 1e6)
    return statistics.median(out)


def row(name: str, ours: float, theirs: float) -> None:
    print(f"{name:<44} {ours:8.2f} us  pymavlink {theirs:8.2f} us  {theirs / ours:6.1f}x")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--n", type=int, default=20000, help="calls per measurement")
    n = ap.parse_args().n
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    msgs = {
        "SET_ATTITUDE_TARGET": mav.set_attitude_target_encode(
            1234, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.1, -0.2, 0.01, 0.52
        ),
        "LOCAL_POSITION_NED": mav.local_position_ned_encode(1234, 1.0, -2.0, -5.0, 0.1, 0.2, 0.3),
        "ATTITUDE_QUATERNION": mav.attitude_quaternion_encode(
            1234, 0.99, 0.01, -0.02, 0.1, 0.0, 0.1, 0.2
        ),
        "HIGHRES_IMU": mav.highres_imu_encode(
            1234000, 0.1, 0.2, -9.8, 0.01, 0.02, 0.03, 0, 0, 0, 0, 0, 0, 0, 0
        ),
    }
    print(f"etmav.mav.wire against pymavlink, {n} calls each (median of 5)")
    for name, msg in msgs.items():
        s = wire.spec(name)
        values = tuple(s.values({f: getattr(msg, f) for f in s.fields}))
        ours = per_call_us(lambda s=s, v=values: wire.encode_v2(s, v, 7, 1, 1), n)
        theirs = per_call_us(lambda m=msg: m.pack(mav), n)
        row(f"encode {name}", ours, theirs)
    frames = {name: bytes(m.pack(mav)) for name, m in msgs.items()}
    rx = mavlink2.MAVLink(None)
    for name in ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU"):
        f = frames[name]
        ours = per_call_us(lambda f=f: wire.decode_lean(f), n)
        row(f"decode {name} (vs decode)", ours, per_call_us(lambda f=f: rx.decode(bytearray(f)), n))
        row(
            f"decode {name} (vs parse_buffer)", ours, per_call_us(lambda f=f: rx.parse_buffer(f), n)
        )
    datagram = b"".join(frames.values()) + frames["LOCAL_POSITION_NED"]
    row(
        "split a 5-frame datagram (parse_buffer decodes)",
        per_call_us(lambda: wire.split_datagram(datagram), n),
        per_call_us(lambda: rx.parse_buffer(datagram), n // 4),
    )
    stream = datagram * 200
    framer = wire.StreamFramer()
    ours = per_call_us(lambda: framer.feed(stream), 20) / 1000
    theirs = per_call_us(lambda: rx.parse_buffer(stream), 5, repeats=3) / 1000
    row("frame a byte stream (per frame, 1000 frames)", ours, theirs)
    body = frames["HIGHRES_IMU"][1:-2]
    row(
        "checksum of a 60-byte frame",
        per_call_us(lambda: wire.checksum(body, 93), n),
        per_call_us(lambda: x25crc(body + b"]").crc, n // 4),
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
