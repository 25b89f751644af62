"""The default configs, shipped inside the package (``etmav/configs``, read with
:mod:`importlib.resources`), so that every command works after a regular install from any
directory. The repository's ``configs/`` holds the same files to read and edit (a test checks
that both agree).

A ``--config`` value is either a file or the name of one of these (:func:`resolve`).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from etmav.core.config_reader import Reader
from etmav.core.errors import ConfigError

#: name -> (file inside etmav/configs, what it is)
DEFAULTS: dict[str, tuple[str, str]] = {
    "docking": ("docking.yaml", "the paper's two-module docking (figure 2), for etmav sitl / fly"),
    "tethered": (
        "tethered.yaml",
        "a first flight on a real vehicle: from the ground to 1 m, 0.3 m across, land",
    ),
    "paper": (
        "paper.yaml",
        "figure 1: the triple integrator under three disturbances (etmav paper)",
    ),
    "sim": (
        "sim/quad.yaml",
        "the simulated PX4 quadrotor with every default spelled out (etmav sim)",
    ),
}


@dataclass(frozen=True)
class ConfigSource:
    """Where a config comes from: a file, or a default by name."""

    name: str  # what to show (the path, or ``etmav:NAME``)
    text: str

    def reader(self) -> Reader:
        return Reader.from_text(self.text, self.name)


def names() -> list[str]:
    return list(DEFAULTS)


def default_text(name: str) -> str:
    if name not in DEFAULTS:
        raise ConfigError("config", f"no default config {name!r}; there are {', '.join(DEFAULTS)}")
    return (resources.files("etmav") / "configs" / DEFAULTS[name][0]).read_text(encoding="utf-8")


def resolve(value: str | Path, option: str = "--config") -> ConfigSource:
    """A file if ``value`` names one, else a default config by name."""
    p = Path(value)
    if p.is_file():
        try:
            return ConfigSource(str(p), p.read_text(encoding="utf-8"))
        except (OSError, UnicodeError) as exc:
            raise ConfigError(option, f"cannot read {p}: {exc}") from exc
    if str(value) in DEFAULTS:
        return ConfigSource(f"etmav:{value}", default_text(str(value)))
    raise ConfigError(
        option,
        f"{value!s} is neither a file nor a default config ({', '.join(DEFAULTS)}; "
        "see etmav config list)",
    )
