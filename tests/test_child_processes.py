"""etmav's children run the installed package whatever their working directory holds: a folder
named ``etmav`` or ``sim`` there (a checkout, a results folder) is not imported instead."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from etmav.core.child import python_module

pytestmark = pytest.mark.sitl


@pytest.mark.parametrize("package", ["etmav", "sim"])
def test_a_folder_named_like_the_package_does_not_shadow_it(package: str, tmp_path: Path) -> None:
    shadow = tmp_path / package
    shadow.mkdir()
    said = "the folder in the working directory"
    (shadow / "__init__.py").write_text(f"raise ImportError({said!r})\n")
    (shadow / "__main__.py").write_text("")
    args = ["--version"] if package == "etmav" else ["--help"]
    plain = subprocess.run(
        [sys.executable, "-m", package, *args],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=False,
    )
    assert plain.returncode != 0 and said in plain.stderr
    ours = subprocess.run(
        python_module(package, *args), cwd=tmp_path, capture_output=True, text=True, check=False
    )
    assert ours.returncode == 0, ours.stderr
