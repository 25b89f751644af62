"""The points of a sweep: the axes, a grid or a seeded random sample over them, each point's key.

Axes: the trigger kind (``event``: the paper's event trigger; ``periodic:P``: periodic MPC, a
re-plan every P seconds), δ, τ̄, ε̄, the ratio ε/ε̄, the max jerk, the disturbance amplitude ρ and
the seed. A float axis is written as values (``0.05``), evenly spaced values (``LO:HI:N``, both
ends included) or, for a random sample only, a uniform range (``LO:HI``); seeds as integers and
half-open ranges (``0:100`` is 0 to 99).

- Grid: every combination, in the order trigger, δ, τ̄, ε̄, ε/ε̄, max jerk, ρ, seed (the seed
  varies fastest).
- Random sample of N points: ``numpy.random.default_rng(sample_seed)`` draws, point after point,
  one value per axis in the same order: uniform over a range, uniformly among listed values.
  Points drawn twice are kept once.

Periodic points have no δ and no τ̄ (periodic MPC re-plans on the clock alone): their δ and τ̄
are None, and the grid does not repeat them over those axes.

Initial states: seed s draws x(0) = (position, velocity, acceleration) uniformly from
[−W, W]³ with ``numpy.random.default_rng(s)`` (W = ``x0_box``; 1 by default, the box the docking
scenario draws its spawns from), so a seed is the same initial state for every controller
setting and in every sweep.

A point's key is a digest of all of its parameters (and of the run settings): a table keyed by
it tells which points are finished.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import astuple, dataclass, fields, replace
from itertools import product

import numpy as np

from etmav.core.errors import ConfigError

TRIGGER_EVENT = "event"
PERIODIC_PREFIX = "periodic:"
RUNNER_CLOSED_LOOP = "closed_loop"


@dataclass(frozen=True)
class Axis:
    """Values of one float axis; ``span`` (lo, hi): a uniform range instead (random samples)."""

    option: str
    values: tuple[float, ...] = ()
    span: tuple[float, float] | None = None


@dataclass(frozen=True)
class SweepPoint:
    """One setting of the controller, one disturbance and one initial state, and how it runs."""

    trigger: str
    delta: float | None
    tau_bar: float | None
    eps_bar: float
    eps_ratio: float
    max_jerk: float
    rho: float
    seed: int
    horizon_s: float
    x0_box: float
    disturbance_rad_s: float
    max_jumps: int
    runner: str = RUNNER_CLOSED_LOOP

    @property
    def eps(self) -> float:
        """ε = ratio · ε̄."""
        return self.eps_ratio * self.eps_bar

    @property
    def period_s(self) -> float | None:
        """The re-plan period of a periodic point; None for the event trigger."""
        return period_of(self.trigger)

    @property
    def key(self) -> str:
        """16 hex digits of a BLAKE2b digest of every parameter (floats by their repr)."""
        text = "|".join(f"{f.name}={v!r}" for f, v in zip(fields(self), astuple(self), strict=True))
        return hashlib.blake2b(text.encode(), digest_size=8).hexdigest()

    def initial_state(self) -> tuple[float, float, float]:
        """x(0) drawn from the seed (see the module docstring)."""
        x = np.random.default_rng(self.seed).uniform(-self.x0_box, self.x0_box, size=3)
        return (float(x[0]), float(x[1]), float(x[2]))


@dataclass(frozen=True)
class RunSettings:
    """What every point of a sweep shares: horizon, initial-state box, disturbance, runner."""

    horizon_s: float = 10.0
    x0_box: float = 1.0
    disturbance_rad_s: float = 0.2 * math.pi
    max_jumps: int = 10_000
    runner: str = RUNNER_CLOSED_LOOP


@dataclass(frozen=True)
class SweepSpace:
    """The axes of a sweep; :meth:`grid` and :meth:`sample` turn them into points."""

    triggers: tuple[str, ...]
    delta: Axis
    tau_bar: Axis
    eps_bar: Axis
    eps_ratio: Axis
    max_jerk: Axis
    rho: Axis
    seeds: tuple[int, ...]

    def _float_axes(self) -> tuple[Axis, ...]:
        return (self.delta, self.tau_bar, self.eps_bar, self.eps_ratio, self.max_jerk, self.rho)

    def grid(self, run: RunSettings) -> list[SweepPoint]:
        """Every combination (a periodic point once per ε̄, ε/ε̄, jerk, ρ, seed)."""
        for axis in self._float_axes():
            if axis.span is not None:
                lo, hi = axis.span
                raise ConfigError(
                    axis.option,
                    f"{lo!r}:{hi!r} is a uniform range, which only a random sample can draw "
                    "from (--random N); a grid needs values or LO:HI:N",
                )
        points: list[SweepPoint] = []
        for kind in self.triggers:
            periodic = period_of(kind) is not None
            deltas = (None,) if periodic else self.delta.values
            taus = (None,) if periodic else self.tau_bar.values
            for d, tb, eb, er, j, r, s in product(
                deltas,
                taus,
                self.eps_bar.values,
                self.eps_ratio.values,
                self.max_jerk.values,
                self.rho.values,
                self.seeds,
            ):
                points.append(SweepPoint(kind, d, tb, eb, er, j, r, s, *astuple(run)))
        return points

    def sample(self, n: int, sample_seed: int, run: RunSettings) -> list[SweepPoint]:
        """n seeded random draws (see the module docstring); a point drawn twice is kept once."""
        rng = np.random.default_rng(sample_seed)
        points: dict[str, SweepPoint] = {}
        for _ in range(n):
            kind = self.triggers[int(rng.integers(len(self.triggers)))]
            d, tb, eb, er, j, r = (_draw(rng, axis) for axis in self._float_axes())
            s = self.seeds[int(rng.integers(len(self.seeds)))]
            event = period_of(kind) is None
            p = SweepPoint(
                kind, d if event else None, tb if event else None, eb, er, j, r, s, *astuple(run)
            )
            points.setdefault(p.key, p)
        return list(points.values())


def _draw(rng: np.random.Generator, axis: Axis) -> float:
    if axis.span is not None:
        return float(rng.uniform(axis.span[0], axis.span[1]))
    return axis.values[int(rng.integers(len(axis.values)))]


def with_runner(points: Sequence[SweepPoint], runner: str) -> list[SweepPoint]:
    return [replace(p, runner=runner) for p in points]


# -- parsing the command line's axis values ----------------------------------------------------


def period_of(kind: str) -> float | None:
    """The period of ``periodic:P``; None for ``event``."""
    return None if kind == TRIGGER_EVENT else float(kind[len(PERIODIC_PREFIX) :])


def parse_trigger(text: str) -> str:
    """``event`` or ``periodic:P`` (P a finite number of seconds > 0), in canonical spelling."""
    if text == TRIGGER_EVENT:
        return text
    if text.startswith(PERIODIC_PREFIX):
        try:
            period = float(text[len(PERIODIC_PREFIX) :])
        except ValueError:
            period = math.nan
        if math.isfinite(period) and period > 0:
            return f"{PERIODIC_PREFIX}{period!r}"
        raise ConfigError(
            "--trigger",
            f"{text!r}: the period must be a finite number of seconds > 0 (e.g. periodic:0.1)",
        )
    raise ConfigError("--trigger", f"unknown kind {text!r}: use event or periodic:PERIOD_S")


@dataclass(frozen=True)
class Rule:
    """Bounds of an axis: lo < v (or lo <= v with ``lo_closed``), v < hi where hi is given."""

    lo: float
    lo_closed: bool = False
    hi: float | None = None

    def holds(self, v: float) -> bool:
        above = v >= self.lo if self.lo_closed else v > self.lo
        return math.isfinite(v) and above and (self.hi is None or v < self.hi)

    def text(self) -> str:
        lo = f">= {self.lo:g}" if self.lo_closed else f"> {self.lo:g}"
        hi = "" if self.hi is None else f" and < {self.hi:g}"
        return f"a finite number {lo}{hi}"


def _number(option: str, text: str, rule: Rule) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ConfigError(option, f"{text!r} is not a number") from None
    if not rule.holds(v):
        raise ConfigError(option, f"{text!r}: every value must be {rule.text()}")
    return v


def parse_axis(option: str, texts: Sequence[str], rule: Rule) -> Axis:
    """Values, ``LO:HI:N`` or (alone) a range ``LO:HI``; each checked against ``rule``."""
    values: list[float] = []
    for text in texts:
        parts = text.split(":")
        if len(parts) == 1:
            values.append(_number(option, text, rule))
        elif len(parts) == 2:
            lo, hi = (_number(option, p, rule) for p in parts)
            if not lo < hi or len(texts) != 1:
                raise ConfigError(
                    option, f"{text!r}: a range LO:HI needs LO < HI and must be the only value"
                )
            return Axis(option, span=(lo, hi))
        elif len(parts) == 3:
            values.extend(_linspace(option, text, parts, rule))
        else:
            raise ConfigError(option, f"{text!r}: write V, LO:HI:N or LO:HI")
    if not values:
        raise ConfigError(option, "needs at least one value")
    return Axis(option, values=tuple(dict.fromkeys(values)))


def _linspace(option: str, text: str, parts: list[str], rule: Rule) -> list[float]:
    lo, hi = _number(option, parts[0], rule), _number(option, parts[1], rule)
    try:
        n = int(parts[2])
    except ValueError:
        n = 0
    if n < 2 or not lo < hi:
        raise ConfigError(option, f"{text!r}: LO:HI:N needs LO < HI and an integer N >= 2")
    return [float(v) for v in np.linspace(lo, hi, n)]


def parse_seeds(texts: Sequence[str]) -> tuple[int, ...]:
    """Integers >= 0 and half-open ranges ``A:B`` (A to B − 1), in order, repeats dropped."""
    seeds: list[int] = []
    for text in texts:
        try:
            bounds = [int(p) for p in text.split(":")]
        except ValueError:
            raise ConfigError("--seeds", f"{text!r}: write integers N or ranges A:B") from None
        if len(bounds) == 1 and bounds[0] >= 0:
            seeds.append(bounds[0])
        elif len(bounds) == 2 and 0 <= bounds[0] < bounds[1]:
            seeds.extend(range(bounds[0], bounds[1]))
        else:
            raise ConfigError(
                "--seeds", f"{text!r}: seeds are integers >= 0, ranges A:B need 0 <= A < B"
            )
    if not seeds:
        raise ConfigError("--seeds", "needs at least one seed")
    return tuple(dict.fromkeys(seeds))
