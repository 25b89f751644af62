"""The commands' log on stderr: text lines for a terminal, or JSON lines (``--log-format json``)
for journald, a container's log driver or a log collector: one object per line with the time
(ISO 8601, UTC, milliseconds), level, logger, message and, for an exception, its traceback."""

from __future__ import annotations

import datetime
import json
import logging
import sys

FORMATS = ("text", "json")
TEXT_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"


class JsonLines(logging.Formatter):
    """One JSON object per record, on one line."""

    def format(self, record: logging.LogRecord) -> str:
        t = datetime.datetime.fromtimestamp(record.created, tz=datetime.UTC)
        out = {
            "t": t.isoformat(timespec="milliseconds").replace("+00:00", "Z"),
            "level": record.levelname,
            "logger": record.name,
            "message": record.getMessage(),
        }
        if record.exc_info:
            out["exception"] = self.formatException(record.exc_info)
        return json.dumps(out, ensure_ascii=False)


def configure_logging(fmt: str, *, verbose: bool) -> None:
    """The root logger on stderr in ``fmt`` (text | json), INFO if ``verbose`` else WARNING."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonLines() if fmt == "json" else logging.Formatter(TEXT_FORMAT))
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, handlers=[handler])


def tell(text: str, fmt: str) -> None:
    """A message for the operator on stderr: as it is, or as a JSON line (level WARNING) when
    the log is JSON lines, so that stderr stays one format."""
    if fmt == "json":
        logging.getLogger("etmav").warning("%s", text)
    else:
        print(text, file=sys.stderr)
