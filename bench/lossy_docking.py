"""How often the docking scenario misses its 5 cm / 5 cm/s tolerance with 40 % loss each way: the
flight of ``tests/test_bad_network.py``'s 40 % loss test, flown again and again.

    python bench/lossy_docking.py [--flights 10] [--parallel 2]

That test flies once per suite run, so a change that makes it fail one time in ten passes most
runs. Here, ``--parallel`` flights run at a time (2: as busy as CI's two test workers). Printed:
each flight's exit code and each vehicle's final distance and speed, then how many flights
ended outside the tolerance. Exit 1 if any did. A change to the daemon's loop was reverted on
these figures: with it, 2 of 16 flights ended 7-11 cm off; without it, 0 of 40.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from etmav.core.child import exit_on_stop_signals  # noqa: E402
from tests.test_bad_network import both_ways, fly  # noqa: E402

TOLERANCE = {"tolerance_m": 0.05, "tolerance_m_s": 0.05}


def one_flight(_: int) -> tuple[int, list[tuple[str, float, float]]]:
    with tempfile.TemporaryDirectory() as tmp:
        code, summary = fly(Path(tmp), 1, faults=both_ways(loss=0.4), scenario=TOLERANCE)
    vehicles: list[dict[str, Any]] = summary["vehicles"]
    return code, [(v["name"], v["final_position_error_m"], v["final_speed_m_s"]) for v in vehicles]


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--flights", type=int, default=10, help="flights in all")
    ap.add_argument("--parallel", type=int, default=2, help="flights at a time")
    args = ap.parse_args()
    missed = 0
    with ThreadPoolExecutor(max_workers=args.parallel) as pool:
        for k, (code, vehicles) in enumerate(pool.map(one_flight, range(args.flights)), 1):
            missed += code != 0
            shown = "  ".join(f"{n} {p * 100:.2f} cm {s * 100:.2f} cm/s" for n, p, s in vehicles)
            print(f"flight {k}: exit {code}  {shown}", flush=True)
    print(f"{missed} of {args.flights} flights ended outside 5 cm / 5 cm/s")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
