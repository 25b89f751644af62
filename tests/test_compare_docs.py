"""The comparison kept in docs/compare is what its report.json says: report.md is the rendering of
report.json (every figure in it comes from the JSON), and it names the commit and date it was
made at."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

from etmav.tools.compare_markdown import markdown

DOCS = Path(__file__).resolve().parents[1] / "docs" / "compare"


def _inf(x: Any) -> Any:
    """report.json writes a figure never reached (infinity) as null: back to infinity."""
    if x is None:
        return math.inf
    if isinstance(x, dict):
        return {k: _inf(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_inf(v) for v in x]
    return x


def test_the_kept_report_is_the_rendering_of_its_json() -> None:
    doc = json.loads((DOCS / "report.json").read_text())
    md = (DOCS / "report.md").read_text()
    figures = re.findall(r"^!\[([^\]]+)\]\(\1\)$", md, flags=re.MULTILINE)
    for fig in figures:
        assert (DOCS / fig).stat().st_size > 10_000
    keep_null = {"periodic", "plan_messages_ratio", "plan_bytes_ratio", "ocp_solves_ratio"}
    eq = doc["aggregate"].get("equal_accuracy")
    rendered = {**doc, "aggregate": _inf(doc["aggregate"]), "runs": _inf(doc["runs"])}
    if eq is not None:  # its nulls mean "no match", not infinity
        rendered["aggregate"]["equal_accuracy"] = {
            k: (v if k in keep_null else _inf(v)) for k, v in eq.items()
        }
    assert markdown(rendered, figures) == md
    assert re.fullmatch(r"[0-9a-f]{40}", doc["commit"]), "made from a commit, without changes"
    assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", doc["date"])
