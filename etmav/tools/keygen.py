"""Make a MAVLink 2 signing key: 32 random bytes as 64 hex digits in FILE, readable by its owner
only (mode 0600).

    etmav keygen vehicle.key
    etmav fly --signing-key vehicle.key ...      # or session.signing.key_file in the config
    etmav sim --signing-key vehicle.key          # the simulator signs and checks with it too

The key itself is never printed, logged or written anywhere else.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from etmav.core.errors import ConfigError, EtmavError
from etmav.mav.signing import write_key


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="where to write the key")
    parser.add_argument("--force", action="store_true", help="replace FILE if it exists")


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if path.exists() and not args.force:
        raise ConfigError("FILE", f"{path} exists; pass --force to replace it")
    try:
        write_key(path)
    except OSError as exc:
        raise EtmavError(f"cannot write {path}: {exc.strerror or exc}") from exc
    print(f"wrote a signing key to {path} (mode 0600)")
    return 0
