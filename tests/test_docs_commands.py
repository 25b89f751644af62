"""Every ``etmav`` command that docs/real-vehicle.md shows runs as written where it needs no
hardware (the keys made, the scenario copied: in a folder of the test's own, ``/etc/etmav``
replaced by it) and is a command line etmav's own parser takes where it does (a serial port, a
PX4, a planner host): nothing in the guide is a command that does not exist."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from etmav.tools.cli import build_parser, main

REPO = Path(__file__).resolve().parents[1]
GUIDE = REPO / "docs" / "real-vehicle.md"
#: what the guide runs on a companion or a PX4 (a port, a router, a planner host): parsed only
NEEDS_HARDWARE = ("fly", "planner")
#: what needs nothing but a folder: run
KEYS_AND_FILES = ("keygen", "config")


def _commands() -> list[list[str]]:
    """The ``etmav`` command lines of the guide's code blocks and of its inline code, in order
    (continued lines joined; ``sudo PATH/etmav`` taken as ``etmav``)."""
    text = GUIDE.read_text()
    lines: list[str] = []
    for block in re.findall(r"^```[a-z]*\n(.*?)^```", text, flags=re.DOTALL | re.MULTILINE):
        lines += block.replace("\\\n", " ").splitlines()
    # inline: the whole commands (a key, a config copied); a daemon's mentioned in passing
    # (`etmav fly --preflight`) is not a command line
    inline = [c.split() for c in re.findall(r"`(etmav [^`]+)`", text)]
    lines += [
        " ".join(c)
        for c in inline
        if len(c) > 2 and c[1] in KEYS_AND_FILES and not c[2].startswith("-")
    ]
    out = []
    for line in lines:
        line = re.sub(r"^sudo \S*/bin/etmav ", "etmav ", line.strip())
        line = line.split("  #")[0].strip()
        if line.startswith("etmav ") and "..." not in line:
            out.append(shlex.split(line)[1:])
    return out


COMMANDS = _commands()


def test_the_guide_shows_the_commands_it_is_about() -> None:
    kinds = {c[0] for c in COMMANDS}
    assert {"keygen", "fly", "planner", "config"} <= kinds, kinds
    assert any("--plan" in c for c in COMMANDS if c[0] == "keygen")


@pytest.mark.parametrize("words", [c for c in COMMANDS if c[0] in NEEDS_HARDWARE], ids=" ".join)
def test_each_command_for_a_vehicle_is_one_etmav_takes(words: list[str]) -> None:
    args = build_parser(words).parse_args(words)
    assert args.command == words[0]


def test_the_keys_and_the_scenario_are_made_as_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    ran = 0
    for words in COMMANDS:
        if words[0] not in KEYS_AND_FILES:
            continue
        local = [w.replace("/etc/etmav/", f"{tmp_path}/") for w in words]
        if local[0] == "keygen" and Path(local[1]).exists():
            continue  # the same key shown twice (a table and a block): made once
        assert main(local) == 0, (local, capsys.readouterr())
        ran += 1
    assert ran >= 4
    made = {p.name for p in tmp_path.iterdir()}
    assert {"fleet.secret", "left.key", "right.key", "left.plan.key", "scenario.yaml"} <= made
    for key in ("fleet.secret", "left.key", "left.plan.key"):
        assert (tmp_path / key).stat().st_mode & 0o777 == 0o600
