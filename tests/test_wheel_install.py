"""A regular install works anywhere: the wheel, installed into a fresh virtual environment, flies
``etmav sitl`` from an empty directory (the default configs come from the package).

The environment borrows the dependencies of the one running the tests (a path file to its
site-packages, whose own path files, this checkout's editable install among them, are not read):
copying numpy, scipy and the rest into it took 20 s of a 40 s test, and the declared dependencies
are what CI's own install resolves. What is tested is the wheel: its files, its entry point, its
configs, run from its own copy (checked)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from etmav.core.ports import reserve_offset

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.sitl
def test_the_wheel_in_a_fresh_venv_docks_from_an_empty_directory(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the wheel's copy only
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", str(REPO), "-w", str(dist)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    (wheel,) = dist.glob("etmav-*.whl")
    venv = tmp_path / "venv"
    # a fresh environment without pip of its own: this pip installs into it (--python)
    subprocess.run(
        [sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120
    )
    python = venv / "bin" / "python"
    purelib = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    borrowed = [p for p in sys.path if p.endswith("site-packages")]
    (Path(purelib) / "borrowed_dependencies.pth").write_text("\n".join(borrowed) + "\n")
    pip = [sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps"]
    subprocess.run([*pip, "-q", str(wheel)], check=True, capture_output=True, timeout=600, env=env)
    where = subprocess.run(
        [str(python), "-P", "-c", "import etmav, sim; print(etmav.__file__, sim.__file__)"],
        cwd=tmp_path,
        check=True,
        capture_output=True,
        text=True,
        env=env,
    ).stdout.split()
    assert all(w.startswith(purelib) for w in where), where  # the wheel's copy, not this checkout
    empty = tmp_path / "empty"
    empty.mkdir()
    with reserve_offset(2) as ports:
        proc = subprocess.run(
            [str(venv / "bin" / "etmav"), "sitl", "--speed", "2", "--no-plots"]  # 4: see rates
            + ["--port-offset", str(ports.offset), "--out", "out"],
            cwd=empty,
            capture_output=True,
            text=True,
            timeout=300,
            env=env,
        )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((empty / "out" / "summary.json").read_text())
    assert summary["ok"] and len(summary["vehicles"]) == 2
    for v in summary["vehicles"]:
        assert v["final_position_error_m"] < 0.03 and v["final_speed_m_s"] < 0.03, v["name"]
    assert (empty / "out" / "scenario.yaml").read_text().startswith("# The paper's docking")
