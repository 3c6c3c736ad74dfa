"""Structured logs: one JSON object per line on stderr (journald and container runtimes collect it there).

Every record has ts (ISO 8601 UTC), level, logger, msg; keyword context passed as `extra={...}` becomes more
keys (stream, code, peer, ...). Python warnings and uncaught exceptions go through the same formatter, so
nothing but JSON ever reaches stderr from the daemon.
"""
from __future__ import annotations

import errno
import json
import logging
import sys
import time
import traceback

_STANDARD = set(vars(logging.LogRecord("x", 0, "x", 0, "x", None, None))) | {"message", "asctime", "taskName"}


class JsonFormatter(logging.Formatter):
    """`fields`: keys every line carries (a shard's "shard": its index, so that the lines of several daemons on
    one stderr can be told apart)."""

    def __init__(self, fields: dict | None = None):
        super().__init__()
        self.fields = dict(fields or {})

    def format(self, record: logging.LogRecord) -> str:
        out = {
            "ts": time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(record.created)) + f".{int(record.msecs):03d}Z",
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
            **self.fields,
        }
        for key, value in record.__dict__.items():
            if key not in _STANDARD and not key.startswith("_"):
                out[key] = value
        if record.exc_info:
            out["exc"] = "".join(traceback.format_exception(*record.exc_info)).rstrip()
        return json.dumps(out, default=str, ensure_ascii=False)


def setup_logging(level: str = "info", stream=None, fields: dict | None = None) -> logging.Logger:
    """Route the root logger, warnings and uncaught exceptions to JSON lines on `stream` (default stderr), each
    with `fields` (JsonFormatter)."""
    handler = logging.StreamHandler(stream or sys.stderr)
    handler.setFormatter(JsonFormatter(fields))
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
    """At most `burst` log lines per event kind per `window` seconds; the rest are counted and reported in one
    "similar messages suppressed" line when the window ends (``report_expired``, called by housekeeping, or the
    kind's next line).

    The key is the event kind (what happened: "frames for a stream that is not open", "stream opened", a disk
    error of the checkpoints), never a name a peer chooses: a flood of ever-new stream names is one kind, so
    the log grows by at most burst lines per window and kind however many names it uses. Keys are tuples of
    fixed words and error codes; their number is bounded by the code, and `max_keys` bounds it regardless."""

    def __init__(self, burst: int = 10, window: float = 10.0, max_keys: int = 256, logger=None):
        self.burst, self.window, self.max_keys = burst, window, max_keys
        self.log = logger or logging.getLogger("actseg.daemon")
        self._state: dict = {}           # key -> [window start, lines logged, suppressed]
        self.suppressed_total = 0

    def _report(self, key, suppressed: int) -> None:
        if suppressed:
            self.log.warning("similar messages suppressed", extra={"key": "/".join(map(str, key))[:200],
                                                                   "suppressed": suppressed,
                                                                   "window_s": self.window})

    def emit(self, level: int, key, msg: str, **extra) -> bool:
        """Log `msg` unless its kind has had `burst` lines in this window; True if it was logged."""
        key = key if isinstance(key, tuple) else (key,)
        now = time.monotonic()
        state = self._state.get(key)
        if state is None:
            if len(self._state) >= self.max_keys:
                self.report_expired(now, force=True)
            state = self._state[key] = [now, 0, 0]
        elif now - state[0] > self.window:
            self._report(key, state[2])
            state[:] = [now, 0, 0]
        if state[1] < self.burst:
            state[1] += 1
            self.log.log(level, msg, extra=extra)
            return True
        state[2] += 1
        self.suppressed_total += 1
        return False

    def warning(self, key, msg: str, **extra) -> bool:
        return self.emit(logging.WARNING, key, msg, **extra)

    def info(self, key, msg: str, **extra) -> bool:
        return self.emit(logging.INFO, key, msg, **extra)

    def error(self, key, msg: str, **extra) -> bool:
        return self.emit(logging.ERROR, key, msg, **extra)

    def report_expired(self, now: float | None = None, force: bool = False) -> None:
        """Report and forget the kinds whose window has ended (all of them with `force`)."""
        now = time.monotonic() if now is None else now
        for key, (start, _count, suppressed) in list(self._state.items()):
            if force or now - start > self.window:
                self._report(key, suppressed)
                del self._state[key]


def disk_error(metrics, ratelog, what: str, exc: BaseException, stream: str | None = None) -> None:
    """A checkpoint or recording the disk refused: counted by kind and errno, logged rate-limited per kind and
    errno; the daemon and the other streams go on."""
    name = errno.errorcode.get(getattr(exc, "errno", None) or 0, type(exc).__name__)
    metrics.disk_errors.labels(what, name).inc()
    ratelog.error(("disk", what, name), f"{what} failed: {name}", stream=stream, errno=name,
                  error=f"{type(exc).__name__}: {exc}")
