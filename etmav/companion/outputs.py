"""The outputs writer: one flight's files in ``OUT``, written as the flight goes.

``NAME_trace.csv`` (one row per controlled setpoint, columns
:data:`~etmav.companion.recorder.TRACE_COLUMNS`),
``NAME_events.csv`` (one row per event), ``NAME_latency.csv`` (telemetry-to-setpoint seconds)
are appended as rows come and flushed every :meth:`OutputsWriter.flush`; ``NAME.json`` (the
:class:`~etmav.companion.recorder.FlightResult`) is written at the end. A killed daemon loses at
most the rows since the last flush.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any, TextIO

from etmav.companion.recorder import EVENT_COLUMNS, TRACE_COLUMNS, FlightResult


class OutputsWriter:
    def __init__(self, out_dir: str | Path, name: str) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        self._files: list[TextIO] = []
        self._trace = csv.writer(self._open("trace.csv", TRACE_COLUMNS))
        self._events = csv.writer(self._open("events.csv", EVENT_COLUMNS))
        self._latency = self._open("latency.csv", ("telemetry_to_setpoint_s",))

    def _open(self, suffix: str, header: tuple[str, ...]) -> TextIO:
        f = open(self.dir / f"{self.name}_{suffix}", "w", newline="")  # noqa: SIM115 - closed in close()
        f.write(",".join(header) + "\n")
        self._files.append(f)
        return f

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
        for f in self._files:
            f.flush()

    def write_result(self, result: FlightResult) -> None:
        path = self.dir / f"{self.name}.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(result.as_json(), indent=1) + "\n")
        tmp.replace(path)  # a reader never sees half a file

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files.clear()
