"""The planner in a process of its own: one UDP socket that serves the plan links of any number
of vehicles (their daemons run ``etmav fly --planner udpout:HOST:PORT``), keyed by system id and
axis, every plan and report across a shared channel model and into the accounting.

    etmav planner --listen udpin:127.0.0.1:15000 --config docking --channel radio --out out/planner

Writes into OUT: ``messages.csv`` and ``NAME_messages.csv`` (one row per message: kind, link,
direction, vehicle, axis, enqueue, start of sending and delivery times on the channel's clock,
its fate and wire bytes including MAVLink 2 framing) and ``planner.json`` (totals per vehicle
and kind, the largest queueing delay, what was refused), flushed every second. SIGINT/SIGTERM
stop it.

The channel (``--channel radio``): the capacity of a 57,600-baud telemetry radio (5,760 B/s at
8N1; ``--capacity``), a propagation latency, seeded loss and a queue ordered by ``--policy``
(``fifo``, or ``priority``: plans first, a stale message of an axis replaced by its successor).
``ideal``: no model, everything at once (the accounting still counts every message).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from pathlib import Path
from typing import Any

from etmav.core.clock import MonotonicClock, wall_time
from etmav.core.errors import ConfigError, options
from etmav.core.scenario import load_scenario
from etmav.mav.signing import read_key
from etmav.scheduler.channel import POLICIES, RADIO_BYTES_S, ChannelConfig


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen", required=True, metavar="URL", help="udpin:HOST:PORT to serve on"
    )
    parser.add_argument(
        "--config", default="docking", metavar="FILE|NAME", help="scenario (its controller)"
    )
    parser.add_argument(
        "--out", default="out/planner", metavar="DIR", help="the accounting's files"
    )
    parser.add_argument(
        "--speed",
        type=float,
        default=1.0,
        metavar="F",
        help="the vehicles' clocks run F times real time",
    )
    parser.add_argument(
        "--plan-key",
        action="append",
        default=[],
        metavar="NAME=FILE",
        help="sign vehicle NAME's plan link with the key in FILE (etmav keygen --plan) and "
        "accept its reports only so signed; given for one vehicle, needed for each (the others "
        "are refused); none: unsigned",
    )
    configure_channel(parser.add_argument_group("the shared channel"))
    parser.add_argument(
        "--ready-fd",
        type=int,
        metavar="FD",
        help="write a line to this file descriptor once listening",
    )
    parser.add_argument(
        "-v", "--verbose", action="store_true", help="log every vehicle and refusal"
    )


def configure_channel(ch: Any) -> None:
    """The channel's options (shared with etmav sitl)."""
    ch.add_argument(
        "--channel",
        choices=("ideal", "radio"),
        default="ideal",
        help="no model, or a radio (default ideal)",
    )
    ch.add_argument(
        "--capacity",
        type=float,
        default=RADIO_BYTES_S,
        metavar="B/S",
        help=f"bytes a second (default {RADIO_BYTES_S:g}: 57,600 baud, 8N1)",
    )
    ch.add_argument(
        "--latency",
        type=float,
        default=0.005,
        metavar="S",
        help="propagation delay (default 0.005 s)",
    )
    ch.add_argument(
        "--loss",
        type=float,
        default=0.0,
        metavar="P",
        help="probability a message is lost (default 0)",
    )
    ch.add_argument(
        "--policy", choices=POLICIES, default="fifo", help="the queue's order (default fifo)"
    )
    ch.add_argument("--loss-seed", type=int, default=0, metavar="SEED", help="the loss's seed")


#: the channel's parameters and the options that set them (errors name the option)
CHANNEL_OPTIONS = {
    "capacity_bytes_s": "--capacity",
    "latency_s": "--latency",
    "loss": "--loss",
    "policy": "--policy",
}


def channel_config(args: argparse.Namespace) -> ChannelConfig | None:
    """The channel the options describe; None for ``--channel ideal``."""
    if args.channel != "radio":
        return None
    return ChannelConfig(args.capacity, args.latency, args.loss, args.policy, args.loss_seed)


def plan_keys(
    given: list[str], names: dict[int, str]
) -> dict[int, tuple[bytes, int, float]] | None:
    """``--plan-key NAME=FILE``s as the server's signing (per system id; None: none given)."""
    if not given:
        return None
    ids = {name: sysid for sysid, name in names.items()}
    out: dict[int, tuple[bytes, int, float]] = {}
    now = wall_time()
    for item in given:
        name, sep, path = item.partition("=")
        if not sep or not path:
            raise ConfigError("--plan-key", f"must be NAME=FILE, got {item!r}")
        if name not in ids:
            raise ConfigError(
                "--plan-key", f"{name!r} is no vehicle of the scenario ({', '.join(ids)})"
            )
        if ids[name] in out:
            raise ConfigError("--plan-key", f"{name!r} given twice")
        out[ids[name]] = (read_key(path, "--plan-key"), 0, now)
    return out


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr)
    scenario = load_scenario(args.config)
    names = {i + 1: v.name for i, v in enumerate(scenario.vehicles)}
    with options({"speed": "--speed"} | CHANNEL_OPTIONS):
        clock = MonotonicClock(args.speed)
        channel = channel_config(args)
    signing = plan_keys(args.plan_key, names)
    from etmav.tools.planner_server import PlannerServer  # the controller: only when serving

    server = PlannerServer(
        scenario.daemon,
        args.listen,
        clock,
        Path(args.out),
        channel=channel,
        signing=signing,
        names=names,
    )

    def stop(signum: int, frame: Any) -> None:
        server.stop = True

    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, stop)
    if args.ready_fd is not None:
        try:
            os.write(args.ready_fd, b"ready\n")
            os.close(args.ready_fd)
        except OSError as exc:
            raise ConfigError(
                "--ready-fd", f"cannot write to file descriptor {args.ready_fd}: {exc}"
            ) from exc
    print(f"etmav planner: serving on {args.listen}", file=sys.stderr)
    server.run()
    return 0
