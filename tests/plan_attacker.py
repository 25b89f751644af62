"""A second process that attacks a planner's plan links over loopback, holding one vehicle's
(left's, system 1) plan-link key:

    python tests/plan_attacker.py PORT KEY_FILE ROUNDS GENUINE_HEX|- [WAIT_S]

Each round sends one frame of each attack: a report as system 2 signed with left's key
(``as_right``), left's own id and key reporting for vehicle 2 (``for_right``), an unsigned report
(``unsigned``), a signed one of system 9 (``stranger``) and GENUINE_HEX again (``replay``; ``-``:
none). With WAIT_S it first waits up to that long for KEY_FILE to appear (a run writes it).
"""

from __future__ import annotations

import socket
import sys
import time
from collections.abc import Callable
from pathlib import Path

from etmav.control.controller import EventReport
from etmav.core.daemon_config import DaemonConfig
from etmav.mav.signing import read_key
from etmav.scheduler.messages import GainBook, PlanLinkCodec, ReportMessage


def main(argv: list[str]) -> int:
    port, key_file, rounds = int(argv[0]), Path(argv[1]), int(argv[2])
    genuine = None if argv[3] == "-" else bytes.fromhex(argv[3])
    end = time.monotonic() + (float(argv[4]) if len(argv) > 4 else 0.0)
    while not key_file.exists() and time.monotonic() < end:
        time.sleep(0.05)
    gains = GainBook.for_controller(DaemonConfig().controller)
    key = read_key(key_file, "key")
    report = EventReport(0, 1.0, (0.5, 0.0, 0.0), "delta")

    def codec(sysid: int, signed: bool = True) -> PlanLinkCodec:
        if not signed:
            return PlanLinkCodec(gains, sysid, 192)
        return PlanLinkCodec(gains, sysid, 192, key=key, link_id=7, now_unix_s=time.time())

    as_right, as_left, unsigned, stranger = codec(2), codec(1), codec(1, False), codec(9)
    frames: list[Callable[[], bytes]] = [
        lambda: as_right.pack(ReportMessage(2, 0, report)),
        lambda: as_left.pack(ReportMessage(2, 0, report)),
        lambda: unsigned.pack(ReportMessage(1, 0, report)),
        lambda: stranger.pack(ReportMessage(9, 0, report)),
    ]
    if genuine is not None:
        frames.append(lambda: genuine)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    for _ in range(rounds):
        for make in frames:
            try:
                s.sendto(make(), ("127.0.0.1", port))
                sent += 1
            except ConnectionRefusedError:  # nobody listening yet (ICMP from an earlier one)
                pass
        time.sleep(0.001)  # paced: the attack is on the keys, not on the socket's buffer
    print(f"sent {sent}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
