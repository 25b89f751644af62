"""Make a MAVLink 2 signing key: 32 random bytes as 64 hex digits in FILE, readable by its owner
only (mode 0600); or, with ``--from SECRET --vehicle NAME``, the key of one vehicle derived from a
shared secret (HMAC-SHA256 of the secret and the name), so that every vehicle's link has its own
key while one secret is kept.

    etmav keygen fleet.secret                                       # once, for the fleet
    etmav keygen left.key --from fleet.secret --vehicle left       # for left's PX4 and companion
    etmav keygen left.plan.key --from fleet.secret --vehicle left --plan   # left's plan link
    etmav fly --signing-key left.key ...         # or session.signing.key_file in the config
    etmav sim --signing-key left.key             # the simulator signs and checks with it too
    etmav fly --planner udpout:HOST:PORT --plan-signing-key left.plan.key ...
    etmav planner --plan-key left=left.plan.key --plan-key right=right.plan.key ...

Give each vehicle its own key (derived or random): with one key for all, one companion's genuine
frames replayed into another vehicle are accepted there. A plan link (``--plan``) has a key of its
own too, derived with another label: the planner holds only the plan keys, so it cannot speak on
any autopilot link, and no companion can speak for another vehicle at the planner. The key itself
is never printed, logged or written anywhere else.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from etmav.core.errors import ConfigError, EtmavError
from etmav.mav.signing import derive_key, read_key, write_key


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="where to write the key")
    parser.add_argument("--force", action="store_true", help="replace FILE if it exists")
    parser.add_argument(
        "--from",
        dest="secret",
        metavar="SECRET",
        help="derive the key from this key file (a fleet's shared secret) and --vehicle",
    )
    parser.add_argument("--vehicle", metavar="NAME", help="the vehicle whose key is derived")
    parser.add_argument(
        "--plan",
        action="store_true",
        help="derive the vehicle's plan-link key (its companion and the planner), not its "
        "autopilot link's",
    )


def run(args: argparse.Namespace) -> int:
    path = Path(args.file)
    if path.exists() and not args.force:
        raise ConfigError("FILE", f"{path} exists; pass --force to replace it")
    if (args.secret is None) != (args.vehicle is None):
        given, missing = (
            ("--from", "--vehicle") if args.vehicle is None else ("--vehicle", "--from")
        )
        raise ConfigError(missing, f"must be given with {given} (a derived key needs both)")
    key = None
    if args.secret is not None:
        if not args.vehicle:
            raise ConfigError("--vehicle", "must not be empty")
        role = "plan" if args.plan else "vehicle"
        key = derive_key(read_key(args.secret, "--from"), args.vehicle, role=role)
    elif args.plan:
        raise ConfigError("--plan", "must be given with --from and --vehicle (it derives a key)")
    try:
        write_key(path, key)
    except OSError as exc:
        raise EtmavError(f"cannot write {path}: {exc.strerror or exc}") from exc
    link = "plan-link " if args.plan else ""
    how = "a signing key" if key is None else f"{args.vehicle}'s {link}signing key"
    print(f"wrote {how} to {path} (mode 0600)")
    return 0
