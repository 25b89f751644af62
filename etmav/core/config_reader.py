"""Strict YAML reading: every value is checked, every unknown key is an error naming its path.

Usage::

    r = Reader.from_file("configs/paper.yaml")
    delta = r.float("controller.delta", gt=0)   # dotted paths reach into mappings
    ctl = r.sub("controller")                    # a Reader for a sub-mapping
    x0 = ctl.vector("x0", 3)
    r.done()                                     # raises ConfigError for keys nobody read

Errors are :class:`etmav.core.errors.ConfigError` with the full YAML path (``controller.x0[2]``)
and the rule.
"""

from __future__ import annotations

import builtins
import contextlib
import math
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from etmav.core.errors import AssumptionError, ConfigError, ParameterError

_MISSING = object()


def load_yaml(path: str | Path) -> Any:
    """Read one YAML document; a missing file or a syntax error becomes a ConfigError."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("", f"cannot read config file: {exc.strerror}", source=str(p)) from exc
    return parse_yaml(text, str(p))


def merge_mappings(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` merged into ``base`` key by key: mappings in both are merged the same way, any
    other value of ``over`` replaces ``base``'s. Neither argument is changed."""
    out = dict(base)
    for key, value in over.items():
        old = out.get(key)
        if isinstance(old, Mapping) and isinstance(value, Mapping):
            out[key] = merge_mappings(old, value)
        else:
            out[key] = value
    return out


#: A config larger than this is refused before it is parsed (bytes): the largest shipped is
#: under 10 kB; a list of millions of entries would otherwise take a minute to be refused.
MAX_CONFIG_BYTES = 1_000_000
#: A document whose values, with every alias expanded, number more than this is refused before
#: anything is built from it (a "billion laughs" nests aliases to expand to 10^9 values).
MAX_CONFIG_VALUES = 20_000
#: libyaml's parser where PyYAML has it (10x faster than the pure-Python one, which takes
#: seconds for a 20,000-value document on a slow machine).
_BASE: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


class _RefusedError(Exception):
    """A document refused while it was read (a duplicate key, too many values)."""


class _Loader(_BASE):  # type: ignore[valid-type,misc]
    """PyYAML's safe loader with YAML 1.2's floats (``1e9``, ``+1e3`` and ``-2E-3`` are numbers;
    YAML 1.1, which PyYAML follows, reads them as strings because they lack a dot), that refuses
    a key given twice in one mapping (PyYAML keeps the last silently) and a document that
    expands to more than ``MAX_CONFIG_VALUES`` values."""

    def get_single_data(self) -> Any:
        node = self.get_single_node()
        if node is None:
            return None
        n = _expanded_size(node)
        if n > MAX_CONFIG_VALUES:
            raise _RefusedError(
                f"with its aliases expanded the document holds more than the "
                f"{MAX_CONFIG_VALUES} values a config may hold (aliases nested into a YAML bomb?)"
            )
        return self.construct_document(node)

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: dict[Any, int] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue  # << merges are overridden by the mapping's own keys, by design
            key = self.construct_object(key_node, deep=True)
            line = key_node.start_mark.line + 1
            try:
                first = seen.setdefault(key, line)
            except TypeError:  # an unhashable key: PyYAML's own error says so
                continue
            if first != line:
                raise _RefusedError(f"key {key!r} given twice, on line {first} and on line {line}")
        return super().construct_mapping(node, deep=deep)  # type: ignore[no-any-return]


def _count_values(text: str) -> None:
    """Refuse a document of more than ``MAX_CONFIG_VALUES`` values from its parse events, as
    they come: a huge list is refused after its first values, not once it is all built."""
    for n, _ in enumerate(yaml.parse(text, Loader=_BASE), 1):
        if n > MAX_CONFIG_VALUES + 8:  # a scalar is one event, a collection two
            raise _RefusedError(f"more than the {MAX_CONFIG_VALUES} values a config may hold")


def _expanded_size(root: yaml.Node) -> int:
    """How many nodes the document holds with every alias expanded (a node reached twice
    counts twice), stopping once past ``MAX_CONFIG_VALUES``; each distinct node is visited
    once, so a bomb is measured without being expanded."""
    memo: dict[int, int] = {}
    limit = MAX_CONFIG_VALUES + 1

    def size(node: yaml.Node, depth: int) -> int:
        key = id(node)
        if key in memo:
            return memo[key]
        if depth > 200:
            raise _RefusedError("the document nests deeper than 200 levels")
        memo[key] = limit  # a node inside itself (a recursive alias) counts as too many
        total = 1
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                total += size(k, depth + 1) + size(v, depth + 1)
                if total >= limit:
                    break
        elif isinstance(node, yaml.SequenceNode):
            for v in node.value:
                total += size(v, depth + 1)
                if total >= limit:
                    break
        memo[key] = min(total, limit)
        return memo[key]

    return size(root, 0)


_Loader.yaml_implicit_resolvers = {k: list(v) for k, v in _BASE.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."),
)


def parse_yaml(text: str, source: str) -> Any:
    """One YAML document from text; a syntax error, a key given twice, a text over
    ``MAX_CONFIG_BYTES`` or a document over ``MAX_CONFIG_VALUES`` values becomes a ConfigError
    naming ``source``."""
    size = len(text.encode("utf-8", errors="replace"))
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(
            "", f"{size} bytes, more than the {MAX_CONFIG_BYTES} a config may be", source=source
        )
    try:
        _count_values(text)
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader
    except _RefusedError as exc:
        raise ConfigError("", str(exc), source=source) from None
    except yaml.YAMLError as exc:
        raise ConfigError("", f"not valid YAML: {exc}", source=source) from exc


class Reader:
    """A view on a YAML mapping that remembers which keys were read."""

    def __init__(
        self, data: Any, path: builtins.str = "", source: builtins.str | None = None
    ) -> None:
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(path, f"must be a mapping, got {type(data).__name__}", source=source)
        for key in data:
            if not isinstance(key, builtins.str):
                raise ConfigError(path, f"keys must be strings, got {key!r}", source=source)
        self._data: Mapping[str, Any] = data
        self.path = path
        self.source = source
        self._seen: set[str] = set()
        self._children: list[Reader] = []

    @classmethod
    def from_file(cls, path: builtins.str | Path) -> Reader:
        return cls(load_yaml(path), "", str(path))

    @classmethod
    def from_text(cls, text: builtins.str, source: builtins.str) -> Reader:
        return cls(parse_yaml(text, source), "", source)

    # -- helpers -----------------------------------------------------------------------------
    def _join(self, key: builtins.str) -> builtins.str:
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: builtins.str, message: builtins.str) -> ConfigError:
        return ConfigError(self._join(key) if key else self.path, message, source=self.source)

    @contextlib.contextmanager
    def rules(self, paths: Mapping[builtins.str, tuple[Reader, builtins.str]]) -> Iterator[None]:
        """Build values inside this block: a :class:`ParameterError` (or AssumptionError) naming a
        field of ``paths`` becomes a ConfigError at that field's (reader, key); one naming a
        field not in ``paths`` a ConfigError at this reader's own path."""
        try:
            yield
        except (ParameterError, AssumptionError) as exc:
            rule = exc.rule if isinstance(exc, ParameterError) else builtins.str(exc)
            param = exc.param or ""
            base, bracket, index = param.partition("[")  # ``rhos[1]``: an element of a list
            where = paths.get(base)
            if where is None:
                raise ConfigError(self.path, builtins.str(exc), source=self.source) from None
            reader, key = where
            raise reader.error(key + bracket + index, rule) from None

    def has(self, key: builtins.str) -> builtins.bool:
        return key in self._data

    def keys(self) -> list[str]:
        return list(self._data)

    def raw(self, key: builtins.str, default: Any = _MISSING) -> Any:
        if key in self._data:
            self._seen.add(key)
            return self._data[key]
        if default is _MISSING:
            raise self.error(key, "is required")
        return default

    # -- typed accessors -----------------------------------------------------------------------
    def sub(self, key: builtins.str, *, optional: builtins.bool = False) -> Reader:
        value = self.raw(key, {} if optional else _MISSING)
        child = Reader(value, self._join(key), self.source)
        self._children.append(child)
        return child

    def subs(self, key: builtins.str) -> list[Reader]:
        """A list of mappings, each as its own Reader (``vehicles[0]``...)."""
        value = self.raw(key)
        if not isinstance(value, Sequence) or isinstance(value, builtins.str | bytes):
            raise self.error(key, f"must be a list, got {type(value).__name__}")
        out = []
        for i, item in enumerate(value):
            child = Reader(item, f"{self._join(key)}[{i}]", self.source)
            self._children.append(child)
            out.append(child)
        return out

    def float(
        self,
        key: builtins.str,
        default: Any = _MISSING,
        *,
        gt: builtins.float | None = None,
        ge: builtins.float | None = None,
        lt: builtins.float | None = None,
        le: builtins.float | None = None,
    ) -> builtins.float:
        value = self.raw(key, default)
        return _check_number(value, self._join(key), self.source, gt=gt, ge=ge, lt=lt, le=le)

    def int(
        self,
        key: builtins.str,
        default: Any = _MISSING,
        *,
        ge: builtins.int | None = None,
        le: builtins.int | None = None,
    ) -> builtins.int:
        value = self.raw(key, default)
        if isinstance(value, builtins.bool) or not isinstance(value, builtins.int):
            raise self.error(key, f"must be an integer, got {value!r}")
        if ge is not None and value < ge:
            raise self.error(key, f"must be >= {ge}, got {value}")
        if le is not None and value > le:
            raise self.error(key, f"must be <= {le}, got {value}")
        return int(value)

    def bool(self, key: builtins.str, default: Any = _MISSING) -> builtins.bool:
        value = self.raw(key, default)
        if not isinstance(value, builtins.bool):
            raise self.error(key, f"must be true or false, got {value!r}")
        return value

    def str(
        self,
        key: builtins.str,
        default: Any = _MISSING,
        *,
        choices: Sequence[builtins.str] | None = None,
    ) -> builtins.str:
        value = self.raw(key, default)
        if not isinstance(value, builtins.str):
            raise self.error(key, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"must be one of {', '.join(choices)}; got {value!r}")
        return value

    def vector(
        self,
        key: builtins.str,
        n: builtins.int | None = None,
        default: Any = _MISSING,
        **bounds: builtins.float,
    ) -> tuple[builtins.float, ...]:
        value = self.raw(key, default)
        where = self._join(key)
        if (
            isinstance(value, builtins.int | builtins.float)
            and not isinstance(value, builtins.bool)
            and n is not None
        ):
            raise ConfigError(
                where, f"must be a list of {n} numbers, got {value!r}", source=self.source
            )
        if not isinstance(value, Sequence) or isinstance(value, builtins.str | bytes):
            raise ConfigError(
                where, f"must be a list of numbers, got {value!r}", source=self.source
            )
        if n is not None and len(value) != n:
            raise ConfigError(where, f"must have {n} entries, got {len(value)}", source=self.source)
        return tuple(
            _check_number(v, f"{where}[{i}]", self.source, **bounds) for i, v in enumerate(value)
        )

    def floats(
        self, key: builtins.str, default: Any = _MISSING, **bounds: builtins.float
    ) -> tuple[builtins.float, ...]:
        """A list of numbers of any length (a single number is taken as a list of one)."""
        value = self.raw(key, default)
        if isinstance(value, builtins.int | builtins.float) and not isinstance(
            value, builtins.bool
        ):
            value = [value]
        self._data = {**self._data, key: value}
        return self.vector(key, None, **bounds)

    def matrix(
        self, key: builtins.str, shape: tuple[builtins.int, builtins.int], default: Any = _MISSING
    ) -> np.ndarray:
        value = self.raw(key, default)
        where = self._join(key)
        rows, cols = shape
        if (
            not isinstance(value, Sequence)
            or isinstance(value, builtins.str | bytes)
            or len(value) != rows
        ):
            raise ConfigError(
                where, f"must be a {rows}x{cols} matrix (a list of {rows} rows)", source=self.source
            )
        out = np.empty(shape)
        for i, row in enumerate(value):
            if (
                not isinstance(row, Sequence)
                or isinstance(row, builtins.str | bytes)
                or len(row) != cols
            ):
                raise ConfigError(
                    f"{where}[{i}]",
                    f"must be a row of {cols} numbers, got {row!r}",
                    source=self.source,
                )
            for j, v in enumerate(row):
                out[i, j] = _check_number(v, f"{where}[{i}][{j}]", self.source)
        return out

    def done(self) -> None:
        """Raise for the first key (here or in any sub-reader) that nobody read."""
        for key in self._data:
            if key not in self._seen:
                raise self.error(key, "unknown key")
        for child in self._children:
            child.done()


def _check_number(
    value: Any,
    where: str,
    source: str | None,
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(where, f"must be a number, got {value!r}", source=source)
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(where, f"must be finite, got {value!r}", source=source)
    if gt is not None and not x > gt:
        raise ConfigError(where, f"must be > {gt}, got {value!r}", source=source)
    if ge is not None and not x >= ge:
        raise ConfigError(where, f"must be >= {ge}, got {value!r}", source=source)
    if lt is not None and not x < lt:
        raise ConfigError(where, f"must be < {lt}, got {value!r}", source=source)
    if le is not None and not x <= le:
        raise ConfigError(where, f"must be <= {le}, got {value!r}", source=source)
    return x
