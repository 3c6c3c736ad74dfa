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


class ShardUnavailable(DaemonTimeout):
    """A stream's shard cannot be told: it is open on no shard that answered, and a shard it could be on
    (see protocol/SPEC.md, "Shards") did not answer. Opening it elsewhere could make a second copy of a stream
    still open there, so nothing is opened. `missing` maps those shards to why they did not answer."""

    def __init__(self, stream: str, missing: dict):
        self.stream, self.missing = stream, dict(missing)
        why = "; ".join(f"shard {i}: {text}" for i, text in sorted(self.missing.items()))
        super().__init__(f"cannot tell which shard holds stream {stream}: it is open on no shard that answered, "
                         f"and shard{'s' if len(self.missing) > 1 else ''} "
                         f"{', '.join(map(str, sorted(self.missing)))} where it could be did not answer ({why}); "
                         "nothing was opened: retry when the shard is back")


class ShardConflict(DaemonError):
    """A stream is open on several shards at once (opened by rigs that did not look before they hashed, or by
    hand): a client cannot choose, so it opens nothing. Close it on all but one (`actseg streams close NAME
    --control ENDPOINT` with that shard's control endpoint)."""

    def __init__(self, stream: str, holders):
        self.holders = tuple(holders)
        super().__init__(ErrorCode.STREAM_EXISTS,
                         f"stream {stream} is open on shards {', '.join(map(str, self.holders))} at once: close "
                         "it on all but one (actseg streams close NAME --control that shard's control endpoint)",
                         "open", stream)
