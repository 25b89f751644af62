"""The project's layers hold: import-linter checks the contracts in pyproject.toml (pure
mathematics without I/O or clocks, the simulator apart from the controller, imports pointing
downward only, and in etmav.companion only the daemon's shell importing a socket or a clock)."""

from __future__ import annotations

import os
from pathlib import Path

from importlinter import cli

ROOT = Path(__file__).resolve().parent.parent


def test_import_contracts_are_kept() -> None:
    cwd = Path.cwd()
    os.chdir(ROOT)  # import-linter reads the contracts from ./pyproject.toml
    try:
        code = cli.lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True)
    finally:
        os.chdir(cwd)
    assert code == cli.EXIT_STATUS_SUCCESS, "import contracts broken: run `lint-imports`"
