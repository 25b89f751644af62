"""The processes of a run (``etmav sitl``, ``compare``, ``sweep --sitl``): started with a
parent-death signal, stopped in order (daemons, planner, simulator), none left behind; stop signals
turned into :class:`RunInterrupted`; a run whose ports another process holds refused before it
starts anything."""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from etmav.core import clock
from etmav.core.child import die_with_parent
from etmav.core.errors import EtmavError
from etmav.core.ports import udp_port_holder

STOP_TIMEOUT_S = 10.0
#: how often a waiting run looks whether its simulator still runs
WATCH_S = 0.1


class RunInterrupted(Exception):  # noqa: N818 - a stop request, not an error
    """SIGINT, SIGTERM or SIGHUP arrived while the run flew (``signal_name`` says which)."""

    def __init__(self, signal_name: str) -> None:
        self.signal_name = signal_name
        super().__init__(signal_name)


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


#: The signals taken by the innermost :func:`stop_signals` block (its "once": one is raised, or
#: taken while held, and every later one is ignored).
_TAKEN: list[list[str]] = []


@contextlib.contextmanager
def stop_signals() -> Iterator[None]:
    """SIGINT, SIGTERM and SIGHUP become :class:`RunInterrupted`, once (a second signal while
    the children are being stopped does not interrupt their stopping), the handlers before
    restored afterwards. Only the main thread can take signals: elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    taken: list[str] = []

    def handler(signum: int, _frame: Any) -> None:
        if not taken:
            taken.append(signal.Signals(signum).name)
            raise RunInterrupted(taken[0])

    before = {s: signal.signal(s, handler) for s in STOP_SIGNALS}
    _TAKEN.append(taken)
    try:
        yield
    finally:
        _TAKEN.pop()
        for s, h in before.items():
            signal.signal(s, h)


class Held:
    """What :func:`held_signals` took: the first stop signal that arrived while held, if any."""

    signal_name: str | None = None

    def raise_if_taken(self) -> None:
        """:class:`RunInterrupted` now, if a signal was taken while held."""
        if self.signal_name is not None:
            raise RunInterrupted(self.signal_name)


@contextlib.contextmanager
def held_signals() -> Iterator[Held]:
    """The stop signals held back for the block (stopping the children, writing the summary must
    not be cut short); one that arrived meanwhile is taken, not delivered, and named in the
    :class:`Held` yielded, and counts as :func:`stop_signals`' one (a later one is ignored)."""
    held = Held()
    if threading.current_thread() is not threading.main_thread():
        yield held
        return
    before = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield held
    finally:
        while (info := signal.sigtimedwait(STOP_SIGNALS, 0)) is not None:
            name = signal.Signals(info.si_signo).name
            taken = _TAKEN[-1] if _TAKEN else []
            if not taken:  # the first of the run: it counts; any other was already answered
                taken.append(name)
                held.signal_name = name
        signal.pthread_sigmask(signal.SIG_SETMASK, before)


def _child_start() -> None:
    """In the child before its exec: it dies with the run, and takes the stop signals again
    (the mask a fork inherits is the parent's, which holds them over the fork)."""
    die_with_parent()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


class Children:
    """The run's child processes and their logs; :meth:`stop_all` leaves none behind, and a
    child outlives this process by no more than its SIGTERM handling (a daemon then lands its
    vehicle in HOLD; :func:`~etmav.core.child.die_with_parent`)."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self._logs: list[IO[bytes]] = []
        self.env = dict(os.environ)
        self.env.setdefault("PYTHONUNBUFFERED", "1")

    def start(self, name: str, cmd: list[str], pass_fds: tuple[int, ...] = ()) -> None:
        log = open(self.out / f"{name}.log", "wb")  # noqa: SIM115 - closed in stop_all
        self._logs.append(log)
        # the stop signals held over the fork: one that came while Python ran its at-fork
        # callbacks was swallowed there ("Exception ignored"), and the run flew on (measured)
        with held_signals() as held:
            self.procs[name] = subprocess.Popen(
                cmd,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=self.env,
                pass_fds=pass_fds,
                preexec_fn=_child_start,  # noqa: PLW1509 - no thread holds a lock here yet
            )
        held.raise_if_taken()  # now: the child is known, and is stopped with the rest

    def wait(self, name: str, timeout_s: float) -> int:
        """The exit code; a child still running after ``timeout_s`` is stopped (SIGTERM: a
        daemon then lands its vehicle in HOLD), then killed."""
        proc = self.procs[name]
        try:
            return proc.wait(max(timeout_s, 0.0))
        except subprocess.TimeoutExpired:
            return self.stop(name)

    def wait_while(
        self,
        names: list[str],
        watched: str,
        timeout_s: float,
        codes: dict[str, int | None],
        tick: Callable[[], None] = lambda: None,
    ) -> bool:
        """Until the children ``names`` ended (their codes into ``codes``; any still running
        after ``timeout_s`` is stopped), or ``watched`` ended before them: True then, at once,
        and the rest are left to :meth:`stop_all` (a simulator that failed to start, or died,
        must not leave its daemons flying whatever else answers on its ports)."""
        since = clock.MonotonicClock()
        pending = list(names)
        while pending:
            tick()
            if self.procs[watched].poll() is not None:
                return True
            left = timeout_s - since.wall()
            if left <= 0.0:
                for name in pending:
                    codes[name] = self.stop(name)
                return False
            try:
                codes[pending[0]] = self.procs[pending[0]].wait(min(left, WATCH_S))
            except subprocess.TimeoutExpired:
                continue
            pending.pop(0)
        return False

    def stop(self, name: str) -> int:
        proc = self.procs[name]
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
        return proc.wait()

    def collect(self, codes: dict[str, int | None], names: list[str]) -> None:
        """The exit codes of the children ``names`` that were stopped before they were waited
        for (an interrupted run: a daemon stopped by SIGTERM records its own exit 4)."""
        for name in names:
            proc = self.procs.get(name)
            if codes.get(name) is None and proc is not None:
                codes[name] = proc.returncode

    def stop_all(self) -> None:
        """The daemons first (SIGTERM lands a vehicle in HOLD: the simulator must still run,
        and a planner may still answer), then the planner, the simulator last."""
        last = ("planner", "sim")
        for name in [n for n in self.procs if n not in last] + [n for n in last if n in self.procs]:
            self.stop(name)
        for log in self._logs:
            log.close()


def wait_ready(fds: list[int], timeout_s: float) -> None:
    """Until every daemon wrote its ready line (or died: EOF); the pipes are closed."""
    pending = list(fds)
    since = clock.MonotonicClock()
    try:
        while pending and since.wall() < timeout_s:
            readable, _, _ = select.select(pending, [], [], max(0.0, timeout_s - since.wall()))
            for fd in readable:
                os.read(fd, 64)  # the ready line, or b"" when the daemon exited first
                pending.remove(fd)
    finally:
        for fd in fds:
            os.close(fd)


def check_ports_free(ports: list[int]) -> None:
    """Refuse a run whose ports another process holds (a simulator or daemon left over from an
    earlier run, another run beside it), naming the port and the process, before anything is
    started; read from the kernel's socket table, nothing is bound to probe. Where the table
    cannot be read, the simulator's own bind error and the daemons' identity check still stop
    the run."""
    for port in ports:
        holder = udp_port_holder(port)
        if holder is not None:
            raise EtmavError(
                f"UDP port 127.0.0.1:{port} is held by {holder}: another run, or one left "
                "over? (stop it, or choose another --port-offset)"
            )


def last_line(log: Path) -> str:
    """What a child that stopped said last (its error), for a one-line message."""
    try:
        lines = [x.strip() for x in log.read_text(errors="replace").splitlines() if x.strip()]
    except OSError:
        lines = []
    return lines[-1] if lines else "(nothing in its log)"
