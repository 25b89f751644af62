"""The exception tree of etmav: every error the package raises on purpose derives from EtmavError.

Rules on values live with the values: a frozen dataclass checks its fields in ``__post_init__``
and raises :class:`ParameterError` naming the field (:func:`check_number`, :func:`check_choice`
state the common rules); a config reader only parses types and turns that error into a
:class:`ConfigError` at the field's YAML path, a command into one of its option. So each rule
is written once, and every way in (YAML, command line, code) is checked by it.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence


class EtmavError(Exception):
    """Base class of etmav's own errors."""


class ConfigError(EtmavError, ValueError):
    """A configuration value breaks a rule. ``path`` is where in the file (``controller.delta``)."""

    def __init__(self, path: str, message: str, *, source: str | None = None) -> None:
        self.path = path
        self.rule = message
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{path or '<root>'}: {message}")


class AssumptionError(EtmavError, ValueError):
    """A mode graph, its sets or the controller's parameters break an assumption of the paper.

    ``param`` names the parameter at fault where there is one (``delta``, ``max_jerk``, ``Q``).
    """

    def __init__(self, message: str, *, param: str | None = None) -> None:
        self.param = param
        super().__init__(message)


class ParameterError(EtmavError, ValueError):
    """A value breaks a rule of the object it belongs to. ``param`` is the field's name, ``rule``
    what it must be and what it was (``must be > 0, got -1``)."""

    def __init__(self, param: str, rule: str) -> None:
        self.param = param
        self.rule = rule
        super().__init__(f"{param} {rule}")


def check_number(
    param: str,
    value: float,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    unit: str = "",
) -> float:
    """``value`` if it is a finite number within the bounds, else a ParameterError."""
    u = f" {unit}" if unit else ""
    if not (isinstance(value, int | float) and math.isfinite(value)):
        raise ParameterError(param, f"must be a finite number, got {value!r}")
    broken = (
        (gt is not None and not value > gt, ">", gt),
        (ge is not None and not value >= ge, ">=", ge),
        (lt is not None and not value < lt, "<", lt),
        (le is not None and not value <= le, "<=", le),
    )
    for bad, op, bound in broken:
        if bad:
            raise ParameterError(param, f"must be {op} {bound:g}{u}, got {value:g}{u}")
    return float(value)


def check_choice(param: str, value: str, choices: Sequence[str]) -> str:
    if value not in choices:
        raise ParameterError(param, f"must be one of {', '.join(choices)}; got {value!r}")
    return value


@contextlib.contextmanager
def options(names: Mapping[str, str]) -> Iterator[None]:
    """Values built from command-line options inside this block: a ParameterError of a field in
    ``names`` (field -> option, e.g. ``{"seed": "--seed"}``) becomes a ConfigError of the option."""
    try:
        yield
    except ParameterError as exc:
        base = exc.param.partition("[")[0]
        if base not in names:
            raise
        raise ConfigError(names[base], exc.rule) from None


class ProtocolError(EtmavError):
    """The peer did not follow the MAVLink / PX4 protocol as expected."""
