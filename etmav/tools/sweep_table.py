"""The sweep's table: one CSV row per point, keyed by the point's parameters.

CSV, not Parquet: a sweep appends each finished batch to the file and flushes it, so a killed
sweep keeps every point it finished and a re-run skips them; Parquet files cannot be appended
to (a directory of part files would be needed), and pyarrow would be a large dependency for
tables of a few MB (bench/sweep.py's 10,000 points: 3.6 MB of CSV) that pandas, polars and
spreadsheets read as they are. Floats are written by ``repr``, which reads back to the same
bits; an empty field is None (not measured, not applicable).

Columns: ``key``, the point's parameters (:class:`etmav.tools.sweep_space.SweepPoint`), then
its outcome (:class:`etmav.tools.sweep_points.SweepOutcome`).
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterable
from dataclasses import astuple, fields
from pathlib import Path
from typing import IO, Any

from etmav.core.errors import ConfigError
from etmav.core.files import write_text_atomic
from etmav.tools.sweep_points import SweepOutcome, SweepRow
from etmav.tools.sweep_space import SweepPoint

_POINT = fields(SweepPoint)
_OUTCOME = fields(SweepOutcome)
COLUMNS: tuple[str, ...] = ("key", *(f.name for f in _POINT), *(f.name for f in _OUTCOME))


def _optional(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    return lambda text: None if text == "" else parse(text)


# the dataclasses' annotations (strings under ``from __future__ import annotations``) -> parsers
_PARSERS: dict[str, Callable[[str], Any]] = {
    "str": str,
    "int": int,
    "float": float,
    "float | None": _optional(float),
    "int | None": _optional(int),
}


def _cell(value: object) -> object:
    return "" if value is None else value


def row_cells(row: SweepRow) -> list[object]:
    return [row.point.key, *map(_cell, astuple(row.point)), *map(_cell, astuple(row.outcome))]


def _parse(record: dict[str, str]) -> SweepRow:
    point = SweepPoint(*(_PARSERS[str(f.type)](record[f.name]) for f in _POINT))
    outcome = SweepOutcome(*(_PARSERS[str(f.type)](record[f.name]) for f in _OUTCOME))
    if point.key != record["key"]:
        raise ValueError(f"key {record['key']} does not match the row's parameters")
    return SweepRow(point, outcome)


def read_table(path: Path) -> tuple[list[SweepRow], int]:
    """The rows of an existing table and how many lines were unreadable (a killed write)."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header is None:
            return [], 0
        if tuple(header) != COLUMNS:
            raise ConfigError(
                "--out",
                f"{path} exists but is not a table of this sweep version (its columns differ); "
                "give another --out or remove the file",
            )
        rows: list[SweepRow] = []
        bad = 0
        for cells in reader:
            try:
                rows.append(_parse(dict(zip(COLUMNS, cells, strict=True))))
            except (ValueError, TypeError):  # a short line (zip's strict) or a bad number
                bad += 1
    return rows, bad


def write_table(path: Path, rows: Iterable[SweepRow]) -> None:
    """Replace the table by ``rows`` atomically (a temporary file renamed over it)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(COLUMNS)
    w.writerows(row_cells(r) for r in rows)
    write_text_atomic(path, buf.getvalue())


class TableAppender:
    """Appends rows to the table as they come, flushed after each call; a context manager."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] | None = None

    def __enter__(self) -> TableAppender:
        new = not self.path.exists() or self.path.stat().st_size == 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", newline="", encoding="utf-8")  # noqa: SIM115 - closed in __exit__
        if new:
            csv.writer(self._file).writerow(COLUMNS)
        return self

    def append(self, rows: Iterable[SweepRow]) -> None:
        assert self._file is not None, "use TableAppender as a context manager"
        csv.writer(self._file).writerows(row_cells(r) for r in rows)
        self._file.flush()

    def __exit__(self, *exc: object) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
