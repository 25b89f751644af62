"""The ``etmav`` command. Each sub-command lives in its own module exposing

``configure(parser: argparse.ArgumentParser) -> None`` and ``run(args: argparse.Namespace) -> int``,

so this file only dispatches. Exit codes: 0 success, 1 failure of the job, 2 bad usage or config,
4 interrupted (SIGINT, SIGTERM, SIGHUP): a command that starts processes or writes files takes the
signals itself (and says what it stopped); before it does, from the first moment of the process,
a signal ends it at once with exit 4 and one line, nothing started yet.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import signal
import sys
import threading
from collections.abc import Sequence
from typing import Any

from etmav import __version__
from etmav.core.errors import ConfigError, EtmavError

# name -> (module, one-line help)
_COMMANDS: dict[str, tuple[str, str]] = {
    "paper": (
        "etmav.tools.paper",
        "reproduce the paper's figure 1 (triple integrator, three disturbance levels)",
    ),
    "sim": ("sim.cli", "run the PX4-like MAVLink multirotor simulator"),
    "fly": (
        "etmav.tools.fly",
        "run the companion daemon against a PX4 autopilot (or the simulator)",
    ),
    "sitl": (
        "etmav.tools.sitl",
        "start the simulator and one daemon per vehicle; fly a scenario (docking)",
    ),
    "sweep": (
        "etmav.tools.sweep",
        "sweep the controller's parameters: messages per second against tracking error",
    ),
    "compare": (
        "etmav.tools.compare",
        "event-triggered against periodic MPC: messages, bytes, docking, fleets on one radio",
    ),
    "config": ("etmav.tools.config_cmd", "list, show or copy the default configs"),
    "keygen": ("etmav.tools.keygen", "make a MAVLink 2 signing key file (mode 0600)"),
    "planner": (
        "etmav.tools.planner",
        "serve the plan links of any number of vehicles (a planner process)",
    ),
    "rates": (
        "etmav.tools.rates",
        "message rates of tlogs: per type, sender and direction; gaps, losses, bytes on the wire",
    ),
}


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser: every command listed, and the one ``argv`` names (all without ``argv``)
    configured by its module. Only that module is imported: a daemon started as ``etmav fly``
    does not load the simulator, the sweep and the plots (1.4 s of CPU each start, measured)."""
    parser = argparse.ArgumentParser(
        prog="etmav",
        description=(
            "Event-triggered multi-mode MPC (Casau et al.) for multirotors: the controller, "
            "a PX4 offboard companion daemon, and a PX4-like simulator."
        ),
    )
    parser.add_argument("--version", action="version", version=f"etmav {__version__}")
    subs = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = _command(argv)
    for name, (module_name, help_text) in _COMMANDS.items():
        if chosen is None or name == chosen:
            try:
                module = importlib.import_module(module_name)
            except ModuleNotFoundError as exc:
                if exc.name != module_name:
                    raise
                continue  # that part of etmav is not installed in this build
        elif importlib.util.find_spec(module_name) is None:
            continue
        else:
            subs.add_parser(name, help=help_text)  # listed; configured when it is the one
            continue
        doc = (module.__doc__ or help_text).strip()
        sub = subs.add_parser(
            name,
            help=help_text,
            description=doc,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        module.configure(sub)
        sub.set_defaults(_module=module)
    return parser


def _command(argv: Sequence[str] | None) -> str | None:
    """The command ``argv`` names (None: none or not known, and every command is configured)."""
    if argv is None:
        return None
    first = next((a for a in argv if not a.startswith("-")), None)
    return first if first in _COMMANDS else None


#: The documented exit code of a run a stop signal ended (etmav.core.exits.EXIT_INTERRUPTED; not
#: imported: this module stays light until the command is known).
EXIT_INTERRUPTED = 4
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class _Interrupted(BaseException):  # noqa: N818 - a stop request before the command took over
    def __init__(self, signum: int) -> None:
        self.name = signal.Signals(signum).name
        super().__init__(self.name)


def _early(signum: int, _frame: Any) -> None:
    raise _Interrupted(signum)


def main(argv: Sequence[str] | None = None) -> int:
    if threading.current_thread() is not threading.main_thread():
        return _main(argv, [])
    before = {s: signal.signal(s, _early) for s in STOP_SIGNALS}
    began: list[str] = []
    try:
        return _main(argv, began)
    except _Interrupted as exc:
        if began:  # a command that does not take the signals itself
            print(f"etmav {began[0]}: interrupted by {exc.name}", file=sys.stderr)
        else:
            print(
                f"etmav: interrupted by {exc.name} before it began: nothing started",
                file=sys.stderr,
            )
        return EXIT_INTERRUPTED
    finally:
        for s, h in before.items():
            signal.signal(s, h)


def _main(argv: Sequence[str] | None, began: list[str]) -> int:
    """The command ``argv`` names, run (``began`` gets its name as it starts)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    began.append(args.command)
    try:
        return int(args._module.run(args) or 0)
    except ConfigError as exc:
        print(f"etmav {args.command}: config error: {exc}", file=sys.stderr)
        return 2
    except EtmavError as exc:
        print(f"etmav {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
