"""Argument checks shared by the simulator's value types; each error names the value and rule."""

from __future__ import annotations

import math


def check_finite(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")  # noqa: TRY004
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")


def check_nonneg(name: str, value: object) -> None:
    check_finite(name, value)
    if value < 0:  # type: ignore[operator]
        raise ValueError(f"{name} must be >= 0, got {value!r}")


def floats(name: str, value: object, n: int) -> list[float]:
    try:
        items = list(value)  # type: ignore[call-overload]
    except TypeError:
        raise ValueError(f"{name} must be a sequence of {n} numbers, got {value!r}") from None
    if len(items) != n:
        raise ValueError(f"{name} must have {n} components, got {len(items)}: {value!r}")
    out = []
    for i, v in enumerate(items):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"{name}[{i}] must be a number, got {v!r}") from None
        if not math.isfinite(f):
            raise ValueError(f"{name}[{i}] must be finite, got {v!r}")
        out.append(f)
    return out


def vec3(name: str, value: object) -> tuple[float, float, float]:
    a = floats(name, value, 3)
    return a[0], a[1], a[2]


def vec4(name: str, value: object) -> tuple[float, float, float, float]:
    a = floats(name, value, 4)
    return a[0], a[1], a[2], a[3]


def clipped_thrust(name: str, value: object) -> float:
    check_finite(name, value)
    t = float(value)  # type: ignore[arg-type]
    return 0.0 if t < 0.0 else (min(t, 1.0))
