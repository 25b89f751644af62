"""Who holds a UDP port, told from a process table (a fake /proc here: no socket is opened)."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from etmav.core.ports import bind_error, udp_port_holder

HEADER = (
    "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  inode\n"
)


def _proc(tmp: Path, port: int) -> Path:
    proc = tmp / "proc"
    (proc / "net").mkdir(parents=True)
    row = f"  1: 0100007F:{port:04X} 00000000:0000 07 00000000:00000000 00:00000000 00000000"
    row += "     0        0 4242 2\n"  # uid, timeout, inode, ...
    (proc / "net" / "udp").write_text(HEADER + row)
    (proc / "net" / "udp6").write_text(HEADER)
    for pid, parent, argv in (
        ("100", "1", "python\0-m\0sim\0"),
        ("101", "100", "python\0-c\0from multiprocessing.spawn import spawn_main\0"),
    ):
        (proc / pid / "fd").mkdir(parents=True)
        (proc / pid / "cmdline").write_bytes(argv.encode())
        (proc / pid / "stat").write_text(f"{pid} (python) S {parent} {pid} {pid}\n")
    os.symlink("socket:[4242]", proc / "101" / "fd" / "3")
    os.symlink("/dev/null", proc / "100" / "fd" / "0")
    (proc / "self").mkdir()
    return proc


def test_the_holder_of_a_port_is_named_and_a_worker_by_its_parent(tmp_path: Path) -> None:
    proc = _proc(tmp_path, 14580)
    assert udp_port_holder(14580, proc) == ("pid 101, a worker of pid 100: python -m sim")
    assert udp_port_holder(14581, proc) is None  # nobody has it


def test_a_bind_error_names_the_address_and_the_reason() -> None:
    err = OSError(errno.EACCES, "Permission denied")
    assert bind_error("127.0.0.1", 80, err) == "cannot bind 127.0.0.1:80: Permission denied"
