"""A stream's refusals: each one an error code of the protocol."""
from __future__ import annotations

from actseg.protocol import ErrorCode


class SessionError(Exception):
    def __init__(self, code: ErrorCode, message: str, counter: int | None = None, fatal: bool = False):
        super().__init__(message)
        self.code, self.message, self.counter, self.fatal = code, message, counter, fatal
