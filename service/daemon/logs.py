"""Structured logs: one JSON object per line on stderr (journald and container runtimes collect it there).

Every record has ts (ISO 8601 UTC), level, logger, msg; keyword context passed as `extra={...}` becomes more
keys (stream, code, peer, ...). Python warnings and uncaught exceptions go through the same formatter, so
nothing but JSON ever reaches stderr from the daemon.
"""
from __future__ import annotations

import json
import logging
import sys
import time
import traceback

_STANDARD = set(vars(logging.LogRecord("x", 0, "x", 0, "x", None, None))) | {"message", "asctime", "taskName"}


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        out = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key, value in record.__dict__.items():
            if key not in _STANDARD and not key.startswith("_"):
                out[key] = value
        if record.exc_info:
            out["exc"] = "".join(traceback.format_exception(*record.exc_info)).rstrip()
        return json.dumps(out, default=str, ensure_ascii=False)


def setup_logging(level: str = "info", stream=None) -> logging.Logger:
    """Route the root logger, warnings and uncaught exceptions to JSON lines on `stream` (default stderr)."""
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(level.upper())
    logging.captureWarnings(True)

    def excepthook(kind, value, tb):
        logging.getLogger("actseg.daemon").critical("uncaught exception", exc_info=(kind, value, tb))

    sys.excepthook = excepthook
    return logging.getLogger("actseg.daemon")


class RateLimitedLog:
    """At most `burst` log lines per key per `window` seconds; the rest are counted and reported once.

    Keys hold peer-chosen names (stream ids), so the table is bounded: beyond `max_keys` the oldest windows
    are reported and forgotten (a flood of fresh names cannot grow the daemon's memory)."""

    def __init__(self, burst: int = 10, window: float = 10.0, max_keys: int = 1024,
                 logger: logging.Logger | None = None):
        self.burst, self.window, self.max_keys = burst, window, max_keys
        self.log = logger or logging.getLogger("actseg.daemon")
        self._state: dict = {}

    def _evict(self) -> None:
        for old in list(self._state)[:max(1, len(self._state) // 4)]:   # dicts keep insertion order
            _start, _count, suppressed = self._state.pop(old)
            if suppressed:
                self.log.warning("similar messages suppressed",
                                 extra={"key": str(old)[:200], "suppressed": suppressed})

    def warning(self, key, msg: str, **extra) -> None:
        now = time.monotonic()
        if key not in self._state and len(self._state) >= self.max_keys:
            self._evict()
        start, count, suppressed = self._state.get(key, (now, 0, 0))
        if now - start > self.window:
            if suppressed:
                self.log.warning("similar messages suppressed", extra={"key": str(key), "suppressed": suppressed})
            start, count, suppressed = now, 0, 0
        if count < self.burst:
            self.log.warning(msg, extra=extra)
            count += 1
        else:
            suppressed += 1
        self._state[key] = (start, count, suppressed)
