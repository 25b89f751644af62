"""Tlogs for the tests of ``etmav rates``, their frames made by pymavlink, and pymavlink's own
reading of a tlog as the oracle.

:func:`traffic` draws a seeded mix of records: an autopilot (1:1, MAVLink 2), the daemon (245:191,
MAVLink 2, some frames signed, plan-link messages among them), a ground station (255:190,
MAVLink 1 only), a frame of an id no dialect knows, and sequence numbers skipped here and there
(losses). :func:`pymavlink_tlog` makes pymavlink write the tlog itself: the frames go into a raw
byte stream that ``mavutil`` reads with a logfile set up, which is how pymavlink's tools record.
"""

from __future__ import annotations

import collections
import os
import struct
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink import mavutil

from etmav.control.controller import MODE_LQR, ControllerConfig, EventReport, Planner
from etmav.control.controller import dual_mode_triple_integrator as _dual
from etmav.scheduler import dialect
from etmav.scheduler.messages import GainBook, PlanMessage, ReportMessage, encode

KEY = bytes(range(1, 33))
UNKNOWN_ID = 0x123456  # in no dialect
START_US = 1_700_000_000_000_000


@dataclass(frozen=True)
class Rec:
    stamp_us: int
    frame: bytes


def _mav(module: Any, system: int, component: int, *, signed: bool = False) -> Any:
    mav = module.MAVLink(None, srcSystem=system, srcComponent=component)
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.link_id = 1
        mav.signing.timestamp = 1
        mav.signing.sign_outgoing = True
    return mav


def _unknown_frame(seq: int, system: int, component: int) -> bytes:
    payload = bytes(range(7))
    head = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        0,
        0,
        seq,
        system,
        component,
        UNKNOWN_ID & 0xFFFF,
        UNKNOWN_ID >> 16,
    )
    return head + payload + b"\x12\x34"


def _plan_messages(rng: np.random.Generator) -> Iterator[Any]:
    cfg = ControllerConfig()
    graph, _ = _dual(cfg, 1.0)
    planner, book = Planner(graph), GainBook.for_controller(cfg)
    while True:
        x = rng.normal(0.0, [2.0, 1.0, 0.5])
        if rng.random() < 0.3:  # near the target: an LQR plan
            plan = planner.plan(float(rng.uniform(0, 10)), x * 1e-3, mode=MODE_LQR)
        else:
            plan = planner.plan(float(rng.uniform(0, 10)), x)
        yield encode(PlanMessage(1, int(rng.integers(3)), plan), book)
        report = EventReport(plan.seq, plan.t0 + 0.5, tuple(x.tolist()), "delta")
        yield encode(ReportMessage(1, 0, report), book)


def traffic(seed: int, n: int, *, losses: bool = True, plan: bool = True) -> list[Rec]:
    """``n`` records with growing stamps (a few equal, a few long gaps)."""
    rng = np.random.default_rng(seed)
    module = dialect.load()
    autopilot = _mav(module, 1, 1)
    daemon = _mav(module, 245, 191, signed=True)
    gcs = _mav(module, 255, 190)
    plans = _plan_messages(rng)
    out, t = [], START_US
    for i in range(n):
        t += int(
            rng.choice([0, 1, 1000, 5000, 20000, 2_000_000], p=[0.05, 0.1, 0.4, 0.3, 0.14, 0.01])
        )
        kind = rng.random()
        if kind < 0.45:
            msg = module.MAVLink_attitude_message(i, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03)
            frame, mav = msg.pack(autopilot), autopilot
        elif kind < 0.55:
            msg = module.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3)
            frame, mav = msg.pack(autopilot), autopilot
        elif kind < 0.7:
            msg = module.MAVLink_set_attitude_target_message(i, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5)
            daemon.signing.sign_outgoing = rng.random() < 0.3
            frame, mav = msg.pack(daemon), daemon
            daemon.signing.sign_outgoing = False
        elif kind < 0.8 and plan:
            frame, mav = next(plans).pack(daemon), daemon
        elif kind < 0.9:
            text = "x" * int(rng.integers(1, 40))
            msg = module.MAVLink_statustext_message(6, text.encode())
            frame, mav = msg.pack(gcs, force_mavlink1=True), gcs
        elif kind < 0.95:
            frame, mav = _unknown_frame(autopilot.seq, 1, 1), autopilot
        else:
            msg = module.MAVLink_local_position_ned_message(i, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0)
            frame, mav = msg.pack(autopilot), autopilot
        skip = int(rng.integers(1, 4)) if losses and rng.random() < 0.02 else 0
        mav.seq = (mav.seq + 1 + skip) % 256
        out.append(Rec(t, bytes(frame)))
    return out


def write_tlog(path: Path, records: list[Rec]) -> Path:
    with open(path, "wb") as f:
        f.writelines(struct.pack(">Q", r.stamp_us) + r.frame for r in records)
    return path


def pymavlink_tlog(work: Path, records: list[Rec]) -> Path:
    """The tlog pymavlink itself writes of these frames: ``mavutil`` reads them as a raw stream
    (no stamps) with ``setup_logfile``; its stamps are its reading times."""
    raw = work / "stream.raw"
    raw.write_bytes(b"".join(r.frame for r in records))
    out = work / "pymavlink.tlog"
    with pymavlink_dialect("etmav_plan"):
        conn = mavutil.mavlink_connection(str(raw), notimestamps=True, dialect="etmav_plan")
        conn.setup_logfile(str(out))
        while conn.recv_msg() is not None:
            pass
        conn.logfile.close()
        conn.close()
    return out


@contextmanager
def pymavlink_dialect(name: str) -> Iterator[None]:
    """pymavlink's mavutil set to MAVLink 2 and a dialect, restored afterwards."""
    saved = (mavutil.mavlink, mavutil.current_dialect, os.environ.get("MAVLINK20"))
    os.environ["MAVLINK20"] = "1"
    if name == dialect.NAME:
        dialect.register_with_pymavlink()
    try:
        yield
    finally:
        mavutil.mavlink, mavutil.current_dialect = saved[0], saved[1]
        if saved[2] is None:
            os.environ.pop("MAVLINK20", None)


@dataclass
class Oracle:
    """What pymavlink makes of a tlog: messages per (type, system, component) (unknown ids under
    0:0, as pymavlink reports them), BAD_DATA records, and mavloss.py's per-sender loss table."""

    counts: collections.Counter[tuple[str, int, int]]
    bad: int
    senders: dict[tuple[int, int], tuple[int, int]]  # (packets, lost)


def pymavlink_reads(path: Path, dialect_name: str = "etmav_plan") -> Oracle:
    counts: collections.Counter[tuple[str, int, int]] = collections.Counter()
    bad = 0
    # mavloss.py's hook, line for line in spirit: per (srcSystem, srcComponent), skipping the
    # radio '3D' and unknown messages, (seq - expected) mod 256 at each break.
    last: dict[tuple[int, int], int] = {}
    packets: collections.Counter[tuple[int, int]] = collections.Counter()
    lost: collections.Counter[tuple[int, int]] = collections.Counter()

    def hook(_log: Any, msg: Any) -> None:
        if msg.get_type() == "BAD_DATA":
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (ord("3"), ord("D")) or msg.get_msgId() < 0:
            return
        prev = last.get(src, -1)
        if prev != -1 and (prev + 1) % 256 != msg.get_seq():
            lost[src] += (msg.get_seq() - (prev + 1) % 256) % 256
        last[src] = msg.get_seq()
        packets[src] += 1

    with pymavlink_dialect(dialect_name):
        log = mavutil.mavlink_connection(str(path), dialect=dialect_name)
        log.message_hooks.append(hook)
        while (msg := log.recv_msg()) is not None:
            if msg.get_type() == "BAD_DATA":
                bad += 1
            else:
                counts[(msg.get_type(), msg.get_srcSystem(), msg.get_srcComponent())] += 1
        log.close()
    return Oracle(counts, bad, {s: (packets[s], lost[s]) for s in packets})
