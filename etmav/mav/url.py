"""Connection URLs, as pymavlink and PX4's docs write them:

- ``udpin:HOST:PORT``: bind HOST:PORT and answer the autopilot from where it sends (PX4 SITL's
  offboard link is ``udpin:127.0.0.1:14540``); MAVSDK's ``udpin://HOST:PORT`` is read too;
- ``udpout:HOST:PORT`` (or ``udp:``): send to HOST:PORT from an ephemeral port;
- a serial port, as each tool writes it: a bare device ``/dev/ttyACM0:921600``, pymavlink's and
  MAVProxy's ``/dev/ttyACM0,921600``, ``serial:/dev/ttyACM0:921600``, MAVSDK's
  ``serial:///dev/ttyACM0:921600``, Windows' ``COM3:57600``; without a baud 57,600 (PX4's
  SER_TEL2_BAUD default). A device path may hold colons itself (``/dev/serial/by-path/
  pci-0000:00:14.0-usb-0:1:1.0``): only a last ``:DIGITS`` is the baud, in 1200..12,000,000.

Any of them may end in ``?sysid=N``: the autopilot's MAVLink system id on that link (e.g.
``udpin:127.0.0.1:14541?sysid=2``, PX4 SITL instance 1), the same as ``etmav fly --system-id``.
A bad URL is a :class:`~etmav.core.errors.ConfigError` of ``--connect`` naming the rule.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from etmav.core.errors import ConfigError

DEFAULT_BAUD = 57600
#: A baud outside this is a typo (or a by-path device name's ``:1`` taken for one: give the baud).
MIN_BAUD, MAX_BAUD = 1200, 12_000_000
KINDS = ("udpin", "udpout", "serial")


@dataclass(frozen=True)
class Endpoint:
    kind: str  # one of KINDS
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD
    system_id: int | None = None  # ``?sysid=N``: the autopilot's system id


def check_system_id(value: int, option: str) -> int:
    """A MAVLink system id of an autopilot: 1..255 (0 is the broadcast address)."""
    if not 1 <= value <= 255:
        raise ConfigError(option, f"a system id must be in 1..255, got {value}")
    return value


def parse_url(url: str, option: str = "--connect") -> Endpoint:
    """Split a connection URL into an :class:`Endpoint`."""
    base, _, query = url.partition("?")
    sysid: int | None = None
    if query:
        key, _, value = query.partition("=")
        if key not in ("sysid", "system_id"):
            raise ConfigError(option, f"the only URL option is ?sysid=N, got ?{query!r}")
        try:
            sysid = check_system_id(int(value), option)
        except ValueError as exc:
            raise ConfigError(option, f"sysid must be an integer, got {value!r}") from exc
    return dataclasses.replace(_parse_base(base, option), system_id=sysid)


def _parse_base(url: str, option: str) -> Endpoint:
    if url.startswith(("/dev/", "serial:")) or url[:3].upper() == "COM":
        return _parse_serial(url, option)
    kind, sep, rest = url.partition(":")
    kind = "udpout" if kind.lower() == "udp" else kind.lower()
    host, _, port_s = rest.lstrip("/").rpartition(":")
    if not sep or kind not in ("udpin", "udpout") or not host:
        raise ConfigError(
            option, f"must be udpin:HOST:PORT, udpout:HOST:PORT or a serial device, got {url!r}"
        )
    try:
        port = int(port_s)
    except ValueError as exc:
        raise ConfigError(option, f"port must be an integer, got {port_s!r} in {url!r}") from exc
    if not 0 <= port < 65536 or (port == 0 and kind == "udpout"):
        raise ConfigError(option, f"port must be in 1..65535, got {port}")
    return Endpoint(kind, host, port)


def _parse_serial(url: str, option: str) -> Endpoint:
    # MAVSDK's serial:///dev/ttyACM0:921600 has an empty host
    body = url.removeprefix("serial:").removeprefix("//")
    dev, baud = body, ""
    for sep in (",", ":"):
        head, found, tail = body.rpartition(sep)
        if found and head and (tail.isdigit() or sep == ","):
            dev, baud = head, tail
            break
    if not dev or dev.startswith(":"):
        raise ConfigError(option, f"a serial URL needs a device, got {url!r}")
    try:
        rate = int(baud) if baud else DEFAULT_BAUD
    except ValueError as exc:
        raise ConfigError(option, f"serial baud must be an integer, got {baud!r}") from exc
    if not MIN_BAUD <= rate <= MAX_BAUD:
        raise ConfigError(option, f"serial baud must be in {MIN_BAUD}..{MAX_BAUD}, got {rate}")
    return Endpoint("serial", device=dev, baud=rate)
