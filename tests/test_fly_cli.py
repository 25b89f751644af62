"""``etmav fly`` from the command line: failures say what and exit 1, the brief is valid JSON."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
DOCKING = REPO / "configs" / "docking.yaml"


@pytest.mark.sitl
def test_cli_without_an_autopilot_exits_1_and_says_so(tmp_path: Path) -> None:
    data = yaml.safe_load(DOCKING.read_text())
    data.setdefault("session", {})["connect_timeout_s"] = 0.5
    cfg = tmp_path / "quick.yaml"
    cfg.write_text(yaml.safe_dump(data))
    url = "udpin:127.0.0.1:0"  # a port the kernel picks: nobody sends to it
    proc = subprocess.run(
        [sys.executable, "-m", "etmav", "fly", "--connect", url, "--config", str(cfg)]
        + ["--out", str(tmp_path)],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
    )
    assert proc.returncode == 1, proc.stderr
    assert "no PX4 heartbeat" in proc.stderr
    brief = json.loads(proc.stdout.strip().splitlines()[-1])
    assert brief["failsafes"] == ["no_autopilot"]
    assert brief["final_position_error_m"] is None  # valid JSON: null, never NaN
