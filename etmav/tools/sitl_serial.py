"""``etmav sitl --serial``: the scenario flown over serial lines, as on a vehicle whose companion
is wired to TELEM2: the simulator serves every vehicle's onboard link on a pseudo-terminal of its
own at ``--baud`` (the line's byte rate enforced on what the vehicle sends), optionally with a
share of the bytes corrupted both ways (``--serial-corrupt``), and each daemon opens its line as
it would open ``/dev/ttyACM0``.

Order: the simulator first (it creates the lines and prints where they are), then the daemons;
the vehicle is there before its companion, as on a real one. When the run ends, the simulator
prints each line's counters (frames sent and corrupted, overflows, bytes received and
corrupted), and the summary gets them as ``serial`` next to each daemon's own link counters.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import select
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import yaml

from etmav.core import clock
from etmav.core.child import python_module
from etmav.core.errors import EtmavError, ParameterError, check_number
from etmav.core.files import write_text_atomic
from etmav.core.scenario import Scenario
from etmav.tools.run_children import Children, RunInterrupted, held_signals
from etmav.tools.sitl_run import (
    FLIGHT_MARGIN_S,
    READY_TIMEOUT_S,
    SitlOptions,
    _daemon_command,
    check_sim_config,
    sim_config,
    summarise,
)
from sim.config import world_record

_OPEN = re.compile(r"onboard link of system (\d+) on serial (\S+) at (\d+) baud")
_REPORT = re.compile(r"serial line of system (\d+): (\{.*\})")
#: the line rates the simulator can set on a tty (sim.mav.serial_link.BAUD_RATES)
BAUDS = (57600, 115200, 230400, 460800, 921600)


@dataclass(frozen=True)
class SerialOptions:
    baud: int = 921600
    corrupt: float = 0.0

    def __post_init__(self) -> None:
        if self.baud not in BAUDS:
            raise ParameterError("baud", f"must be one of {BAUDS}, got {self.baud}")
        check_number("corrupt", self.corrupt, ge=0, le=0.5)


def configure_serial(group: argparse._ArgumentGroup) -> None:
    group.add_argument(
        "--serial",
        action="store_true",
        help="each vehicle's onboard link on a serial line (a pseudo-terminal) instead of UDP",
    )
    group.add_argument(
        "--baud",
        type=int,
        default=921600,
        metavar="B",
        help=f"the lines' rate, one of {', '.join(map(str, BAUDS))} (default 921600: TELEM2)",
    )
    group.add_argument(
        "--serial-corrupt",
        type=float,
        default=0.0,
        metavar="P",
        help="corrupt each byte on the lines, both ways, with probability P in [0, 0.5] "
        "(seeded by the scenario's seed)",
    )


def serial_options(args: argparse.Namespace) -> SerialOptions | None:
    """The --serial group's options (None: UDP); ``--baud`` / ``--serial-corrupt`` need it."""
    if not args.serial:
        if args.serial_corrupt or args.baud != SerialOptions.baud:
            raise ParameterError("serial", "--baud and --serial-corrupt need --serial")
        return None
    return SerialOptions(args.baud, args.serial_corrupt)


def fly_serial(
    scenario: Scenario, out: Path, opts: SitlOptions, line: SerialOptions, config_text: str
) -> dict[str, Any]:
    """Fly the scenario over serial lines; the summary of :func:`~etmav.tools.sitl_run.summarise`
    with the lines' counters added (``serial``)."""
    config = out / "scenario.yaml"
    write_text_atomic(config, config_text)
    sim_yaml = out / "sim.yaml"
    cfg = sim_config(scenario, speed=opts.speed, ideal_rates=opts.ideal_rates)
    world = world_record(check_sim_config(cfg, scenario))
    write_text_atomic(sim_yaml, yaml.safe_dump(cfg))
    children = Children(out)
    codes: dict[str, int | None] = {}
    sim_log = open(out / "sim.log", "wb")  # noqa: SIM115 - closed below
    sim = None
    try:
        sim = _start_sim(children, sim_yaml, opts, line, sim_log)
        paths = _read_lines(sim.stdout, len(scenario.vehicles))
        for i, v in enumerate(scenario.vehicles):
            cmd = _daemon_command(v, i, config, out, opts, scenario.seed)
            cmd[cmd.index("--connect") + 1] = f"{paths[i + 1]}:{line.baud}"
            children.start(v.name, cmd)
        budget = (FLIGHT_MARGIN_S + scenario.launch_s + opts.duration_s) / opts.speed + 30.0
        since = clock.MonotonicClock()
        for v in scenario.vehicles:
            codes[v.name] = children.wait(v.name, budget - since.wall())
    except RunInterrupted as exc:
        interrupted: str | None = exc.signal_name
    else:
        interrupted = None
    finally:
        with held_signals() as held:  # a signal now: the stopping goes on, and it is told
            children.stop_all()
            reports = _read_reports(sim.stdout) if sim is not None else {}
            sim_log.close()
    with held_signals() as later:
        children.collect(codes, [v.name for v in scenario.vehicles])
        interrupted = interrupted or held.signal_name or later.signal_name
        summary = summarise(scenario, out, opts, codes, world, interrupted)
    summary["interrupted"] = interrupted or later.signal_name
    summary["serial"] = {"baud": line.baud, "corrupt": line.corrupt, "lines": {}}
    for i, v in enumerate(scenario.vehicles):
        summary["serial"]["lines"][v.name] = reports.get(i + 1)
    return summary


def _start_sim(
    children: Children, sim_yaml: Path, opts: SitlOptions, line: SerialOptions, log: IO[bytes]
) -> subprocess.Popen[bytes]:
    cmd = python_module("sim", "--config", str(sim_yaml), "--no-gcs")
    cmd += ["--log-level", "WARNING", "--port-offset", str(opts.port_offset)]
    cmd += ["--serial", "pty", "--baud", str(line.baud)]
    cmd += ["--serial-corrupt", repr(line.corrupt)] if line.corrupt else []
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=log, env=children.env
    )  # its stdout: the lines' paths now, their counters at the end (a few lines: never full)
    children.procs["sim"] = proc
    return proc


def _read_lines(stdout: IO[bytes] | None, n: int) -> dict[int, str]:
    """The paths of the simulator's ``n`` lines by system id, as it prints them."""
    assert stdout is not None
    paths: dict[int, str] = {}
    since = clock.MonotonicClock()
    fd = stdout.fileno()
    buf = b""
    while len(paths) < n:
        left = READY_TIMEOUT_S - since.wall()
        readable, _, _ = select.select([fd], [], [], max(0.0, left))
        chunk = os.read(fd, 4096) if readable else b""
        if not chunk:
            raise EtmavError(f"the simulator opened {len(paths)} of {n} serial lines (see sim.log)")
        buf += chunk
        for m in _OPEN.finditer(buf.decode(errors="replace")):
            paths[int(m.group(1))] = m.group(2)
    return paths


def _read_reports(stdout: IO[bytes] | None) -> dict[int, dict[str, int]]:
    """The lines' counters the simulator printed when it stopped (it has exited)."""
    if stdout is None:
        return {}
    text = stdout.read().decode(errors="replace")
    stdout.close()
    return {int(m.group(1)): json.loads(m.group(2)) for m in _REPORT.finditer(text)}
