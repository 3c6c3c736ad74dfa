"""Exceptions of the client library."""
from __future__ import annotations

from actseg.protocol import ErrorCode, ErrorMessage, ProtocolError


class DaemonError(ProtocolError):
    """The daemon refused something we sent: `code` (ErrorCode), `message`, and which message it was about
    (`ref_type`, `stream`, `counter`; None where the daemon could not tell)."""

    def __init__(self, code, message: str, ref_type=None, stream=None, counter=None):
        super().__init__(code, message)
        self.ref_type, self.stream, self.counter = ref_type, stream, counter

    @classmethod
    def from_message(cls, msg: ErrorMessage) -> "DaemonError":
        return cls(msg.code, msg.message, msg.ref_type, msg.stream, msg.counter)

    @property
    def is_warning(self) -> bool:
        return isinstance(self.code, ErrorCode) and self.code.is_warning


class DaemonTimeout(TimeoutError):
    """No answer from the daemon in time (not running, unreachable, or overloaded)."""
