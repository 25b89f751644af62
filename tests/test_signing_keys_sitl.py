"""A wrong or a missing signing key, with a real simulator and a real daemon: each is named for
what it is (``bad_key``, ``no_key``) within a few seconds, not as a silent autopilot after the
30 s connect time-out, and nothing is armed.

The simulator signs with one key; the daemon is given another (every frame it hears fails its
signature), or none (the autopilot signs, and answers nothing sent unsigned).
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest

from etmav.core.child import python_module
from etmav.core.exits import EXIT_FAILSAFE
from etmav.core.ports import reserve_offset
from etmav.mav.signing import write_key

pytestmark = pytest.mark.sitl

#: the diagnosis waits 5 s of frames that fail (or of no answer); the rest is the start
NAMED_WITHIN_S = 15.0


def _fly_against_signed_sim(
    tmp_path: Path, daemon_key: Path | None
) -> tuple[int, float, dict[str, Any]]:
    sim_key = tmp_path / "sim.key"
    write_key(sim_key)
    with reserve_offset(1) as ports:
        k = ports.offset
        sim = python_module("etmav", "sim", "--vehicles", "1", "--port-offset", str(k))
        sim += ["--no-gcs", "--signing-key", str(sim_key), "--log-level", "WARNING"]
        fly = python_module("etmav", "fly", "--connect", f"udpin:127.0.0.1:{14540 + k}")
        fly += ["--config", "docking", "--vehicle", "left", "--out", str(tmp_path / "out")]
        fly += ["--signing-key", str(daemon_key)] if daemon_key is not None else []
        autopilot = subprocess.Popen(sim, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            start = time.monotonic()
            proc = subprocess.run(fly, capture_output=True, text=True, timeout=60, check=False)
            took = time.monotonic() - start
        finally:
            autopilot.terminate()
            autopilot.wait(15)
    result = json.loads((tmp_path / "out" / "left.json").read_text())
    return proc.returncode, took, result


def test_a_wrong_key_is_named_as_one_and_nothing_is_armed(tmp_path: Path) -> None:
    other = tmp_path / "other.key"
    write_key(other)
    code, took, result = _fly_against_signed_sim(tmp_path, other)
    kinds = [f["kind"] for f in result["failsafes"]]
    assert code == EXIT_FAILSAFE and kinds == ["bad_key"], (code, result["message"])
    assert "fail their signature" in result["message"] and "wrong key?" in result["message"]
    assert took < NAMED_WITHIN_S, took
    assert result["setpoints_sent"] == 0


def test_a_missing_key_is_named_as_one_and_nothing_is_armed(tmp_path: Path) -> None:
    code, took, result = _fly_against_signed_sim(tmp_path, None)
    kinds = [f["kind"] for f in result["failsafes"]]
    assert code == EXIT_FAILSAFE and kinds == ["no_key"], (code, result["message"])
    assert "no signing key?" in result["message"]
    assert took < NAMED_WITHIN_S, took
    assert result["setpoints_sent"] == 0
