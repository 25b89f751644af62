"""How etmav starts its own Python children: ``python -P -m MODULE ARGS`` with this interpreter,
so that a child runs the installed package whatever its working directory holds (without
``-P`` the current directory comes first on ``sys.path``, and a folder there named ``etmav``
or ``sim``, a checkout or a results folder, would be imported instead)."""

from __future__ import annotations

import sys


def python_module(module: str, *args: str) -> list[str]:
    """The command line that runs ``python -m module args`` as a child of this process."""
    return [sys.executable, "-P", "-m", module, *args]
