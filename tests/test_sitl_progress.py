"""What `etmav sitl` shows while it flies: read from the daemons' progress files, drawn at most
once a second (a clock of the test's own), in place on a terminal, as plain lines elsewhere."""

from __future__ import annotations

import io
import json
from pathlib import Path

from etmav.tools.sitl_progress import ProgressLine, describe


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def _progress(out: Path, name: str, phase: str, dist: float | None, speed: float | None) -> None:
    body = {"phase": phase, "finished": False, "target_error_m": dist, "speed_m_s": speed}
    (out / f"{name}.progress.json").write_text(json.dumps(body))


def test_each_vehicle_is_told_by_phase_distance_and_speed() -> None:
    assert describe("left", None) == "left starting"
    assert describe("left", {"phase": "configure", "target_error_m": None}) == "left configure"
    flying = {"phase": "flying", "target_error_m": 0.8249, "speed_m_s": 0.31}
    assert describe("left", flying) == "left flying, 0.82 m to go at 0.31 m/s"


def test_plain_lines_once_a_second_and_only_when_something_changed(tmp_path: Path) -> None:
    clock, stream = Clock(), io.StringIO()
    shown = ProgressLine(tmp_path, ["left", "right"], stream, clock)
    shown.tick()
    _progress(tmp_path, "left", "launch", 1.9, 0.0)
    clock.t += 0.5
    shown.tick()  # within the second: nothing drawn
    clock.t += 0.5
    shown.tick()
    clock.t += 1.0
    shown.tick()  # the same words: no new line
    shown.close()
    assert stream.getvalue().splitlines() == [
        "  0.0 s  left starting; right starting",
        "  1.0 s  left launch, 1.90 m to go at 0.00 m/s; right starting",
    ]


def test_on_a_terminal_one_line_is_redrawn_and_ended(tmp_path: Path) -> None:
    clock, stream = Clock(), Terminal()
    shown = ProgressLine(tmp_path, ["left"], stream, clock)
    _progress(tmp_path, "left", "flying", 0.5, 0.2)
    shown.tick()
    _progress(tmp_path, "left", "done", 0.0, 0.0)
    clock.t += 1.0
    shown.tick()
    shown.close()
    text = stream.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and text.count("\n") == 1
    assert text.split("\r")[-1].strip() == "1 s  left done, 0.00 m to go at 0.00 m/s"
