"""How etmav starts its own Python children: ``python -P -m MODULE ARGS`` with this interpreter,
so that a child runs the installed package whatever its working directory holds (without
``-P`` the current directory comes first on ``sys.path``, and a folder there named ``etmav``
or ``sim``, a checkout or a results folder, would be imported instead)."""

from __future__ import annotations

import contextlib
import ctypes
import signal
import sys

#: prctl's option that asks the kernel for a signal when the parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1


def python_module(module: str, *args: str) -> list[str]:
    """The command line that runs ``python -m module args`` as a child of this process."""
    return [sys.executable, "-P", "-m", module, *args]


def die_with_parent() -> None:
    """In a child (``preexec_fn``, or its own start): Linux sends it SIGTERM when its parent
    dies, whatever killed the parent (prctl PR_SET_PDEATHSIG). Elsewhere nothing: the child's
    own parent check must do it."""
    with contextlib.suppress(OSError, AttributeError):
        # the symbols already loaded (libc's among them): no library search, which would start
        # a process of its own (ldconfig) in a child that has not yet exec'd
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)


def exit_on_stop_signals(code: int = 4) -> None:
    """For a script that starts processes (the benchmarks): SIGTERM and SIGHUP end it as
    Ctrl-C does, by an exception in its main thread, so that its ``finally`` blocks and
    ``subprocess.run`` stop the children it started (each of which stops its own), then exit
    ``code``."""

    def stop(signum: int, _frame: object) -> None:
        raise SystemExit(code)

    for s in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, stop)
