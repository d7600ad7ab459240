"""Structured logging: one JSON object per line on stderr (and in the run folder's log)."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path


class JsonFormatter(logging.Formatter):
    """Format records as JSON lines with time, level, service, message and extra fields."""

    def format(self, record: logging.LogRecord) -> str:
        """Render one record."""
        out: dict[str, object] = {
            "t": round(time.time(), 6),
            "level": record.levelname.lower(),
            "service": record.name,
            "msg": record.getMessage(),
        }
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict):
            out.update(fields)
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


def setup_logging(service: str, level: str = "INFO") -> logging.Logger:
    """Configure the root logger once for a service process and return its logger."""
    root = logging.getLogger()
    if not any(isinstance(h.formatter, JsonFormatter) for h in root.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(JsonFormatter())
        root.handlers[:] = [handler]
    root.setLevel(level)
    return logging.getLogger(service)


def log_event(logger: logging.Logger, level: int, msg: str, **fields: object) -> None:
    """Log ``msg`` with structured ``fields``."""
    logger.log(level, msg, extra={"fields": fields})


def read_events(path: Path) -> list[dict[str, object]]:
    """The JSON events of a service's log file (lines that are not JSON are skipped)."""
    out: list[dict[str, object]] = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            ev = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(ev, dict):
            out.append(ev)
    return out
