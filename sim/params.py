"""The autopilot's parameter store: PX4's names, types, defaults and ranges (the table is
:mod:`sim.px4_params`), values checked on every set. PX4 sends an INT32 parameter's bits in
PARAM_VALUE's float field ("byte-wise" encoding, which MAVSDK and QGC expect from PX4);
:func:`wire_value` and :func:`from_wire` do that conversion on raw bytes, so no float NaN
canonicalisation can touch the bits."""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping

from sim.px4_params import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32, PX4_PARAMS, ParamSpec

__all__ = ["MAV_PARAM_TYPE_INT32", "MAV_PARAM_TYPE_REAL32", "PX4_PARAMS", "ParamSpec"]

PARAM_ID_LEN = 16


class ParamError(ValueError):
    """A parameter set that breaks a rule (unknown name, wrong type, out of range, non-finite)."""


class ParamStore:
    """Current parameter values, in PX4's order (sorted by name, like PX4's index)."""

    def __init__(
        self, specs: Iterable[ParamSpec] | None = None, values: Mapping[str, float] | None = None
    ) -> None:
        specs = PX4_PARAMS if specs is None else specs
        values = {} if values is None else values
        self._specs = {s.name: s for s in sorted(specs, key=lambda s: s.name)}
        self._names = list(self._specs)
        self._values: dict[str, float] = {n: s.default for n, s in self._specs.items()}
        for name, value in values.items():
            self.set(name, value)

    # -- lookup --------------------------------------------------------------------------------
    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._names)

    @property
    def names(self) -> list[str]:
        return list(self._names)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise ParamError(f"unknown parameter {name!r}") from None

    def index(self, name: str) -> int:
        self.spec(name)
        return self._names.index(name)

    def name_at(self, index: int) -> str | None:
        return self._names[index] if 0 <= index < len(self._names) else None

    def get(self, name: str) -> float:
        self.spec(name)
        return self._values[name]

    def __getitem__(self, name: str) -> float:
        return self.get(name)

    def get_int(self, name: str) -> int:
        return int(self.get(name))

    # -- change -------------------------------------------------------------------------------
    def set(self, name: str, value: float) -> float:
        """Set a value; raises :class:`ParamError` naming the parameter, value and rule."""
        spec = self.spec(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParamError(f"{name} must be a number, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise ParamError(f"{name} must be finite, got {value!r}")
        if spec.is_int and x != int(x):
            raise ParamError(f"{name} is an integer parameter, got {value!r}")
        if not spec.minimum <= x <= spec.maximum:
            raise ParamError(
                f"{name} must be in [{spec.minimum:g}, {spec.maximum:g}], got {value!r}"
            )
        self._values[name] = float(int(x)) if spec.is_int else x
        return self._values[name]


def wire_value(store: ParamStore, name: str) -> bytes:
    """PARAM_VALUE's 4 value bytes: IEEE float for REAL32, the int32's bits for INT32 (PX4)."""
    spec = store.spec(name)
    value = store.get(name)
    if spec.is_int:
        return struct.pack("<i", int(value))
    return struct.pack("<f", value)


def from_wire(raw4: bytes, mav_type: int) -> float:
    """Decode PARAM_SET's 4 value bytes by the sender's declared type."""
    if mav_type == MAV_PARAM_TYPE_REAL32:
        return float(struct.unpack("<f", raw4)[0])
    fmt = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}.get(mav_type)
    if fmt is None:
        raise ParamError(f"unsupported MAV_PARAM_TYPE {mav_type}")
    size = struct.calcsize(fmt)
    return float(struct.unpack(fmt, raw4[:size])[0])


def encode_param_id(name: str) -> bytes:
    return name.encode("ascii")[:PARAM_ID_LEN].ljust(PARAM_ID_LEN, b"\0")


def decode_param_id(raw: bytes | str) -> str:
    if isinstance(raw, str):
        raw = raw.encode("latin-1", "replace")
    return raw.split(b"\0", 1)[0].decode("ascii", "replace")
