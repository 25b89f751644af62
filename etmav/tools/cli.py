"""The ``etmav`` command. Each sub-command lives in its own module exposing

``configure(parser: argparse.ArgumentParser) -> None`` and ``run(args: argparse.Namespace) -> int``,

so this file only dispatches. Exit codes: 0 success, 1 failure of the job, 2 bad usage or config.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Sequence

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


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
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
