"""Structured logs: one JSON object a line on stderr.

Pass structured fields with `log.info("msg", extra={"fields": {"mission_id": ...}})`.
"""

from __future__ import annotations

import json
import logging
import re
import sys
import time

# credentials in a URL's query string: access_token=…, token=…, api_key=…, password=…
_SECRET_QUERY = re.compile(r"((?:^|[?&;])(?:access_token|token|api_key|apikey|password)=)"
                           r"[^&;#\s\"]*", re.IGNORECASE)


def redact_url(text: str) -> str:
    """`text` with the values of credential query parameters replaced by `***`."""
    return _SECRET_QUERY.sub(r"\1***", text)


class RedactCredentials(logging.Filter):
    """Strips credentials from URLs in log records (uvicorn's access log passes the path with
    its query string as an argument)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(redact_url(a) if isinstance(a, str) else a for a in record.args)
        if isinstance(record.msg, str) and "=" in record.msg:
            record.msg = redact_url(record.msg)
        return True


def install_redaction() -> None:
    """Put RedactCredentials on uvicorn's loggers (idempotent)."""
    for name in ("uvicorn.access", "uvicorn.error", "uvicorn"):
        lg = logging.getLogger(name)
        if not any(isinstance(f, RedactCredentials) for f in lg.filters):
            lg.addFilter(RedactCredentials())


class JsonFormatter(logging.Formatter):
    """Format a record as `{"ts", "level", "logger", "msg", ...fields}`."""

    def format(self, record: logging.LogRecord) -> str:
        out: dict = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created))
            + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict):
            out.update(fields)
        if record.exc_info:
            out["exc"] = self.formatException(record.exc_info)
        return json.dumps(out, default=str)


def configure_logging(level: str = "info") -> None:
    """Route the root, uvicorn and zenoh loggers to stderr as JSON lines (idempotent)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger()
    for h in list(root.handlers):
        if isinstance(h.formatter, JsonFormatter):
            root.removeHandler(h)
    root.addHandler(handler)
    root.setLevel(level.upper())
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        lg = logging.getLogger(name)
        lg.handlers.clear()
        lg.propagate = True
    install_redaction()
