"""The exception tree of etmav: every error the package raises on purpose derives from EtmavError."""

from __future__ import annotations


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


class ProtocolError(EtmavError):
    """The peer did not follow the MAVLink / PX4 protocol as expected."""


class CommandRefused(ProtocolError):
    """The autopilot answered a command with a refusal (COMMAND_ACK result != ACCEPTED)."""

    def __init__(self, command: int, result: int, text: str = "") -> None:
        self.command = command
        self.result = result
        self.text = text
        extra = f" ({text})" if text else ""
        super().__init__(f"command {command} refused with MAV_RESULT {result}{extra}")
