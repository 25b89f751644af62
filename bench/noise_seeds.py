"""Issue 8's noise figure over seeds: the docking scenario flown by `etmav sitl` with the sensor
noise of a motion-capture-fed PX4 estimator, one run per seed.

    python bench/noise_seeds.py [--seeds 1:11] [--speed 2] [--json FILE]

Noise (white, the simulator's ``physics.noise``): position 5 mm, velocity 1 cm/s, accelerometer
0.05 m/s^2, gyro 0.002 rad/s. Printed per seed and vehicle: the final distance to the target and
speed as the daemon estimated them, the same from the raw telemetry (the mean of the 10 position
samples before the HOLD that ended the scenario, read from the tlog), send-on-delta events a
second, the largest divergence from the plan in force. The requirement: every vehicle within
3 cm and 3 cm/s, fewer than 2 send-on-delta events a second (exit 1 otherwise). The suite
flies seeds 1 and 2 (tests/test_bad_network.py); this flies 1..10.
"""

from __future__ import annotations

import argparse
import collections
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from pymavlink import mavutil

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from etmav.core.child import exit_on_stop_signals  # noqa: E402
from etmav.core.files import write_text_atomic  # noqa: E402
from etmav.core.ports import reserve_offset  # noqa: E402

MOCAP_NOISE = {
    "pos_std_m": 0.005,
    "vel_std_m_s": 0.01,
    "accel_std_m_s2": 0.05,
    "gyro_std_rad_s": 0.002,
}
TOLERANCE_M = TOLERANCE_M_S = 0.03
MAX_DELTA_PER_S = 2.0


def raw_final(tlog: Path, target: list[float]) -> tuple[float, float]:
    """Distance and speed from the mean of the last 10 position samples before the final HOLD."""
    conn = mavutil.mavlink_connection(str(tlog), dialect="common")
    msgs = []
    while (m := conn.recv_match()) is not None:
        msgs.append(m)
    end = max(i for i, m in enumerate(msgs) if m.get_type() == "COMMAND_LONG" and m.command == 176)
    pos = [m for m in msgs[:end] if m.get_type() == "LOCAL_POSITION_NED"][-10:]
    p = np.mean([[m.x, m.y, m.z] for m in pos], axis=0)
    v = np.mean([[m.vx, m.vy, m.vz] for m in pos], axis=0)
    return float(np.linalg.norm(p - np.asarray(target))), float(np.linalg.norm(v))


def fly(seed: int, speed: float, tmp: Path) -> list[dict[str, Any]]:
    """One run; a row per vehicle."""
    scenario = yaml.safe_load((REPO / "configs" / "docking.yaml").read_text())
    scenario["noise"] = dict(MOCAP_NOISE)
    config = tmp / "noise.yaml"
    config.write_text(yaml.safe_dump(scenario))
    out = tmp / f"seed{seed}"
    with reserve_offset(2) as ports:
        cmd = [sys.executable, "-m", "etmav", "sitl", "--config", str(config), "--out", str(out)]
        cmd += ["--speed", repr(speed), "--seed", str(seed), "--port-offset", str(ports.offset)]
        subprocess.run([*cmd, "--no-plots"], check=False, cwd=REPO, capture_output=True)
    summary = json.loads((out / "summary.json").read_text())
    rows = []
    for v in summary["vehicles"]:
        err, spd = raw_final(out / v["tlog"], v["target_ned"])
        deltas = collections.Counter(e["reason"] for e in v["events"])["delta"]
        rows.append(
            {
                "seed": seed,
                "name": v["name"],
                "exit_code": v["exit_code"],
                "failsafes": [f["kind"] for f in v["failsafes"]],
                "error_m": v["final_position_error_m"],
                "speed_m_s": v["final_speed_m_s"],
                "raw_error_m": err,
                "raw_speed_m_s": spd,
                "delta_per_s": deltas / summary["duration_s"],
                "max_divergence_m": v["details"]["max_divergence_m"],
            }
        )
    return rows


def meets(r: dict[str, Any]) -> bool:
    return bool(
        r["exit_code"] == 0
        and not r["failsafes"]
        and max(r["error_m"], r["raw_error_m"]) < TOLERANCE_M
        and max(r["speed_m_s"], r["raw_speed_m_s"]) < TOLERANCE_M_S
        and r["delta_per_s"] < MAX_DELTA_PER_S
    )


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seeds", default="1:11", help="START:STOP (Python range), default 1:11")
    ap.add_argument("--speed", type=float, default=2.0, help="simulator speed (default 2)")
    ap.add_argument(
        "--json", help="write the rows here, after every flight (an interrupted run keeps them)"
    )
    args = ap.parse_args()
    start, stop = (int(x) for x in args.seeds.split(":"))
    rows: list[dict[str, Any]] = []
    print("seed vehicle  error cm (raw)   speed cm/s (raw)  delta/s  max |p-p*| cm  ok")
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(start, stop):
            flown = fly(seed, args.speed, Path(tmp))
            if args.json:
                doc = {"complete": seed == stop - 1, "seeds_flown": seed - start + 1}
                doc["rows"] = [*rows, *flown]
                write_text_atomic(args.json, json.dumps(doc, indent=1) + "\n")
            for r in flown:
                rows.append(r)
                print(
                    f"{seed:4d} {r['name']:7s} {r['error_m'] * 100:6.2f} "
                    f"({r['raw_error_m'] * 100:5.2f})"
                    f"   {r['speed_m_s'] * 100:6.2f} ({r['raw_speed_m_s'] * 100:5.2f})"
                    f"    {r['delta_per_s']:5.2f}    {r['max_divergence_m'] * 100:6.2f}"
                    f"      {'yes' if meets(r) else 'NO'}",
                    flush=True,
                )
    worst = {k: max(r[k] for r in rows) for k in ("error_m", "raw_error_m", "delta_per_s")}
    print(
        f"worst: {worst['error_m'] * 100:.2f} cm estimated, {worst['raw_error_m'] * 100:.2f} cm "
        f"raw, {worst['delta_per_s']:.2f} delta events/s; "
        f"{sum(meets(r) for r in rows)}/{len(rows)} vehicles meet the requirement"
    )
    return 0 if all(meets(r) for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
