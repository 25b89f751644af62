"""A simulator run's identity: ``--uid`` in every vehicle's AUTOPILOT_VERSION uid, beside the
system id, so that a daemon can tell its run's simulator from one left over on the same ports."""

from __future__ import annotations

import pytest

from etmav.core.errors import ConfigError
from sim.cli import parse_run_uid
from sim.mav.telemetry import autopilot_uid


def test_the_uid_carries_the_runs_id_and_the_system_id() -> None:
    assert autopilot_uid(None, 1) == 0x5349_4D00_0000_0001  # "SIM", as before any run id
    assert autopilot_uid(0xABC, 2) == 0xABC02
    assert autopilot_uid(0xFF_FFFF_FFFF_FFFF, 3) == 0xFFFF_FFFF_FFFF_FF03  # 64 bits, no more
    assert len({autopilot_uid(0x1234, i) for i in range(1, 5)}) == 4


@pytest.mark.parametrize("text", ["0", "zz", "1" + "0" * 14, ""])
def test_a_bad_run_id_is_refused_naming_the_rule(text: str) -> None:
    with pytest.raises(ConfigError, match="--uid: must be 1 to 14 hex digits"):
        parse_run_uid(text, "--uid")
    assert parse_run_uid("ef3affa557a9e7", "--uid") == 0xEF3AFFA557A9E7
