"""The exit codes of ``etmav fly`` and of the commands that report its flights (``sitl``,
``compare``, ``sweep``): plain values, importable without the controller."""

from __future__ import annotations

EXIT_OK, EXIT_FAILSAFE, EXIT_OUT_OF_TOLERANCE, EXIT_INTERRUPTED = 0, 1, 3, 4
EXIT_PREFLIGHT = 5
EXIT_CODES = {
    EXIT_OK: "flown, within the scenario's tolerance at its end (--preflight: passed)",
    EXIT_FAILSAFE: "a failsafe ended the flight (or the autopilot refused it)",
    2: "bad usage or config: nothing was flown",
    EXIT_OUT_OF_TOLERANCE: "flown to the end, outside the scenario's tolerance",
    EXIT_INTERRUPTED: "interrupted by a stop request (SIGINT/SIGTERM/SIGHUP)",
    EXIT_PREFLIGHT: "the preflight checklist failed: nothing was armed, no mode commanded",
}
