"""How etmav starts its own Python children: ``python -P -m MODULE ARGS`` with this interpreter,
so that a child runs the installed package whatever its working directory holds (without
``-P`` the current directory comes first on ``sys.path``, and a folder there named ``etmav``
or ``sim``, a checkout or a results folder, would be imported instead)."""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys
from pathlib import Path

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
    """For a script that starts processes (the benchmarks): SIGINT, SIGTERM and SIGHUP end it by
    an exception in its main thread, so that its ``finally`` blocks run, and first pass SIGTERM
    on to every child it started (each of which stops its own: an ``etmav sitl`` its daemons
    and its simulator), so that a child waited for in a worker thread ends too rather than
    flying on; then exit ``code``."""
    stopping: list[int] = []

    def stop(signum: int, _frame: object) -> None:
        if stopping:
            return  # the children are told already; the exception is on its way
        stopping.append(signum)
        terminate_children()
        raise SystemExit(code)

    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, stop)


def live_processes() -> list[tuple[int, int, int]]:
    """(pid, parent pid, process group) of every live process (zombies left out; from /proc:
    Linux; a process gone while it is read is skipped)."""
    out = []
    with contextlib.suppress(OSError):
        for entry in os.listdir("/proc"):
            if not entry.isdigit():
                continue
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
            if fields[0] != "Z":
                out.append((int(entry), int(fields[1]), int(fields[2])))
    return out


def children_of(pid: int) -> list[int]:
    """The live processes whose parent is ``pid``."""
    return [p for p, parent, _ in live_processes() if parent == pid]


def terminate_children() -> None:
    """SIGTERM to every child of this process (a child already gone is skipped)."""
    for pid in children_of(os.getpid()):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGTERM)
