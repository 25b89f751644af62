"""See and copy the default configs that ship with etmav.

    etmav config list                 # the defaults, one line each
    etmav config show docking         # print one (YAML, with its comments)
    etmav config copy docking my.yaml # a copy to edit; then etmav sitl --config my.yaml

Every command that takes ``--config`` accepts a file or one of these names.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from etmav.core import defaults
from etmav.core.errors import ConfigError
from etmav.core.files import write_text_atomic


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)
    sub.add_parser("list", help="the default configs and what each is for")
    show = sub.add_parser("show", help="print a default config")
    show.add_argument("name", metavar="NAME", help=f"one of: {', '.join(defaults.names())}")
    copy = sub.add_parser("copy", help="write a default config to a file, to edit")
    copy.add_argument("name", metavar="NAME", help=f"one of: {', '.join(defaults.names())}")
    copy.add_argument(
        "dest", metavar="FILE", help="where to write it (a directory: NAME.yaml in it)"
    )
    copy.add_argument("--force", action="store_true", help="overwrite FILE if it exists")


def run(args: argparse.Namespace) -> int:
    if args.action == "list":
        width = max(len(n) for n in defaults.names())
        for name, (_, what) in defaults.DEFAULTS.items():
            print(f"{name:<{width}}  {what}")
        return 0
    text = defaults.default_text(args.name)
    if args.action == "show":
        print(text, end="")
        return 0
    dest = Path(args.dest)
    if dest.is_dir():
        dest = dest / f"{args.name}.yaml"
    if dest.exists() and not args.force:
        raise ConfigError("FILE", f"{dest} exists; pass --force to overwrite it")
    write_text_atomic(dest, text)  # whole or not at all; FileWriteError names the path
    print(f"wrote {dest}")
    return 0
