"""The .tlog writer queues frames off the caller's path and loses none: order, stamps, copies."""

from __future__ import annotations

import itertools
from pathlib import Path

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
