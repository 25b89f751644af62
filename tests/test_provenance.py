"""A report names the commit of the code that made it and its date."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from etmav.tools.provenance import PACKAGE_DIR, commit, utc_date


@pytest.mark.sitl  # runs git
def test_the_commit_is_the_checkout_s_or_unknown_outside_one(tmp_path: Path) -> None:
    here = commit()
    if (PACKAGE_DIR.parent / ".git").exists():
        assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?", here), here
    assert commit(tmp_path) == "unknown"  # not a git checkout (an installed wheel)


def test_the_date_is_utc_iso_8601() -> None:
    assert utc_date(0.0) == "1970-01-01T00:00:00Z"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", utc_date())
