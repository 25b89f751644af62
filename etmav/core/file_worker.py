"""One thread that does a process's file writes, in order, off a loop that must answer within a
millisecond.

A write into the page cache can wait for the disk: the kernel throttles a process that dirties
pages while writeback is behind. Measured on this project's 2-core machine, with another process
writing 1.5 GB with fsync: the daemon's once-a-second flush of its tlog and CSV files took 0.6 to
1.2 s, and the setpoint stream stopped for as long (PX4's offboard signal is lost after
COM_OF_LOSS_T = 1 s). A companion computer's SD card stalls the same way. So the loop formats
its rows and frames into memory and hands the finished text or bytes to this thread, which
writes them in the order they came.

Nothing is dropped: :meth:`FileWorker.wait` returns once everything handed over so far is
written, the writers wait at their ``close``, and an interpreter that exits normally waits too
(``atexit``). A failed write (a full disk) is logged with its traceback and counted in
``errors``; it never stops the caller's loop.
"""

from __future__ import annotations

import atexit
import logging
import os
import queue
import threading
import weakref
from collections.abc import Callable

log = logging.getLogger("etmav.files")

Job = Callable[[], object]


class FileWorker:
    """The thread starts with the first job handed over."""

    def __init__(self, name: str = "etmav-files") -> None:
        self.name = name
        self.errors = 0
        self._jobs: queue.SimpleQueue[Job] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._start_lock = threading.Lock()
        _ALL.add(self)

    def submit(self, job: Job) -> None:
        """Run ``job`` on the thread after every job handed over before it."""
        if self._thread is None:
            self._start()
        self._jobs.put(job)

    def wait(self, timeout_s: float | None = None) -> bool:
        """Until every job handed over so far has run (False: ``timeout_s`` passed first)."""
        if self._thread is None:
            return True
        done = threading.Event()
        self._jobs.put(done.set)
        return done.wait(timeout_s)

    def _start(self) -> None:
        with self._start_lock:
            if self._thread is not None:
                return
            # a daemon thread: a process killed by a signal does not hang on it; one that exits
            # normally writes what it handed over first
            self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
            self._thread.start()
            atexit.register(self.wait)

    def _forget_thread(self) -> None:
        """In a child made by fork: the parent's thread is not here, and its jobs are the
        parent's to write; the child's first job starts a thread of its own."""
        self._jobs = queue.SimpleQueue()
        self._thread = None
        self._start_lock = threading.Lock()

    def _run(self) -> None:
        _below_the_loop()
        while True:
            job = self._jobs.get()
            try:
                job()
            except OSError as exc:  # a full disk, a removed folder: one line, the thread goes on
                self.errors += 1
                log.error("a file write failed (%d so far): %s", self.errors, exc)  # noqa: TRY400
            except Exception:  # noqa: BLE001 - a bug: its traceback, and the thread goes on
                self.errors += 1
                log.exception("a file write failed (%d so far)", self.errors)


def _below_the_loop() -> None:
    """The calling thread at the normal policy if it inherited a real-time one: the loop that
    started it (``etmav fly --realtime-priority``) then preempts it whenever a datagram comes,
    where a FIFO thread of the same priority on the same CPU would hold the CPU through its
    write. Best effort (Linux: the policy is per thread)."""
    if not hasattr(os, "sched_getscheduler"):
        return
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        log.warning("the file thread keeps the real-time policy: %s", exc)


_ALL: weakref.WeakSet[FileWorker] = weakref.WeakSet()


def _forget_threads() -> None:
    for w in list(_ALL):
        w._forget_thread()  # noqa: SLF001 - the module's own fork hook


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_threads)

_SHARED: FileWorker | None = None
_SHARED_LOCK = threading.Lock()


def shared() -> FileWorker:
    """The process's file worker (one thread for all its writers, so their order is kept)."""
    global _SHARED  # noqa: PLW0603 - one per process, made on first use
    with _SHARED_LOCK:
        if _SHARED is None:
            _SHARED = FileWorker()
        return _SHARED
