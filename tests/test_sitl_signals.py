"""A run owns its processes: SIGINT, SIGTERM or SIGHUP to `etmav sitl` at any moment (its directory
just claimed, its daemons starting, a vehicle taking off, in the middle of a flight, drawing the
figures after it) stops every process of the run (checked in the process table, by the run's
process group), exits 4 as documented and writes a summary.json that says what happened; before
the command has begun, exit 4 and one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from etmav.core.child import live_processes, python_module
from etmav.core.ports import reserve_offset, udp_port_holder
from tests.conditions import wait_for

pytestmark = pytest.mark.sitl


def _group(pgid: int) -> list[int]:
    """The live processes of process group ``pgid`` (zombies excluded)."""
    return [p for p, _, group in live_processes() if group == pgid]


def _phase(progress: Path) -> str | None:
    """The phase a daemon's progress file says (written whole: etmav.core.files)."""
    try:
        return str(json.loads(progress.read_text())["phase"])
    except FileNotFoundError:
        return None


def _signalled(
    run: subprocess.Popen[bytes], until: Callable[[], None], sig: signal.Signals
) -> tuple[int, bytes, bytes]:
    """``sig`` to ``run`` once ``until`` returns; its exit code and output once every process of
    its group is gone (5 s at most; the group killed whatever happens)."""
    try:
        until()
        run.send_signal(sig)
        code = run.wait(30.0)
        wait_for(lambda: not _group(run.pid), 5.0, "every process of the run gone")
    finally:
        if run.poll() is None or _group(run.pid):
            os.killpg(run.pid, signal.SIGKILL)
        stdout, stderr = run.communicate()
    return code, stdout, stderr


def _wait_flying(out: Path, run: subprocess.Popen[bytes]) -> None:
    """Until left flies; a run that ended or a flight that failed before fails the test at once
    (not after the whole timeout), naming the phase it reached."""
    ended = ("failed", "done")
    wait_for(
        lambda: _phase(out / "left.progress.json") in ("flying", *ended) or run.poll() is not None,
        90.0,
        "left flying",
    )
    phase = _phase(out / "left.progress.json")
    assert phase == "flying" and run.poll() is None, (phase, run.poll())


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_stop_signal_leaves_no_process_and_a_summary(
    sig: signal.Signals, tmp_path: Path, port_offset: int
) -> None:
    out = tmp_path / "out"
    cmd = python_module("etmav", "sitl", "--out", str(out), "--speed", "2", "--no-plots")
    cmd += ["--port-offset", str(port_offset)]
    run = subprocess.Popen(  # its own process group: every process it starts is in it
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )

    def flying() -> None:
        _wait_flying(out, run)
        assert len(_group(run.pid)) >= 4  # sitl, two daemons, the simulator (and its workers)

    code, _, _ = _signalled(run, flying, sig)
    assert code == 4, code
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] == sig.name and summary["ok"] is False
    assert [v["exit_code"] for v in summary["vehicles"]] == [4, 4]  # each daemon's own verdict
    assert not list(out.glob(".*.tmp")) and not list(out.glob("*.tmp"))


def _manifest(out: Path) -> bool:
    return (out / ".etmav-run.json").exists()


def _daemons_starting(out: Path) -> bool:
    return (out / "left.log").exists() and _phase(out / "left.progress.json") is None


def _before_flying(out: Path) -> bool:
    return _phase(out / "left.progress.json") in ("prestream", "arming", "engaging", "launch")


def _plotting(out: Path) -> bool:
    return (out / "summary.json").exists() and not (out / "errors.png").exists()


MOMENTS: dict[str, Callable[[Path], bool]] = {
    "claimed": _manifest,
    "daemons_starting": _daemons_starting,
    "before_flying": _before_flying,
    "plotting": _plotting,
}


@pytest.mark.parametrize(
    ("moment", "sig"),
    [
        ("claimed", signal.SIGHUP),
        ("daemons_starting", signal.SIGINT),
        ("before_flying", signal.SIGTERM),
        ("plotting", signal.SIGINT),
    ],
)
def test_a_stop_signal_at_any_moment_leaves_no_process_and_says_where(
    moment: str, sig: signal.Signals, tmp_path: Path, port_offset: int
) -> None:
    out = tmp_path / "out"
    cmd = python_module("etmav", "sitl", "--out", str(out), "--speed", "2", "--seed", "3")
    cmd += ["--port-offset", str(port_offset)]
    run = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
    )
    reached = MOMENTS[moment]

    def at_the_moment() -> None:
        wait_for(lambda: reached(out) or run.poll() is not None, 120.0, moment, poll_s=0.002)
        assert run.poll() is None, (moment, run.communicate())

    code, stdout, stderr = _signalled(run, at_the_moment, sig)
    assert code == 4, (code, stdout, stderr)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] == sig.name and summary["ok"] is False, summary
    said = stdout.decode()
    assert f"interrupted by {sig.name}" in said, said
    if moment == "plotting":  # flown to the end: each daemon's own verdict kept
        assert "after the flight" in said and len(summary["vehicles"]) == 2
    elif summary.get("flown") is False:  # before a child started
        assert summary["vehicles"] == [] and "nothing was flown" in said
    else:  # each daemon stopped itself (exit 4), or was stopped by the run before it flew
        for v in summary["vehicles"]:
            kinds = [f["kind"] for f in v["failsafes"]]
            assert v["exit_code"] == 4 or kinds == ["not_flown"], v
            assert not v["docked"]
    assert not list(out.glob(".*.tmp")) and not list(out.glob("*.tmp"))
    assert json.loads((out / ".etmav-run.json").read_text())["complete"] is True  # sealed


def test_a_signal_before_the_command_began_exits_4_with_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from etmav.tools import cli

    def parser_then_signal(argv: Any) -> Any:
        os.kill(os.getpid(), signal.SIGTERM)  # while the command is being looked up
        raise AssertionError("the signal was not taken")

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(cli, "build_parser", parser_then_signal)
    assert cli.main(["sitl"]) == 4
    assert capsys.readouterr().err == (
        "etmav: interrupted by SIGTERM before it began: nothing started\n"
    )
    assert signal.getsignal(signal.SIGTERM) == before  # the process's own handler back


def test_sys_executable_is_this_interpreter() -> None:  # the children run what the tests run
    assert python_module("etmav")[0] == sys.executable


def test_a_killed_run_leaves_no_process(tmp_path: Path, port_offset: int) -> None:
    # SIGKILL cannot be handled: the children are told by the kernel (a parent-death signal)
    out = tmp_path / "out"
    cmd = python_module("etmav", "sitl", "--out", str(out), "--speed", "2", "--no-plots")
    cmd += ["--port-offset", str(port_offset)]
    run = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        _wait_flying(out, run)
        run.kill()
        run.wait(10.0)
        wait_for(lambda: not _group(run.pid), 15.0, "every child of the killed run gone")
    finally:
        if _group(run.pid):
            os.killpg(run.pid, signal.SIGKILL)


def test_a_leftover_simulator_on_the_ports_ends_the_run_at_once_naming_it(
    tmp_path: Path, port_offset: int
) -> None:
    """Another simulator already holds the run's ports: the run starts nothing and ends at once
    with exit 1 and one line naming the port and the process holding it (a multiprocessing
    worker by its parent), never a flight of the leftover reported as a success."""
    leftover = subprocess.Popen(
        python_module("sim", "--vehicles", "2", "--port-offset", str(port_offset), "--no-gcs"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    port = 14580 + port_offset  # the simulator's onboard link of vehicle 1
    try:
        wait_for(lambda: udp_port_holder(port) is not None, 30.0, "the leftover bound")
        out = tmp_path / "out"
        cmd = python_module("etmav", "sitl", "--out", str(out), "--speed", "2", "--no-plots")
        proc = subprocess.run(
            [*cmd, "--port-offset", str(port_offset)],
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    finally:
        os.killpg(leftover.pid, signal.SIGKILL)
        leftover.wait()
    assert proc.returncode == 1, proc.stdout + proc.stderr
    (line,) = proc.stderr.splitlines()
    assert f"127.0.0.1:{port} is held by pid " in line, line
    assert f"a worker of pid {leftover.pid}: " in line and " -m sim " in line, line
    assert not (out / "summary.json").exists() and not list(out.glob("*.log"))  # nothing started


def _terminated_while_flying(cmd: list[str], progress: Callable[[], list[Path]]) -> tuple[int, str]:
    """Start ``cmd`` in a process group of its own, SIGTERM it once a flight of it flies (a
    ``progress`` file says so), and wait until every process of the group is gone (5 s at most):
    its exit code and output."""
    run = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True
    )

    def flying() -> None:
        wait_for(
            lambda: any(_phase(p) == "flying" for p in progress()) or run.poll() is not None,
            120.0,
            "a flight of it flying",
        )
        assert run.poll() is None, run.communicate()

    code, stdout, _ = _signalled(run, flying, signal.SIGTERM)
    return code, stdout.decode(errors="replace")


def test_a_stopped_comparison_stops_its_run_and_flies_no_other(tmp_path: Path) -> None:
    """``etmav compare`` stopped by SIGTERM in its first run: every process of the run gone
    within 5 s, exit 4, and no run of it in the report (the stopped one kept aside)."""
    out = tmp_path / "cmp"
    cmd = python_module("etmav", "compare", "--out", str(out), "--seeds", "1", "--no-plots")
    cmd += ["--controllers", "event", "--vehicles", "none", "--speed", "2"]
    code, stdout = _terminated_while_flying(
        cmd, lambda: list(out.glob("runs/*/left.progress.json"))
    )
    assert code == 4, stdout
    (stopped,) = out.glob("runs/*/interrupted.json")
    assert json.loads(stopped.read_text())["interrupted"] == "SIGTERM"
    assert not list(out.glob("runs/*/summary.json"))


def test_a_stopped_bench_script_stops_the_flight_it_waits_for(tmp_path: Path) -> None:
    """A benchmark (bench/robustness.py, its flights waited for in a worker thread) stopped by
    SIGTERM while a flight of it flies: the flight's processes and the script gone within 5 s,
    exit 4 (the signal passed on to its ``etmav sitl``, which stops its own)."""
    script = Path(__file__).resolve().parents[1] / "bench" / "robustness.py"
    cmd = [sys.executable, str(script), "--set", "still", "--seeds", "1:2"]
    cmd += ["--json", str(tmp_path / "rows.json")]
    code, stdout = _terminated_while_flying(
        cmd, lambda: list(Path(tempfile.gettempdir()).glob("etmav-robust-*/*/left.progress.json"))
    )
    assert code == 4, stdout


def test_a_stopped_sitl_sweep_leaves_no_worker_and_no_flight(tmp_path: Path) -> None:
    """``etmav sweep --sitl`` stopped by SIGTERM while a point flies: its flight's processes and
    the sweep's gone within 5 s, exit 4, the unfinished point not in the table."""
    table = tmp_path / "sweep.csv"
    flights = tmp_path / "sweep_sitl"
    with reserve_offset(2, below=30000) as ports:  # sweep's limit: its points' slots go above
        cmd = python_module("etmav", "sweep", "--sitl", "--seeds", "1:3", "--horizon", "12")
        cmd += ["--sitl-speed", "2", "--sitl-port-offset", str(ports.offset), "--workers", "1"]
        cmd += ["--out", str(table), "--no-progress"]
        code, stdout = _terminated_while_flying(
            cmd,
            lambda: list(flights.glob("*/flight/left.progress.json")),  # the point's own
        )
    assert code == 4, stdout
    rows = table.read_text().splitlines() if table.exists() else []
    assert len(rows) <= 1, rows  # at most the header: no point finished


@pytest.mark.parametrize("foreign", [False, True])
def test_a_signal_while_the_config_is_read_still_says_so_where_it_may(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, foreign: bool
) -> None:
    """The first moment of `etmav sitl` itself: a summary.json that says nothing was flown, in a
    directory the run may have (none written where another's files are: nothing touched)."""
    from etmav.tools import sitl
    from etmav.tools.cli import build_parser

    out = tmp_path / "out"
    if foreign:
        out.mkdir()
        (out / "notes.txt").write_text("mine")

    def read_then_signal(reader: Any) -> Any:
        os.kill(os.getpid(), signal.SIGHUP)
        raise AssertionError("the signal was not taken")

    monkeypatch.setattr(sitl, "read_scenario", read_then_signal)
    args = build_parser(["sitl"]).parse_args(["sitl", "--out", str(out)])
    assert sitl.run(args) == 4
    if foreign:
        assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
        return
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] == "SIGHUP" and summary["flown"] is False
    assert json.loads((out / ".etmav-run.json").read_text())["complete"] is True
