"""The plan link's MAVLink dialect: ``etmav_plan.xml`` (beside this module), which includes
pymavlink's ``common.xml`` and adds the event report and the two plan messages.

Message ids: the block 130000-130099 (``MESSAGE_IDS``). No public dialect uses it: mavlink/mavlink's
``all.xml`` allocates dialect ranges in order from 52000 up and keeps new ones below 60000
(csAirLink 52000-52099, reserved 52100-52499, marsh 52500-52599, stemstudios 52600-52649), the only
ranges above are storm32's 60000-60049 and AVSSUAS's 60050-60099, and no dialect file in its
``message_definitions/v1.0`` defines a message id above 60099. Ids above 65535 need MAVLink 2's
24-bit ids, which the plan link requires anyway; their low 16 bits (64464-64563) are unused too.

The Python code is pymavlink's own: :func:`load` runs ``pymavlink.generator.mavgen`` (Python3,
wire protocol 2.0) on the XML the first time it is needed and imports the result; nothing here
encodes or decodes a field by hand. Generation happens on first use, not at build time, because
the generated module is pymavlink's code for pymavlink's installed version (its CRC_EXTRA, its
parser): built into the wheel it would go stale when pymavlink is upgraded under it. The module is
cached in the user's cache directory (``$ETMAV_CACHE_DIR``, else ``$XDG_CACHE_HOME/etmav``, else
``~/.cache/etmav``; the system's temporary directory if none is writable) under a name keyed by the
XML's SHA-256 and pymavlink's version, so an edited XML or another pymavlink regenerates and
several processes starting at once share one file (written to a temporary name, then renamed),
with its bytecode beside it.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import importlib.util
import io
import os
import py_compile
import shutil
import sys
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from types import ModuleType
from typing import Any

from etmav.core.errors import EtmavError

#: The dialect's name (its XML file without ``.xml``; pymavlink's name for it).
NAME = "etmav_plan"
#: The dialect's XML, shipped in the package.
XML_PATH = Path(__file__).with_name(f"{NAME}.xml")
#: The message-id block the dialect owns (see the module docstring for why it is free).
MESSAGE_IDS = range(130000, 130100)
#: Message names of the plan link, by id.
EVENT_REPORT = "ETMAV_EVENT_REPORT"
PLAN_MINTIME = "ETMAV_PLAN_MINTIME"
PLAN_LQR = "ETMAV_PLAN_LQR"
MESSAGES = (EVENT_REPORT, PLAN_MINTIME, PLAN_LQR)


class DialectError(EtmavError):
    """pymavlink's generator failed on the dialect (its output is in the message)."""


def _pymavlink_dir() -> Path:
    import pymavlink

    return Path(pymavlink.__file__).parent


def _pymavlink_version() -> str:
    try:
        return importlib.metadata.version("pymavlink")
    except importlib.metadata.PackageNotFoundError:  # a source checkout of pymavlink
        return "unknown"


def cache_key(xml: bytes | None = None) -> str:
    """The cache name of the generated module: the XML's SHA-256 (16 hex digits) and
    pymavlink's version."""
    digest = hashlib.sha256(XML_PATH.read_bytes() if xml is None else xml).hexdigest()[:16]
    return f"{NAME}-{digest}-pymavlink{_pymavlink_version()}"


def cache_dir() -> Path:
    """Where generated dialects live (created if needed); see the module docstring."""
    candidates = []
    if os.environ.get("ETMAV_CACHE_DIR"):
        candidates.append(Path(os.environ["ETMAV_CACHE_DIR"]))
    else:
        xdg = os.environ.get("XDG_CACHE_HOME")
        candidates.append(Path(xdg) / "etmav" if xdg else Path.home() / ".cache" / "etmav")
    candidates.append(Path(tempfile.gettempdir()) / f"etmav-cache-{os.getuid()}")
    for d in candidates:
        try:
            (d / "dialects").mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(d / "dialects", os.W_OK):
            return d / "dialects"
    raise DialectError(f"no writable cache directory among {[str(c) for c in candidates]}")


def _includes(xml_file: Path) -> list[str]:
    return [e.text.strip() for e in ET.parse(xml_file).getroot().iter("include") if e.text]


def generate(output: Path) -> None:
    """Run pymavlink's mavgen (Python3, MAVLink 2.0) on the dialect into ``output``.

    mavgen resolves ``<include>`` next to the including file, so the XML is copied beside
    pymavlink's own copies of common.xml and what it includes.
    """
    from pymavlink.generator import mavgen

    definitions = _pymavlink_dir() / "dialects" / "v20"
    with tempfile.TemporaryDirectory(prefix="etmav-mavgen-") as tmp:
        work = Path(tmp)
        shutil.copy(XML_PATH, work / XML_PATH.name)
        todo = _includes(XML_PATH)
        while todo:
            name = todo.pop()
            if not (work / name).exists():
                shutil.copy(definitions / name, work / name)
                todo.extend(_includes(definitions / name))
        opts = mavgen.Opts(str(work / f"{NAME}.py"), wire_protocol="2.0", language="Python3")
        log = io.StringIO()
        with contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
            ok = mavgen.mavgen(opts, [str(work / XML_PATH.name)])
        if not ok:
            raise DialectError(f"mavgen failed on {XML_PATH}:\n{log.getvalue()}")
        staged = output.with_name(f".{output.name}.{os.getpid()}.tmp")
        shutil.copy(work / f"{NAME}.py", staged)
        os.replace(staged, output)  # atomic: a reader sees the old file or the whole new one


@functools.cache
def load() -> ModuleType:
    """The generated dialect module (pymavlink's API: ``MAVLink``, ``mavlink_map``,
    ``MAVLink_etmav_plan_lqr_message``, ...), generated on first use and cached."""
    path = cache_dir() / f"{cache_key()}.py"
    if not path.exists():
        generate(path)
    compiled = Path(importlib.util.cache_from_source(str(path)))
    if not compiled.exists():
        # Importing from source would compile the whole generated module (1.8 MB) in every
        # process and keep the compiler's memory; py_compile writes the bytecode once, even
        # under PYTHONDONTWRITEBYTECODE (atomically), and the import below reads it.
        py_compile.compile(str(path), cfile=str(compiled), doraise=True)
    module_name = f"etmav_dialect_{NAME}"
    spec = importlib.util.spec_from_file_location(module_name, path)
    if spec is None or spec.loader is None:
        raise DialectError(f"cannot import the generated dialect {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[module_name] = module
    spec.loader.exec_module(module)
    return module


def register_with_pymavlink() -> ModuleType:
    """Make the dialect importable as ``pymavlink.dialects.v20.etmav_plan``, so that pymavlink's
    ``mavutil.mavlink_connection(..., dialect="etmav_plan")`` reads plan-link messages by name in
    this process."""
    from pymavlink.dialects import v20

    module = load()
    sys.modules[f"pymavlink.dialects.v20.{NAME}"] = module
    setattr(v20, NAME, module)
    return module


@functools.cache
def message_class(name: str) -> Any:
    """The generated class of a message of the dialect, by upper-case name."""
    module = load()
    for cls in module.mavlink_map.values():
        if cls.msgname == name:
            return cls
    raise KeyError(f"no message {name!r} in the {NAME} dialect")
