"""Result files are written whole or not at all (etmav.core.files): the earlier file survives
a failed write, no temporary file is left, and the error names the path."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from etmav.core.errors import EtmavError
from etmav.core.files import FileWriteError, write_text_atomic


def test_a_write_replaces_the_file_whole(tmp_path: Path) -> None:
    p = tmp_path / "summary.json"
    write_text_atomic(p, "one\n")
    write_text_atomic(p, "two\n")
    assert p.read_text() == "two\n" and os.listdir(tmp_path) == ["summary.json"]


def test_a_full_disk_leaves_the_earlier_file_and_no_temporary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = tmp_path / "summary.json"
    write_text_atomic(p, '{"old": 1}\n')

    def full(fd: int) -> None:  # the data does not reach the disk: ENOSPC, as a full disk says
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(FileWriteError) as info:
        write_text_atomic(p, '{"new": 2}\n')
    assert isinstance(info.value, EtmavError)  # the CLI's one-line error, exit 1
    assert str(info.value) == f"cannot write {p}: No space left on device"
    assert p.read_text() == '{"old": 1}\n' and os.listdir(tmp_path) == ["summary.json"]


def test_a_directory_that_is_not_there_is_named(tmp_path: Path) -> None:
    p = tmp_path / "missing" / "left.json"
    with pytest.raises(FileWriteError, match=f"cannot write {p}: No such file or directory"):
        write_text_atomic(p, "x")


def test_a_space_reserve_holds_its_blocks_until_released(tmp_path: Path) -> None:
    from etmav.core.files import SpaceReserve

    r = SpaceReserve(tmp_path, "left", 64 * 1024)
    assert r.take() and r.held
    st = r.path.stat()
    assert r.path.name == ".left.reserve" and st.st_size == 64 * 1024
    assert st.st_blocks * 512 >= 64 * 1024  # allocated, not a sparse file
    r.release()
    assert not r.path.exists() and not r.held
    r.release()  # twice: nothing
    nowhere = SpaceReserve(tmp_path / "missing", "left", 1024)
    assert not nowhere.take() and not nowhere.held  # no room (here: no folder): goes without
