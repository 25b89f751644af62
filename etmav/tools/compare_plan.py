"""What ``etmav compare`` flies: the controllers, seeds and fleet sizes as run specs, and each
spec's scenario as YAML text (values in, values out: no I/O here).

Two studies on one scenario:

- **pairs**: the scenario's own vehicles (the docking: one pair), every controller on every
  seed, on the channel given (``ideal`` by default);
- **fleet**: N = 1, 2, ... modules in one run on the radio channel, docking side by side in a row
  (the docking's spacing, centred on ``scenario.center_ned_m``), every fleet controller, the
  first seed.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import yaml

from etmav.core.errors import ParameterError

#: Side-by-side modules of side 0.1 m: centres sqrt(3)/10 apart (the docking's targets).
SPACING_M = 0.1 * math.sqrt(3.0)
MAX_FLEET = 16
PAIRS, FLEET = "pairs", "fleet"


@dataclass(frozen=True)
class Controller:
    """``event`` (the paper's send-on-delta + timer MPC) or ``periodic`` with its period."""

    trigger: str
    period_s: float | None = None

    @property
    def label(self) -> str:
        if self.period_s is None:
            return "event"
        return f"periodic {self.period_s:g} s ({1.0 / self.period_s:g} Hz)"

    @property
    def key(self) -> str:
        return "event" if self.period_s is None else f"periodic_{self.period_s:g}"


@dataclass(frozen=True)
class RunSpec:
    study: str
    controller: Controller
    seed: int
    vehicles: int | None  # None: the scenario's own
    channel: str  # "ideal" | "radio"

    @property
    def name(self) -> str:
        n = "" if self.vehicles is None else f"_n{self.vehicles}"
        return f"{self.study}_{self.controller.key}_s{self.seed}{n}_{self.channel}"


def parse_controllers(text: str, option: str) -> tuple[Controller, ...]:
    """``event,periodic:0.1,periodic:0.02`` -> the controllers, each once."""
    out: list[Controller] = []
    for item in (s.strip() for s in text.split(",")):
        if item == "event":
            c = Controller("event")
        elif item.startswith("periodic:"):
            try:
                period = float(item.split(":", 1)[1])
            except ValueError:
                period = math.nan
            if not (math.isfinite(period) and 0.001 <= period <= 10.0):
                raise ParameterError(
                    option,
                    f"must have periodic:PERIOD_S with 0.001 <= PERIOD_S <= 10, got {item!r}",
                )
            c = Controller("periodic", period)
        else:
            raise ParameterError(
                option, f"must list event or periodic:PERIOD_S items, got {item!r}"
            )
        if c in out:
            raise ParameterError(option, f"must list each controller once, got {item!r} twice")
        out.append(c)
    return tuple(out)


def parse_ints(text: str, option: str, lo: int, hi: int) -> tuple[int, ...]:
    """``1..5`` or ``1,3,8`` (or ``none``: empty) -> the integers, each in [lo, hi]."""
    if text.strip() == "none":
        return ()
    out: list[int] = []
    for part in (s.strip() for s in text.split(",")):
        try:
            if ".." in part:
                a, b = (int(v) for v in part.split("..", 1))
                out.extend(range(a, b + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise ParameterError(
                option, f"must be a list like 1..5 or 1,3,8, got {text!r}"
            ) from None
    if not out or any(not lo <= v <= hi for v in out):
        raise ParameterError(option, f"must have each value in {lo}..{hi}, got {text!r}")
    return tuple(dict.fromkeys(out))


def run_specs(
    controllers: tuple[Controller, ...],
    seeds: tuple[int, ...],
    channel: str,
    fleet_controllers: tuple[Controller, ...],
    fleet_sizes: tuple[int, ...],
) -> list[RunSpec]:
    specs = [RunSpec(PAIRS, c, s, None, channel) for c in controllers for s in seeds]
    seed = seeds[0] if seeds else 1
    specs += [RunSpec(FLEET, c, seed, n, "radio") for c in fleet_controllers for n in fleet_sizes]
    return specs


def scenario_text(doc: dict[str, Any], spec: RunSpec) -> str:
    """The scenario of ``spec`` from the parsed scenario ``doc``: its controller's trigger, its
    seed and (fleet) its row of N modules, as YAML."""
    out = copy.deepcopy(doc)
    ctl = out.setdefault("controller", {})
    ctl["trigger"] = spec.controller.trigger
    if spec.controller.period_s is None:
        ctl.pop("period_s", None)
    else:
        ctl["period_s"] = spec.controller.period_s
    out.setdefault("scenario", {})["seed"] = spec.seed
    if spec.vehicles is not None:
        out["vehicles"] = formation(out, spec.vehicles)
    return yaml.safe_dump(out, sort_keys=False)


def formation(doc: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """N modules side by side along east, centred on the scenario's centre, each spawned at
    random (``spawn: random``, the scenario's spawn box) like the docking's pair."""
    if not 1 <= n <= MAX_FLEET:
        raise ParameterError("vehicles", f"a fleet of 1..{MAX_FLEET}, got {n}")
    c = doc.get("scenario", {}).get("center_ned_m", [0.0, 0.0, -5.0])
    return [
        {
            "name": f"m{i + 1}",
            "spawn": "random",
            "target_ned_m": [float(c[0]), float(c[1]) + (i - (n - 1) / 2) * SPACING_M, float(c[2])],
        }
        for i in range(n)
    ]
