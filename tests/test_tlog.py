"""The .tlog writer queues frames off the caller's path and loses none: order, stamps, copies;
its file thread never lets a stalled disk hold up the caller."""

from __future__ import annotations

import contextlib
import itertools
import os
import threading
from pathlib import Path

from etmav.core.file_worker import FileWorker
from etmav.mav.tlog import TlogWriter


def _records(path: Path) -> list[tuple[int, bytes]]:
    data, out = path.read_bytes(), []
    while data:  # every test frame here is 4 bytes long
        out.append((int.from_bytes(data[:8], "big"), data[8:12]))
        data = data[12:]
    return out


def test_queued_frames_reach_the_file_in_order_with_increasing_stamps(tmp_path: Path) -> None:
    clock = itertools.chain([5.0, 5.0, 4.0], itertools.count(6.0))  # a repeat, a step back
    path = tmp_path / "x.tlog"
    w = TlogWriter(path, lambda: next(clock))
    frames = [i.to_bytes(4, "big") for i in range(3 * TlogWriter.QUEUE_FRAMES + 5)]
    w.write(frames[0])
    assert path.read_bytes() == b""  # queued, not written on the caller's path
    for f in frames[1:]:
        w.write(f)
    w.flush()
    w.wait()
    got = _records(path)
    assert [f for _, f in got] == frames and w.packets == len(frames)
    stamps = [t for t, _ in got]
    assert stamps[:3] == [5_000_000, 5_000_001, 5_000_002]  # strictly increasing all the same
    assert all(b > a for a, b in itertools.pairwise(stamps))
    w.close()


def test_close_writes_what_is_still_queued(tmp_path: Path) -> None:
    path = tmp_path / "y.tlog"
    w = TlogWriter(path, lambda: 1.0)
    for i in range(TlogWriter.QUEUE_FRAMES + 3):  # a full queue drained, three left queued
        w.write(i.to_bytes(4, "big"))
    w.close()
    got = _records(path)
    n = TlogWriter.QUEUE_FRAMES + 3
    assert [f for _, f in got] == [i.to_bytes(4, "big") for i in range(n)]
    w.write(b"late")  # after close: nothing, no error
    assert len(_records(path)) == len(got)


def test_a_buffer_changed_after_the_write_is_logged_as_it_was(tmp_path: Path) -> None:
    path = tmp_path / "z.tlog"
    with TlogWriter(path, lambda: 2.0) as w:
        buf = bytearray(b"abcd")
        w.write(buf)
        buf[:] = b"XXXX"
    assert _records(path) == [(2_000_000, b"abcd")]


def test_a_stalled_disk_does_not_stall_the_writer(tmp_path: Path) -> None:
    """The file thread held in a write (a disk that stalls): the caller's writes and flushes
    return at once, and everything reaches the file, in order, once the disk moves again."""
    files = FileWorker("test-files")
    stalled, moving = threading.Event(), threading.Event()

    def stall() -> None:
        stalled.set()
        moving.wait()

    w = TlogWriter(tmp_path / "s.tlog", lambda: 3.0, files=files)
    files.submit(stall)
    assert stalled.wait(10)
    frames = [i.to_bytes(4, "big") for i in range(2 * TlogWriter.QUEUE_FRAMES + 7)]
    for f in frames:
        w.write(f)
    w.flush()  # returned: the bytes wait behind the stalled write
    assert not files.wait(0.0) and _records(tmp_path / "s.tlog") == []
    moving.set()
    w.close()
    assert [f for _, f in _records(tmp_path / "s.tlog")] == frames


def test_the_file_thread_keeps_order_and_survives_a_failed_write() -> None:
    files = FileWorker("test-files")
    done: list[int] = []

    def fail() -> None:
        raise OSError(28, "No space left on device")

    files.submit(lambda: done.append(1))
    files.submit(fail)
    files.submit(lambda: done.append(2))
    assert files.wait(10)
    assert done == [1, 2] and files.errors == 1


def test_the_file_thread_runs_below_a_real_time_loop() -> None:
    """A loop at SCHED_FIFO (``etmav fly --realtime-priority``) starts the file thread; the
    thread drops to the normal policy, so that the loop preempts it whenever a datagram comes.
    Where the machine allows no real-time policy, the thread simply inherits the normal one."""
    files = FileWorker("test-files")
    seen: list[int] = []

    def start_from_a_real_time_thread() -> None:
        with contextlib.suppress(PermissionError):
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        files.submit(lambda: seen.append(os.sched_getscheduler(0)))

    t = threading.Thread(target=start_from_a_real_time_thread)
    t.start()
    t.join()
    assert files.wait(10) and seen == [os.SCHED_OTHER]


def test_a_forked_child_writes_through_a_thread_of_its_own(tmp_path: Path) -> None:
    """A worker whose thread runs in the parent, then a fork: the child's writes still reach
    the file (a child waiting on the parent's thread, which is not there, would hang)."""
    files = FileWorker("test-files")
    files.submit(lambda: None)
    assert files.wait(10)
    path = tmp_path / "child.txt"
    pid = os.fork()
    if pid == 0:  # the child: write through the worker, then leave without cleanup
        code = 1
        try:
            files.submit(lambda: path.write_text("from the child"))
            code = 0 if files.wait(10) else 1
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert path.read_text() == "from the child"
