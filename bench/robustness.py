"""The docking in real air: the shipped scenario flown by `etmav sitl` in a matrix of worlds
(wind speed and direction, gusts, mass with the autopilot's hover thrust left nominal, drag,
motor lag, motion-capture noise, link delay) over seeds, and the table printed.

    python bench/robustness.py [--set wind|gusts|mass|drag|motor|combo|beyond|still|all]
                               [--only TEXT] [--seeds 1:6] [--repeat N] [--speed 2]
                               [--json FILE]

Per flight and vehicle: docked (exit 0), the final distance and speed, send-on-delta events a
second, the largest divergence from the plan the failsafe saw, the failsafe (if one fired) and
the lowest height above the ground. The requirement per set (exit 1 if any flight misses it):

- ``still``: 0.1 cm, 23-30 events per vehicle;
- ``wind``: 0, 2, 4, 6 m/s from north, east and 45 deg between: within 3 cm and 3 cm/s;
- ``gusts``: 4 m/s with 1 m/s gusts (time constant 2 s): within 5 cm;
- ``mass``: -20, -10, +10, +20 % with MPC_THR_HOVER nominal: within 3 cm;
- ``drag``: linear drag x0.5 and x2; ``motor``: motor time constant 0.02 and 0.1 s: within 3 cm;
- ``combo``: 3 m/s + 0.5 m/s gusts + 10 % heavier + motion-capture noise + 20 ms each way:
  within 5 cm;
- ``beyond``: 12 m/s wind: a named failsafe, exit 1, no excursion over 0.5 m from the plan;

every docked flight under 2 send-on-delta events a second per vehicle, and no flight ever
below 0.3 m above the ground. With ``--repeat N`` every flight is flown N times and the table
also says, per world, seed and vehicle, whether the verdict was the same every time and how far
the final error spread.
"""

from __future__ import annotations

import argparse
import collections
import concurrent.futures
import json
import math
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from noise_seeds import MOCAP_NOISE  # noqa: E402 - the motion-capture noise of that bench

from etmav.core.child import exit_on_stop_signals  # noqa: E402
from etmav.core.files import write_text_atomic  # noqa: E402
from etmav.core.ports import reserve_offset  # noqa: E402

#: PX4 SIH's airframe (the simulator's default): mass, drag and motor lag the worlds scale.
NOMINAL_MASS_KG = 1.0
NOMINAL_DRAG_N_S_M = 1.0
NOMINAL_HOVER = 0.49
MAX_DELTA_PER_S = 2.0
#: Every flight: never lower than this above the ground (the centre is 5 m up).
MIN_HEIGHT_M = 0.3


@dataclass(frozen=True)
class World:
    """One world of the matrix and what a flight in it must reach."""

    name: str
    world: dict[str, Any]
    tolerance_m: float = 0.03
    faults: dict[str, Any] | None = None
    #: the flight must end in a named failsafe (beyond the envelope)
    must_fail: bool = False
    events: tuple[int, int] | None = None  # send-on-delta + timer events per vehicle, inclusive
    extra: dict[str, Any] = field(default_factory=dict)


def _wind(speed: float, heading_deg: float, gusts: float = 0.0) -> dict[str, Any]:
    h = math.radians(heading_deg)
    mean = [round(speed * math.cos(h), 6), round(speed * math.sin(h), 6), 0.0]
    return {"physics": {"wind": {"mean_ned_m_s": mean, "gust_std_m_s": gusts}}}


def worlds(which: str) -> list[World]:
    """The worlds of one set (``all``: every set)."""
    sets: dict[str, list[World]] = {
        "still": [World("still", {}, tolerance_m=0.001, events=(23, 30))],
        "wind": [
            World(f"wind {s:g} m/s {name}", _wind(s, h))
            for s in (0.0, 2.0, 4.0, 6.0)
            for name, h in (("N", 0.0), ("E", 90.0), ("NE", 45.0))
            if s > 0 or name == "N"
        ],
        "gusts": [World("wind 4 m/s + 1 m/s gusts", _wind(4.0, 0.0, 1.0), tolerance_m=0.05)],
        "mass": [
            World(
                f"mass {f:+.0%}",
                {
                    "airframe": {"mass_kg": NOMINAL_MASS_KG * (1 + f)},
                    "params": {"MPC_THR_HOVER": NOMINAL_HOVER},
                },
            )
            for f in (-0.2, -0.1, 0.1, 0.2)
        ],
        "drag": [
            World(f"drag x{k:g}", {"airframe": {"linear_drag_n_s_m": NOMINAL_DRAG_N_S_M * k}})
            for k in (0.5, 2.0)
        ],
        "motor": [
            World(f"motor tau {t:g} s", {"airframe": {"motor_time_constant_s": t}})
            for t in (0.02, 0.1)
        ],
        "combo": [
            World(
                "3 m/s + 0.5 gusts + 10 % heavy + noise + 20 ms",
                {
                    **_wind(3.0, 0.0, 0.5),
                    "airframe": {"mass_kg": NOMINAL_MASS_KG * 1.1},
                    "params": {"MPC_THR_HOVER": NOMINAL_HOVER},
                },
                tolerance_m=0.05,
                faults={"delay_s": 0.02},
                extra={"noise": MOCAP_NOISE},
            )
        ],
        "beyond": [World("wind 12 m/s (beyond)", _wind(12.0, 0.0), must_fail=True)],
    }
    if which == "all":
        return [w for ws in sets.values() for w in ws]
    if which not in sets:
        raise SystemExit(f"--set: one of {', '.join([*sets, 'all'])}, got {which!r}")
    return sets[which]


def fly(
    w: World, seed: int, speed: float, tmp: Path, config: Path, run: int = 0
) -> list[dict[str, Any]]:
    """One flight (the ``run``-th of its world and seed) in world ``w`` with the scenario
    ``config``; a row per vehicle."""
    scenario = yaml.safe_load(config.read_text())
    scenario["world"] = {k: v for k, v in w.world.items()}
    if "noise" in w.extra:
        scenario.setdefault("world", {}).setdefault("physics", {})["noise"] = dict(w.extra["noise"])
    if w.tolerance_m > 0.03:  # the flight's own verdict at the world's figure
        scenario["scenario"]["tolerance_m"] = scenario["scenario"]["tolerance_m_s"] = w.tolerance_m
    if w.faults is not None:
        scenario["faults"] = {"uplink": dict(w.faults), "downlink": dict(w.faults)}
    tag = "".join(c if c.isalnum() else "_" for c in w.name) + f"_{run}"
    flown = tmp / f"{tag}_{seed}.yaml"
    flown.write_text(yaml.safe_dump(scenario))
    out = tmp / f"{tag}_{seed}"
    with reserve_offset(2) as ports:
        cmd = [sys.executable, "-m", "etmav", "sitl", "--config", str(flown), "--out", str(out)]
        cmd += ["--speed", repr(speed), "--seed", str(seed), "--port-offset", str(ports.offset)]
        proc = subprocess.run([*cmd, "--no-plots"], check=False, cwd=REPO, capture_output=True)
    try:
        summary = json.loads((out / "summary.json").read_text())
    except FileNotFoundError:
        err = proc.stderr.decode(errors="replace").strip().splitlines()[-1:]
        return [{"world": w.name, "seed": seed, "name": "-", "error": " ".join(err)}]
    rows = []
    for v in summary["vehicles"]:
        counts = collections.Counter(e["reason"] for e in v["events"])
        duration = float(scenario["scenario"]["duration_s"])
        details = v.get("details") or {}
        rows.append(
            {
                "world": w.name,
                "seed": seed,
                "name": v["name"],
                "exit_code": v["exit_code"],
                "failsafes": [f"{f['kind']} ({f['phase']})" for f in v["failsafes"]],
                "error_m": v["final_position_error_m"],
                "speed_m_s": v["final_speed_m_s"],
                "events": len(v["events"]),
                "delta_per_s": counts["delta"] / duration,
                "max_divergence_m": details.get("max_divergence_m"),
                "min_height_m": details.get("min_height_m"),
                "max_tilt_deg": v["max_tilt_deg"],
            }
        )
    return rows


def verdict(w: World, row: dict[str, Any]) -> str:  # noqa: PLR0911 - one return per rule
    """'' if the row meets the world's requirement, else what it misses."""
    if "error" in row:
        return row["error"]
    low = row.get("min_height_m")
    if low is not None and low < MIN_HEIGHT_M:
        return f"{low:.2f} m above the ground"
    if w.must_fail:
        if row["exit_code"] != 1 or not row["failsafes"]:
            return "no failsafe"
        div = row.get("max_divergence_m")
        return f"excursion {div:.2f} m" if div is not None and div > 0.5 else ""
    if row["exit_code"] != 0:
        return f"exit {row['exit_code']} {' '.join(row['failsafes'])}"
    if row["error_m"] > w.tolerance_m or row["speed_m_s"] > w.tolerance_m:
        return f"{row['error_m'] * 100:.1f} cm {row['speed_m_s'] * 100:.1f} cm/s"
    if row["delta_per_s"] >= MAX_DELTA_PER_S:
        return f"{row['delta_per_s']:.1f} delta events/s"
    if w.events is not None and not w.events[0] <= row["events"] <= w.events[1]:
        return f"{row['events']} events"
    return ""


def _seeds(text: str) -> tuple[int, int]:
    """``--seeds FIRST:END`` (END not flown); a bad value ends the script with one line."""
    try:
        a, b = (int(x) for x in text.split(":"))
    except ValueError:
        raise SystemExit(f"--seeds: FIRST:END (END not flown), e.g. 1:6; got {text!r}") from None
    return a, b


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--set", default="all", help="the worlds: a set's name or all")
    ap.add_argument("--seeds", default="1:6", help="A:B, seeds A..B-1 (default 1:6)")
    ap.add_argument(
        "--jobs",
        type=int,
        default=1,
        help="flights at a time (default 1: each flight is four processes, and on a 2-core "
        "machine two flights at once starve each other enough to change verdicts)",
    )
    ap.add_argument("--only", default="", help="only the worlds whose name contains this")
    ap.add_argument(
        "--repeat", type=int, default=1, help="fly each world and seed this many times (>= 1)"
    )
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument(
        "--json",
        type=Path,
        default=None,
        help="write the rows here, after every flight (an interrupted run keeps what it flew)",
    )
    ap.add_argument(
        "--config",
        type=Path,
        default=REPO / "configs" / "docking.yaml",
        help="the scenario flown in every world (default: configs/docking.yaml)",
    )
    args = ap.parse_args()
    a, b = _seeds(args.seeds)
    if args.repeat < 1:
        raise SystemExit(f"--repeat: at least 1, got {args.repeat}")
    ws = [w for w in worlds(args.set) if args.only in w.name]
    if not ws:
        raise SystemExit(f"--only: no world of set {args.set!r} has {args.only!r} in its name")
    runs = [(w, s, k) for w in ws for s in range(a, b) for k in range(args.repeat)]
    rows: list[tuple[World, dict[str, Any]]] = []
    print(f"{len(runs)} flights, {args.jobs} at a time", file=sys.stderr)
    with (
        tempfile.TemporaryDirectory(prefix="etmav-robust-") as tmp,
        concurrent.futures.ThreadPoolExecutor(args.jobs) as pool,
    ):
        futs = {
            pool.submit(fly, w, s, args.speed, Path(tmp), args.config, k): (w, s)
            for w, s, k in runs
        }
        for k, fut in enumerate(concurrent.futures.as_completed(futs), 1):
            w, s = futs[fut]
            flown = fut.result()
            rows += [(w, row) for row in flown]
            _save(args.json, [r for _, r in rows], k, len(runs))
            for row in flown:
                miss = verdict(w, row)
                print(
                    f"[{k}/{len(runs)}] {w.name:46s} seed {s:2d} {row['name']:6s} "
                    + (
                        f"{row['error_m'] * 100:6.2f} cm {row['speed_m_s'] * 100:5.2f} cm/s "
                        f"{row['events']:3d} ev {row['delta_per_s']:4.2f} d/s "
                        f"div {row['max_divergence_m'] or 0:5.2f} m "
                        if "error" not in row
                        else ""
                    )
                    + ("ok" if not miss else f"MISS: {miss}"),
                    flush=True,
                )
    misses = [(w, r) for w, r in rows if verdict(w, r)]
    print(f"\n{len(rows) - len(misses)} of {len(rows)} vehicle-flights meet their figure")
    by_world: dict[str, list[dict[str, Any]]] = collections.defaultdict(list)
    for w, r in rows:
        by_world[w.name].append(r)
    print(f"{'world':46s} {'met':>7s} {'worst cm':>9s} {'delta/s':>8s}")
    for w in ws:
        rs = [r for r in by_world[w.name] if "error" not in r]
        met = sum(1 for r in by_world[w.name] if not verdict(w, r))
        worst = max((r["error_m"] for r in rs), default=math.nan) * 100
        dps = max((r["delta_per_s"] for r in rs), default=math.nan)
        print(f"{w.name:46s} {met:3d}/{len(by_world[w.name]):<3d} {worst:9.2f} {dps:8.2f}")
    if args.repeat > 1:
        print(f"\nthe same flight {args.repeat} times: verdicts, final error (min-max cm)")
        same: dict[tuple[str, int, str], list[dict[str, Any]]] = collections.defaultdict(list)
        for w, r in rows:
            same[(w.name, r["seed"], r["name"])].append(r)
        for (name, seed, vehicle), rs in same.items():
            w = next(x for x in ws if x.name == name)
            met = sum(1 for r in rs if not verdict(w, r))
            errs = [r["error_m"] * 100 for r in rs if "error" not in r]
            agree = "same" if met in (0, len(rs)) else "DIFFERS"
            spread = f"{min(errs):.2f}-{max(errs):.2f}" if errs else "-"
            print(f"{name:46s} seed {seed:2d} {vehicle:6s} {met}/{len(rs)} met {agree:8s} {spread}")
    return 1 if misses else 0


def _save(path: Path | None, rows: list[dict[str, Any]], flown: int, planned: int) -> None:
    """The rows so far, atomically: ``complete`` once every flight planned is in."""
    if path is not None:
        doc = {"complete": flown == planned, "flights": flown, "planned": planned, "rows": rows}
        write_text_atomic(path, json.dumps(doc, indent=1) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
