"""The layers of DESIGN.md hold: the mathematics does no I/O and reads no clock; the simulator
never imports the controller or its models."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

PURE = ["mintime", "lqr", "modes", "ocp", "trigger", "controller", "hybrid", "closed_loop", "flatness"]
ALLOWED_PURE = {"math", "numpy", "scipy", "control", "dataclasses", "typing", "collections",
                "__future__", "functools", "itertools", "enum", "etmav"}
FORBIDDEN_ETMAV_FOR_PURE = {"etmav.clock", "etmav.cli", "etmav.mav", "etmav.daemon", "etmav.fly",
                            "etmav.sitl", "etmav.paper"}
SIM_MAY_USE = {"etmav.clock", "etmav.configio", "etmav.errors"}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module == "etmav":  # from etmav import clock -> etmav.clock
                out.update(f"etmav.{a.name}" for a in node.names)
            else:
                out.add(node.module)
    return out


def test_pure_mathematics_does_no_io() -> None:
    for name in PURE:
        path = ROOT / "etmav" / f"{name}.py"
        if not path.exists():
            continue
        for mod in imports(path):
            top = mod.split(".")[0]
            assert top in ALLOWED_PURE, f"etmav/{name}.py imports {mod}: pure modules do no I/O"
            assert not any(mod.startswith(f) for f in FORBIDDEN_ETMAV_FOR_PURE), (
                f"etmav/{name}.py imports {mod}, a higher layer"
            )


def test_the_simulator_does_not_share_the_controller() -> None:
    files = list((ROOT / "sim").rglob("*.py"))
    assert files
    for path in files:
        for mod in imports(path):
            if mod == "etmav" or mod.startswith("etmav."):
                assert mod in SIM_MAY_USE, f"{path.relative_to(ROOT)} imports {mod}"


def test_pure_layer_pulls_in_no_plumbing_transitively() -> None:
    """Importing the whole pure layer loads no YAML, MAVLink, clock or config module."""
    import subprocess
    import sys

    mods = ", ".join(f"etmav.{m}" for m in PURE if (ROOT / "etmav" / f"{m}.py").exists())
    code = (
        f"import sys, {mods}\n"
        "bad = [m for m in ('yaml', 'pymavlink', 'asyncio', 'etmav.clock', 'etmav.configio',\n"
        "       'etmav.config', 'etmav.mav', 'sim') if m in sys.modules]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"the pure layer imports {out.stdout.strip()}"
