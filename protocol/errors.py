"""Error codes of the actseg wire protocol and the one exception type the codec raises.

Codes are stable integers (they travel in `error` messages and label metrics); names are for humans and logs.
1xx: the bytes are not a valid message. 2xx: a valid message the stream's state refuses.
3xx: control requests. 5xx: the daemon's own trouble. SPEC.md lists each code with its meaning.
"""
from __future__ import annotations

from enum import IntEnum


class ErrorCode(IntEnum):
    # -- decoding and validation (actseg.protocol.decode raises these) --
    MALFORMED = 100            # not msgpack, truncated, trailing bytes, nesting too deep
    NOT_A_MAP = 101            # the top-level object is not a map with string keys
    UNSUPPORTED_VERSION = 102  # `v` missing or not a major version this peer speaks
    UNKNOWN_TYPE = 103         # `type` missing or not a known message type (for this direction)
    MISSING_FIELD = 104        # a required field is absent
    UNKNOWN_FIELD = 105        # a field this schema version does not define
    WRONG_TYPE = 106           # a field has the wrong msgpack type
    OUT_OF_RANGE = 107         # a number outside its allowed range, a string outside its charset
    LIMIT_EXCEEDED = 108       # a string, list, array or batch longer than its limit
    BAD_ARRAY = 109            # dtype not allowed, shape inconsistent with the bytes or with other fields
    BAD_VALUE = 110            # inf where a finite number is required, NaN where not allowed
    TOO_LARGE = 111            # the whole message exceeds MAX_MESSAGE_BYTES
    # -- stream state (the daemon answers with these) --
    UNKNOWN_STREAM = 200       # frames/close/snapshot for a stream that is not open
    STREAM_EXISTS = 201        # open of an already-open stream with different settings
    DIMS_MISMATCH = 202        # frames whose row length differs from the stream's dims
    TIMESTAMPS_BACKWARDS = 203 # a timestamp earlier than the previous frame's
    GAP_TOO_LARGE = 204        # a frame-counter jump larger than the daemon fills with missing frames
    TOO_MANY_STREAMS = 205     # the daemon's max_streams is reached
    BAD_SETTINGS = 206         # the engine refused the model settings
    UNSUPPORTED = 207          # a defined but not yet supported setting (e.g. `profile`)
    BAD_COUNTER = 208          # a frame counter before the stream's first_counter
    DUPLICATE_FRAMES = 209     # frames already processed (dropped; normal after a re-send: a warning)
    LATE_FRAMES = 210          # frames arriving after their slot was treated as missing (dropped)
    RESUME_REQUIRED = 211      # the daemon restarted from a checkpoint: re-open and re-send from `counter`
    CANNOT_RESUME = 212        # the stream's checkpoint was refused or lost: frames it acknowledged are gone;
                               # only an `open` with first_counter >= `counter` starts it afresh
    MEMORY_BUDGET = 213        # the daemon's engine-memory budget cannot hold this stream now
    PEER_QUOTA = 214           # this peer holds its share of the daemon's streams or engine memory
    # -- control --
    BAD_REQUEST = 300          # a control request the daemon cannot serve
    # -- the daemon itself --
    INTERNAL = 500             # the engine or daemon raised unexpectedly (the stream is closed)
    OVERLOADED = 503           # the daemon sheds load (control requests beyond a peer's rate, no descriptors left)

    @property
    def is_warning(self) -> bool:
        """Warnings report dropped input that a correct client may legitimately send (re-sends)."""
        return self in (ErrorCode.DUPLICATE_FRAMES,)


class ProtocolError(Exception):
    """A message that does not conform to the protocol. `decode` raises nothing else on any input."""

    def __init__(self, code: ErrorCode | int, message: str):
        try:
            code = ErrorCode(code)
        except ValueError:
            pass  # a code from a newer peer: keep the integer
        super().__init__(f"{getattr(code, 'name', code)} ({int(code)}): {message}")
        self.code = code
        self.message = message
