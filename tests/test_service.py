"""The services: deploy/etmav.service and deploy/etmav.env (a vehicle's daemon), and
deploy/etmav-planner.service and its env (the fleet's planner) hold command lines that etmav's own
parser takes (with the variables substituted as systemd does), the daemon's documented exit codes
match etmav's, the planner's plan keys name the docking's vehicles, and ``--log-format json``
writes nothing but JSON lines on stderr."""

from __future__ import annotations

import json
import logging
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from etmav.core.exits import EXIT_CODES
from etmav.tools.cli import build_parser
from etmav.tools.logs import JsonLines

REPO = Path(__file__).resolve().parents[1]
UNIT = REPO / "deploy" / "etmav.service"
ENV = REPO / "deploy" / "etmav.env"
PLANNER_UNIT = REPO / "deploy" / "etmav-planner.service"
PLANNER_ENV = REPO / "deploy" / "etmav-planner.env"


def _env(path: Path = ENV) -> dict[str, str]:
    out = {}
    for line in path.read_text().splitlines():
        if line.strip() and not line.lstrip().startswith(("#", ";")):
            key, sep, value = line.partition("=")
            assert sep and re.fullmatch(r"[A-Z_][A-Z0-9_]*", key), line
            assert "#" not in value, f"systemd keeps an inline comment in the value: {line}"
            out[key] = value
    return out


def _exec_start(unit: Path = UNIT, env_file: Path = ENV) -> list[str]:
    text = unit.read_text().replace("\\\n", " ")
    (line,) = [x for x in text.splitlines() if x.startswith("ExecStart=")]
    env = _env(env_file)
    words: list[str] = []
    for word in shlex.split(line.removeprefix("ExecStart=")):
        if word.startswith("${"):  # one argument
            words.append(env[word[2:-1]])
        elif word.startswith("$"):  # split at spaces, none when empty
            words += env[word[1:]].split()
        else:
            words.append(word)
    return words


def test_the_units_command_line_is_one_etmav_fly_takes() -> None:
    words = _exec_start()
    assert words[0].endswith("/bin/etmav") and words[1] == "fly"
    args = build_parser().parse_args(words[1:])
    assert args.connect.endswith(":921600") and args.log_format == "json"
    assert (args.system_id, args.source_system, args.source_component) == (1, 1, 191)
    assert args.out == "/var/lib/etmav" and args.verbose


def test_the_planners_unit_serves_the_docking_with_a_key_per_vehicle() -> None:
    from etmav.core.scenario import load_scenario
    from etmav.tools.planner import plan_keys

    words = _exec_start(PLANNER_UNIT, PLANNER_ENV)
    assert words[0].endswith("/bin/etmav") and words[1] == "planner"
    args = build_parser().parse_args(words[1:])
    assert args.listen == "udpin:0.0.0.0:15000" and args.out == "/var/lib/etmav-planner"
    names = {i + 1: v.name for i, v in enumerate(load_scenario("docking").vehicles)}
    keys = dict(k.split("=", 1) for k in args.plan_key)
    assert set(keys) == set(names.values())  # every vehicle of the fleet, each its own file
    assert len(set(keys.values())) == len(keys)
    with pytest.raises(Exception, match="cannot read the signing key file"):
        plan_keys(args.plan_key, names)  # the names pass; the files are the machine's to hold
    assert "--signing-key" not in words  # never the fleet's secret or an autopilot's key


def test_the_units_exit_codes_are_etmavs() -> None:
    text = UNIT.read_text()
    for code in EXIT_CODES:
        assert re.search(rf"\b{code} [a-z]", text), code
    assert "Restart=on-abnormal" in text  # a documented exit is a decision: never restarted


def test_json_lines_carry_time_level_logger_message_and_traceback() -> None:
    fmt = JsonLines()
    rec = logging.LogRecord("etmav.fly", logging.ERROR, __file__, 1, "a %s", ("b",), None)
    rec.created = 1.5e9 + 0.25
    assert json.loads(fmt.format(rec)) == {
        "t": "2017-07-14T02:40:00.250Z",
        "level": "ERROR",
        "logger": "etmav.fly",
        "message": "a b",
    }
    try:
        _boom()
    except ValueError:
        rec.exc_info = sys.exc_info()
    line = fmt.format(rec)
    assert "\n" not in line and "ValueError: boom" in json.loads(line)["exception"]


def _boom() -> None:
    raise ValueError("boom")


@pytest.mark.sitl
def test_the_unit_passes_systemds_own_check() -> None:
    if shutil.which("systemd-analyze") is None:
        pytest.fail("systemd-analyze is not on this machine")
    proc = subprocess.run(
        ["systemd-analyze", "verify", str(UNIT)], capture_output=True, text=True, timeout=60
    )
    complaints = [
        x
        for x in (proc.stdout + proc.stderr).splitlines()
        if x.strip() and "/opt/etmav/venv/bin/etmav is not executable" not in x
    ]
    assert not complaints, complaints  # (etmav is not installed at /opt here)


@pytest.mark.sitl
def test_log_format_json_writes_only_json_lines(tmp_path: Path) -> None:
    cfg = tmp_path / "quick.yaml"
    text = (REPO / "configs" / "docking.yaml").read_text()
    cfg.write_text(text.replace("connect_timeout_s: 30.0", "connect_timeout_s: 0.5"))
    proc = subprocess.run(
        [sys.executable, "-m", "etmav", "fly", "--connect", "udpin:127.0.0.1:0", "-v"]
        + ["--config", str(cfg), "--out", str(tmp_path), "--log-format", "json"],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert proc.returncode == 1
    lines = [json.loads(x) for x in proc.stderr.splitlines()]  # every line is one object
    assert {"t", "level", "logger", "message"} <= set(lines[0])
    assert any("no PX4 heartbeat" in x["message"] for x in lines)
    assert any(x["logger"] == "etmav.companion.flight" for x in lines)
