"""The rooms stay small: no module of etmav or sim over 500 lines, no function over 60 lines,
except numerical kernels that say so (a docstring with "Written out:" and the reason)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 60
KERNEL_MARK = "Written out:"


def _sources() -> list[Path]:
    return sorted(p for d in ("etmav", "sim") for p in (ROOT / d).rglob("*.py"))


def test_no_module_over_500_lines() -> None:
    big = {
        str(p.relative_to(ROOT)): n
        for p in _sources()
        if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not big, big


def test_no_function_over_60_lines_unless_a_kernel_says_why() -> None:
    long = {}
    for p in _sources():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = (node.end_lineno or node.lineno) - node.lineno + 1
                doc = ast.get_docstring(node) or ""
                if n > MAX_FUNCTION_LINES and KERNEL_MARK not in doc:
                    long[f"{p.relative_to(ROOT)}:{node.lineno} {node.name}"] = n
    assert not long, long
