"""The outputs writer: one flight's files in ``OUT``, written as the flight goes.

``NAME_trace.csv`` (one row per controlled setpoint, columns
:data:`~etmav.companion.recorder.TRACE_COLUMNS`),
``NAME_events.csv`` (one row per event), ``NAME_latency.csv`` (telemetry-to-setpoint seconds)
are appended as rows come and flushed every :meth:`OutputsWriter.flush`; ``NAME.json`` (the
:class:`~etmav.companion.recorder.FlightResult`) is written at the end, into space kept free for it
from the start (``.NAME.reserve``, :class:`~etmav.core.files.SpaceReserve`): a disk that the tlog
and the trace fill still takes the result. A killed daemon loses at most the rows since the last
flush.

The rows are formatted into memory on the caller's thread; the files are written on a file
thread (:class:`~etmav.core.file_worker.FileWorker`), so that a stalling disk never holds up the
daemon's loop. :meth:`OutputsWriter.wait`: until everything handed over is in the files;
:meth:`OutputsWriter.close` waits.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
from pathlib import Path
from typing import Any, TextIO

from etmav.companion.recorder import EVENT_COLUMNS, TRACE_COLUMNS, FlightResult
from etmav.core import file_worker
from etmav.core.file_worker import FileWorker
from etmav.core.files import SpaceReserve, write_text_atomic

#: The phases in which a flight is in progress: a daemon started again joins it.
IN_PROGRESS = ("takeoff", "launch", "flying", "waiting")
#: The space kept free for the result (``NAME.json`` is 6 kB for a docking, a long flight's
#: events make it larger) and the last progress file.
RESULT_RESERVE_BYTES = 128 * 1024


class OutputsWriter:
    """``append``: a daemon started again on a flight in progress adds to the files."""

    def __init__(
        self,
        out_dir: str | Path,
        name: str,
        *,
        append: bool = False,
        files: FileWorker | None = None,
    ) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        self._append = append
        self._worker = files if files is not None else file_worker.shared()
        #: each file, and the rows formatted for it since the last flush
        self._files: list[tuple[TextIO, io.StringIO]] = []
        #: the space kept for the result (taken first: the files below fill the disk later)
        self.reserve = SpaceReserve(self.dir, name, RESULT_RESERVE_BYTES)
        self.reserve.take()
        self._trace = csv.writer(self._open("trace.csv", TRACE_COLUMNS))
        self._events = csv.writer(self._open("events.csv", EVENT_COLUMNS))
        self._latency = self._open("latency.csv", ("telemetry_to_setpoint_s",))

    def _open(self, suffix: str, header: tuple[str, ...]) -> io.StringIO:
        path = self.dir / f"{self.name}_{suffix}"
        keep = self._append and path.exists()
        f = open(path, "a" if keep else "w", newline="")  # noqa: SIM115 - closed in close()
        rows = io.StringIO(newline="")
        if not keep:
            rows.write(",".join(header) + "\n")
        self._files.append((f, rows))
        return rows

    # -- RecordSink -----------------------------------------------------------------------------
    def trace(self, row: tuple[float, ...]) -> None:
        self._trace.writerow([f"{x:.6g}" for x in row])

    def event(self, row: tuple[Any, ...]) -> None:
        t, axis, reason, before, mode, p, v, a = row
        self._events.writerow(
            [f"{t:.4f}", axis, reason, before, mode, f"{p:.5f}", f"{v:.5f}", f"{a:.5f}"]
        )

    def latency(self, seconds: float) -> None:
        self._latency.write(f"{seconds:.7f}\n")

    # -- the end --------------------------------------------------------------------------------
    def flush(self) -> None:
        """The rows so far, handed to the file thread."""
        for f, rows in self._files:
            text = rows.getvalue()
            if text:
                rows.seek(0)
                rows.truncate()
                self._worker.submit(functools.partial(_append, f, text))

    def wait(self) -> None:
        """Until everything handed over is in the files."""
        self._worker.wait()

    def write_result(self, result: FlightResult) -> None:
        """The flight's result (``NAME.json``), in the space kept for it (:attr:`reserve`: a
        full disk still takes the result the flight ends with), with the number of the
        process's file writes that failed (``file_write_errors``: its tlog, trace or log is
        incomplete)."""
        self.flush()
        self._worker.wait()  # every row handed over is written, or its failure counted
        doc = {**result.as_json(), "file_write_errors": self._worker.errors}
        text = json.dumps(doc, indent=1) + "\n"
        path = self.dir / f"{self.name}.json"
        self._worker.submit(functools.partial(_release_then_replace, self.reserve, path, text))

    def write_progress(
        self,
        phase: str,
        finished: bool,
        *,
        target_error_m: float | None = None,
        speed_m_s: float | None = None,
        signing_timestamp: int | None = None,
    ) -> None:
        """Where the flight is (``NAME.progress.json``, about once a second): a daemon started
        again reads its phase, ``etmav sitl`` shows it with the distance to the target and the
        speed (null while not known)."""
        self._write_json(
            self.progress_path(self.dir, self.name),
            {
                "phase": phase,
                "finished": finished,
                "target_error_m": _known(target_error_m),
                "speed_m_s": _known(speed_m_s),
                "signing_timestamp": signing_timestamp,
            },
        )

    @staticmethod
    def progress_path(out_dir: Path, name: str) -> Path:
        return out_dir / f"{name}.progress.json"

    @classmethod
    def in_progress(cls, out_dir: str | Path, name: str) -> str | None:
        """The phase of a flight this daemon left unfinished in ``out_dir``, None if none."""
        try:
            p = json.loads(cls.progress_path(Path(out_dir), name).read_text())
        except (OSError, ValueError):
            return None
        if not isinstance(p, dict) or p.get("finished", True) or p.get("phase") not in IN_PROGRESS:
            return None
        return str(p["phase"])

    @classmethod
    def signing_timestamp(cls, out_dir: str | Path, name: str) -> int | None:
        """The newest signature timestamp the last run of this daemon in ``out_dir`` recorded
        (about once a second), None if none."""
        try:
            p = json.loads(cls.progress_path(Path(out_dir), name).read_text())
        except (OSError, ValueError):
            return None
        stamp = p.get("signing_timestamp") if isinstance(p, dict) else None
        return stamp if isinstance(stamp, int) and stamp >= 0 else None

    def _write_json(self, path: Path, obj: object) -> None:
        self._worker.submit(functools.partial(_replace, path, json.dumps(obj, indent=1) + "\n"))

    def close(self) -> None:
        """The rows still in memory written, the files closed, the reserve given back: waits for
        the file thread."""
        self.flush()
        for f, _ in self._files:
            self._worker.submit(f.close)
        self._files.clear()
        self._worker.submit(self.reserve.release)
        self._worker.wait()


def _append(f: TextIO, text: str) -> None:
    f.write(text)
    f.flush()


def _replace(path: Path, text: str) -> None:
    write_text_atomic(path, text)  # a reader never sees half a file


def _release_then_replace(reserve: SpaceReserve, path: Path, text: str) -> None:
    reserve.release()
    write_text_atomic(path, text)


def _known(x: float | None) -> float | None:
    """A finite value, else None (null in JSON: not known yet)."""
    return x if x is not None and math.isfinite(x) else None
