"""The companion daemon's memory over a long flight: RSS growth of `etmav fly` against the in-repo
simulator, sped up.

    python bench/rss.py [--duration 600] [--speed 10] [--json FILE]

Flies the docking scenario's first vehicle for DURATION simulated seconds (default 600: ten
minutes; after the docking the vehicle holds the target in the LQR mode, a timer event per axis
and second, 50 Hz setpoints and telemetry as in the whole flight), reads the daemon's resident set
(VmRSS in /proc/PID/status) every 0.2 s of wall time, and prints the RSS when the scenario starts
(the first ``flying`` in NAME.progress.json), at its end, the growth between them, and the slope
of a least-squares line through the flying samples in MiB per simulated minute. The requirement
(issue 8): less than 10 MB over ten minutes. Exit 1 when the flight or the requirement fails.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from loop_latency import _wait_bound  # noqa: E402 - the latency bench's own wait, beside this file

from etmav.core.child import exit_on_stop_signals  # noqa: E402
from etmav.core.files import write_text_atomic  # noqa: E402
from etmav.core.ports import reserve_offset  # noqa: E402
from etmav.core.scenario import load_scenario  # noqa: E402
from etmav.tools.sitl_run import sim_config  # noqa: E402

#: issue 8's bound on the growth over ten minutes (MB)
LIMIT_MB = 10.0
POLL_S = 0.2
MB = 1e6
MIB = 1024.0 * 1024.0


def rss_bytes(pid: int) -> int | None:
    """The resident set of process ``pid`` (None once it is gone)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _phase(path: Path) -> str | None:
    try:
        return str(json.loads(path.read_text())["phase"])
    except (OSError, ValueError, KeyError):
        return None


def fly(duration_s: float, speed: float, out: Path) -> dict[str, Any]:
    """One long flight; (wall s, RSS bytes, phase) samples and the daemon's exit code."""
    scenario = load_scenario(REPO / "configs" / "docking.yaml")
    one = type(scenario)(**{**scenario.__dict__, "vehicles": scenario.vehicles[:1]})
    name = one.vehicles[0].name
    (out / "sim.yaml").write_text(yaml.safe_dump(sim_config(one, speed=speed, ideal_rates=False)))
    samples: list[tuple[float, int, str | None]] = []
    with reserve_offset(1) as ports:
        port = 14540 + ports.offset
        cmd = [sys.executable, "-m", "etmav", "fly", "--connect", f"udpin:127.0.0.1:{port}"]
        cmd += ["--config", str(REPO / "configs" / "docking.yaml"), "--vehicle", name]
        cmd += ["--out", str(out), "--speed", repr(speed), "--duration", repr(duration_s)]
        cmd += ["--seed", str(one.seed)]
        daemon = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL)
        sim = None
        try:
            _wait_bound(port)
            sim_cmd = [sys.executable, "-m", "sim", "--config", str(out / "sim.yaml"), "--no-gcs"]
            sim_cmd += ["--port-offset", str(ports.offset), "--log-level", "WARNING"]
            sim = subprocess.Popen(sim_cmd, cwd=REPO)
            t0 = time.monotonic()
            budget = 60.0 + (duration_s + 60.0) / speed
            progress = out / f"{name}.progress.json"
            while daemon.poll() is None and time.monotonic() - t0 < budget:
                rss = rss_bytes(daemon.pid)
                if rss is not None:
                    samples.append((time.monotonic() - t0, rss, _phase(progress)))
                time.sleep(POLL_S)
        finally:
            if daemon.poll() is None:
                daemon.terminate()
            code = daemon.wait(30)
            if sim is not None:
                sim.terminate()
                sim.wait(30)
    return {"exit_code": code, "samples": samples}


def figures(samples: list[tuple[float, int, str | None]], speed: float) -> dict[str, float]:
    """RSS at the start and end of the scenario, the growth, the slope per simulated minute."""
    flying = [(t, r) for t, r, ph in samples if ph == "flying"]
    if len(flying) < 2:
        raise RuntimeError("the daemon never flew the scenario: no figure")
    t = np.array([x[0] for x in flying]) * speed / 60.0  # simulated minutes
    r = np.array([x[1] for x in flying], dtype=float)
    slope = float(np.polyfit(t - t[0], r, 1)[0]) / MIB
    return {
        "rss_start_mib": r[0] / MIB,
        "rss_end_mib": r[-1] / MIB,
        "rss_peak_mib": float(r.max()) / MIB,
        "growth_mb": (float(r.max()) - r[0]) / MB,
        "slope_mib_per_min": slope,
        "flying_min": float(t[-1] - t[0]),
    }


def main() -> int:
    exit_on_stop_signals()  # SIGINT, SIGTERM, SIGHUP: every process it started stopped, exit 4
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--duration", type=float, default=600.0, help="simulated seconds of flight")
    ap.add_argument("--speed", type=float, default=10.0, help="simulator and daemon speed factor")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        run = fly(args.duration, args.speed, Path(tmp))
    fig = figures(run["samples"], args.speed)
    print(
        f"daemon RSS over {fig['flying_min']:.1f} simulated min at speed {args.speed:g}: "
        f"{fig['rss_start_mib']:.1f} MiB at the start, {fig['rss_end_mib']:.1f} MiB at the end "
        f"(peak {fig['rss_peak_mib']:.1f}), growth {fig['growth_mb']:.2f} MB "
        f"(limit {LIMIT_MB:g} MB), slope {fig['slope_mib_per_min']:.3f} MiB/min; "
        f"exit code {run['exit_code']}"
    )
    if args.json:
        write_text_atomic(args.json, json.dumps({**fig, "exit_code": run["exit_code"]}) + "\n")
    return 0 if run["exit_code"] == 0 and fig["growth_mb"] < LIMIT_MB else 1


if __name__ == "__main__":
    sys.exit(main())
