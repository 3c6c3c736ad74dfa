"""The messages of protocol v1, one dataclass each, with the schema (field kinds, in canonical order).

Directions (SPEC.md section per direction):
  INGEST   rig -> daemon        (DEALER -> ROUTER):  open, frames, close, heartbeat
  REPLY    daemon -> rig        (ROUTER -> DEALER):  opened, error, ack, closed
  PUBLISH  daemon -> subscriber (PUB -> SUB, first frame = topic = stream id): stream_opened, update, boundary,
                                stream_closed, daemon_heartbeat (topic "$daemon")
  CONTROL  client -> daemon     (REQ/DEALER -> ROUTER): status, list_streams, snapshot, close_stream
  CONTROL_REPLY daemon -> client: status_reply, streams_reply, snapshot_reply, closed, error

Every message about one stream that the daemon publishes (and `opened`, `snapshot_reply`, the stream summaries)
carries its `incarnation` (protocol/incarnation.py): which opening of the stream id it belongs to. Sequence
numbers count within one incarnation.
"""
from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from actseg.protocol import limits
from actseg.protocol import settings as settings_decl
from actseg.protocol.errors import ErrorCode, ProtocolError
from actseg.protocol.fields import (COUNTER, DIMS, INCARNATION, LAG, NAME, SEQ, STREAM_ID, TEXT, Array, Bool, Field,
                                    Float, Int, Optional, Record, RecordList, Str)
from actseg.protocol.settings import StreamSettings, check_settings

# The settings of `open` and `stream_opened` (their schema, attributes and cross-field checks) come from their
# one declaration, protocol/settings.py; `stream_profile` says when a self-calibrating stream switches.
_FRAME_ROWS = Array(dtypes=("<f8", "<f4"), ndims=(2,), max_cols=limits.MAX_DIMS, nan=True, inf=False)
_TIMESTAMPS = Array(dtypes=("<f8",), ndims=(1,))
_NOISE_SD = settings_decl.NOISE_SD
SETTINGS_FIELDS = settings_decl.WIRE_FIELDS
SETTINGS_NAMES = settings_decl.WIRE_NAMES


def _with_settings(cls):
    """The wire settings as flat attributes after the ones `cls` declares (its dataclass fields, in schema
    order): decoding builds the message positionally, as any other, and ``Open("s", 3, 0.01, lag=30)`` works."""
    annotations = dict(cls.__dict__.get("__annotations__", {}))
    for name, annotation, default in settings_decl.message_attributes():
        annotations[name] = annotation
        if default is not dataclasses.MISSING:
            setattr(cls, name, default)
    cls.__annotations__ = annotations
    return cls


class Message:
    """Base of all messages. Subclasses declare TYPE, FIELDS (canonical order) and matching dataclass fields."""
    TYPE: ClassVar[str]
    FIELDS: ClassVar[tuple]

    def validate(self) -> None:
        """Cross-field checks, run after every field passed its own check (decode) and before encode."""

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in self.FIELDS}


# ------------------------------------------------------------------------------------------------- ingest
@dataclass(slots=True, eq=False)
@_with_settings
class Open(Message):
    """Open (or resume) a stream with these settings (flat attributes: protocol/settings.py)."""
    TYPE: ClassVar[str] = "open"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID),) + SETTINGS_FIELDS
    stream: str

    def validate(self):
        check_settings(self)

    def settings(self) -> StreamSettings:
        return StreamSettings(**{n: getattr(self, n) for n in SETTINGS_NAMES})

    @classmethod
    def of(cls, stream: str, settings: StreamSettings) -> "Open":
        return cls(stream, **settings.wire_values())


@dataclass(slots=True, eq=False)
class Frames(Message):
    """A batch of n consecutive frames: counters counter..counter+n-1, one timestamp per frame, x is n x dims."""
    TYPE: ClassVar[str] = "frames"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("counter", COUNTER),
                               Field("ts", _TIMESTAMPS), Field("x", _FRAME_ROWS))
    stream: str
    counter: int
    ts: np.ndarray
    x: np.ndarray

    def validate(self):
        if self.ts.shape[0] != self.x.shape[0]:
            raise ProtocolError(ErrorCode.BAD_ARRAY, f"{self.ts.shape[0]} timestamps for {self.x.shape[0]} frames")
        if self.counter + self.x.shape[0] - 1 > limits.MAX_COUNTER:
            raise ProtocolError(ErrorCode.OUT_OF_RANGE, "frame counter overflows int64")


@dataclass(slots=True, eq=False)
class Close(Message):
    TYPE: ClassVar[str] = "close"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID),)
    stream: str


@dataclass(slots=True, eq=False)
class Heartbeat(Message):
    """Liveness from a rig; with a stream it also asks for an `ack` of that stream."""
    TYPE: ClassVar[str] = "heartbeat"
    FIELDS: ClassVar[tuple] = (Field("stream", Optional(inner=STREAM_ID), False, None),
                               Field("t", Float(), False, 0.0))
    stream: str | None = None
    t: float = 0.0


# -------------------------------------------------------------------------------------------------- reply
@dataclass(slots=True, eq=False)
class Opened(Message):
    """Answer to `open`: `next_counter` is the first counter the daemon still needs (resume point)."""
    TYPE: ClassVar[str] = "opened"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("incarnation", INCARNATION), Field("resumed", Bool()),
                               Field("next_counter", COUNTER), Field("seq", SEQ), Field("durable", Bool()))
    stream: str
    incarnation: int
    resumed: bool
    next_counter: int
    seq: int
    durable: bool


@dataclass(slots=True, eq=False)
class ErrorMessage(Message):
    """Something the peer sent was refused. `ref_type`/`stream`/`counter` say which message (nil when unknown)."""
    TYPE: ClassVar[str] = "error"
    FIELDS: ClassVar[tuple] = (Field("code", Int(0, 999)), Field("message", TEXT),
                               Field("ref_type", Optional(inner=NAME), False, None),
                               Field("stream", Optional(inner=STREAM_ID), False, None),
                               Field("counter", Optional(inner=COUNTER), False, None))
    code: int
    message: str
    ref_type: str | None = None
    stream: str | None = None
    counter: int | None = None

    def to_exception(self) -> ProtocolError:
        err = ProtocolError(self.code, self.message)
        err.ref_type, err.stream, err.counter = self.ref_type, self.stream, self.counter
        return err


@dataclass(slots=True, eq=False)
class Ack(Message):
    """Every frame with counter <= `counter` is processed (durable=False) or covered by a checkpoint (True)."""
    TYPE: ClassVar[str] = "ack"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("counter", COUNTER), Field("durable", Bool()))
    stream: str
    counter: int
    durable: bool


@dataclass(slots=True, eq=False)
class Closed(Message):
    """Answer to `close`: the stream is gone; `frames` is how many frames its engine absorbed, `next_counter`
    the first counter it had not seen."""
    TYPE: ClassVar[str] = "closed"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("frames", COUNTER), Field("next_counter", COUNTER))
    stream: str
    frames: int
    next_counter: int


# ------------------------------------------------------------------------------------------------ publish
@dataclass(slots=True, eq=False)
@_with_settings
class StreamOpened(Message):
    """A stream opened: the settings it starts with (nu stays nil when the model's default applies)."""
    TYPE: ClassVar[str] = "stream_opened"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("incarnation", INCARNATION),
                               Field("seq", SEQ)) + SETTINGS_FIELDS
    stream: str
    incarnation: int
    seq: int

    def validate(self):
        check_settings(self)

    def settings(self) -> StreamSettings:
        return StreamSettings(**{n: getattr(self, n) for n in SETTINGS_NAMES})

    @classmethod
    def of(cls, stream: str, incarnation: int, seq: int, settings: StreamSettings) -> "StreamOpened":
        return cls(stream, incarnation, seq, **settings.wire_values())


_UPDATE_P = Array(dtypes=("<f8",), ndims=(1, 2), max_cols=limits.MAX_LAG + 1, nan=True)


@dataclass(slots=True, eq=False)
class Update(Message):
    """Boundary probabilities for n consecutive analysis frames.

    Row i belongs to the analysis frame that starts at input frame f_i = frame + i*step (step: the stream's
    decimation, input frames per analysis frame) and was published once its last input frame arrived. p has
    shape (n,) holding q(lag) = P(input frame f_i - lag*step starts a segment | the input so far), or
    (n, lag+1) holding q(0..lag) when the stream was opened with all_lags; lag counts analysis frames. ts echoes
    the source timestamp of each analysis frame's last input frame (NaN when none of its frames arrived).
    """
    TYPE: ClassVar[str] = "update"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("incarnation", INCARNATION), Field("seq", SEQ),
                               Field("frame", COUNTER), Field("lag", LAG), Field("p", _UPDATE_P),
                               Field("ts", Array(dtypes=("<f8",), ndims=(1,), nan=True)),
                               Field("step", Int(1, limits.MAX_DECIMATION), False, 1))
    stream: str
    incarnation: int
    seq: int
    frame: int
    lag: int
    p: np.ndarray
    ts: np.ndarray
    step: int = 1

    def validate(self):
        n = self.p.shape[0]
        if self.ts.shape[0] != n:
            raise ProtocolError(ErrorCode.BAD_ARRAY, f"{self.ts.shape[0]} timestamps for {n} updates")
        if self.p.ndim == 2 and self.p.shape[1] != self.lag + 1:
            raise ProtocolError(ErrorCode.BAD_ARRAY, f"all-lags p has {self.p.shape[1]} columns for lag={self.lag}")


# "<stream>:<event key>"; the key is the boundary frame for the threshold policy, an event number for policies
# whose events move between revisions.
EVENT_ID = Str(max_len=97, pattern=re.compile(r"[A-Za-z0-9_.\-]{1,64}:[A-Za-z0-9_.\-]{1,32}"))


@dataclass(slots=True, eq=False)
class Boundary(Message):
    """A boundary event: frame `frame` (at `time` = frame*dt seconds) starts a segment with probability p.

    `id` is "<stream>:<key>", stable across re-sends and revisions; a later message with the same id and a
    higher `revision` replaces an earlier one. `final`: no further revision will follow; `confirmed`: the event
    stands (a final, unconfirmed publication retracts an earlier provisional one).
    """
    TYPE: ClassVar[str] = "boundary"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("incarnation", INCARNATION), Field("seq", SEQ),
                               Field("id", EVENT_ID), Field("frame", COUNTER), Field("time", Float(0.0)),
                               Field("p", Float(0.0, 1.0)),
                               Field("revision", Int(0, 2**31 - 1)), Field("final", Bool(), False, True),
                               Field("confirmed", Bool(), False, True))
    stream: str
    incarnation: int
    seq: int
    id: str
    frame: int
    time: float
    p: float
    revision: int = 0
    final: bool = True
    confirmed: bool = True


@dataclass(slots=True, eq=False)
class StreamClosed(Message):
    TYPE: ClassVar[str] = "stream_closed"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("incarnation", INCARNATION), Field("seq", SEQ),
                               Field("frames", COUNTER), Field("reason", NAME))
    stream: str
    incarnation: int
    seq: int
    frames: int
    reason: str


PROFILE_STATUS = ("fixed", "preset", "calibrated", "failed")


@dataclass(slots=True, eq=False)
class StreamProfile(Message):
    """The model settings a stream uses from input frame `frame` on (published to subscribers and sent to the
    stream's rig). status: "fixed" (the open's or the daemon's settings, never recalibrated), "preset" (a
    granularity's built-in preset until the stream has calibrated), "calibrated" (fitted on `seconds` of the
    stream's own analysis frames), "failed" (a calibration could not succeed: `message` says why, and the
    settings stay those in use before). `revision` counts the switches of the stream (0 at open)."""
    TYPE: ClassVar[str] = "stream_profile"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("incarnation", INCARNATION), Field("seq", SEQ),
                               Field("revision", Int(0, 2**31 - 1)), Field("frame", COUNTER), Field("status", NAME),
                               Field("granularity", Optional(inner=NAME), False, None),
                               Field("order", Int(0, limits.MAX_ORDER)), Field("noise_sd", _NOISE_SD),
                               Field("coef_var", Float(0.0, lo_open=True)),
                               Field("nu", Optional(inner=Float(0.0, lo_open=True)), False, None),
                               Field("hazard", Float(0.0, 1.0, lo_open=True, hi_open=True)),
                               Field("seconds", Float(0.0), False, 0.0), Field("message", TEXT, False, ""))
    stream: str
    incarnation: int
    seq: int
    revision: int
    frame: int
    status: str
    granularity: str | None = None
    order: int = 3
    noise_sd: Any = 0.05
    coef_var: float = 160.0
    nu: float | None = None
    hazard: float = 1 / 120
    seconds: float = 0.0
    message: str = ""

    def validate(self):
        if self.status not in PROFILE_STATUS:
            raise ProtocolError(ErrorCode.OUT_OF_RANGE, f"status must be one of {', '.join(PROFILE_STATUS)}")


@dataclass(slots=True, eq=False)
class DaemonHeartbeat(Message):
    """Published on topic "$daemon" every heartbeat interval: subscribers learn the daemon (and their
    subscription) is alive."""
    TYPE: ClassVar[str] = "daemon_heartbeat"
    FIELDS: ClassVar[tuple] = (Field("t", Float()), Field("uptime", Float(0.0)),
                               Field("streams", Int(0, limits.MAX_STREAMS_IN_LIST)))
    t: float
    uptime: float
    streams: int


# ------------------------------------------------------------------------------------------------ control
@dataclass(slots=True, eq=False)
class StatusRequest(Message):
    TYPE: ClassVar[str] = "status"
    FIELDS: ClassVar[tuple] = ()


@dataclass(slots=True, eq=False)
class ListStreamsRequest(Message):
    TYPE: ClassVar[str] = "list_streams"
    FIELDS: ClassVar[tuple] = ()


@dataclass(slots=True, eq=False)
class SnapshotRequest(Message):
    TYPE: ClassVar[str] = "snapshot"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID),)
    stream: str


@dataclass(slots=True, eq=False)
class CloseStreamRequest(Message):
    """Close a stream from the control socket (an operator's `actseg streams close`), as its rig's `close`
    would: final events, `stream_closed` with reason "closed_by_control"; answered with `closed`."""
    TYPE: ClassVar[str] = "close_stream"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID),)
    stream: str


@dataclass(slots=True, eq=False)
class StatusReply(Message):
    TYPE: ClassVar[str] = "status_reply"
    FIELDS: ClassVar[tuple] = (Field("version", Str(max_len=limits.MAX_DAEMON_TEXT, printable=True)),
                               Field("uptime", Float(0.0)), Field("streams", Int(0, limits.MAX_STREAMS_IN_LIST)),
                               Field("frames_in", COUNTER), Field("errors", COUNTER), Field("durable", Bool()),
                               Field("engine_bytes", COUNTER, False, 0), Field("engine_budget", COUNTER, False, 0),
                               Field("left_on_disk", COUNTER, False, 0))
    version: str
    uptime: float
    streams: int
    frames_in: int
    errors: int
    durable: bool
    engine_bytes: int = 0      # engine memory the open streams hold
    engine_budget: int = 0     # the daemon-wide engine-memory budget
    left_on_disk: int = 0      # checkpointed streams not restored for want of room (their files stay)


STREAM_SUMMARY = Record(fields=(Field("stream", STREAM_ID), Field("incarnation", INCARNATION), Field("dims", DIMS),
                                Field("lag", LAG), Field("frames", COUNTER), Field("seq", SEQ),
                                Field("next_counter", COUNTER)))


@dataclass(slots=True, eq=False)
class StreamsReply(Message):
    TYPE: ClassVar[str] = "streams_reply"
    FIELDS: ClassVar[tuple] = (Field("streams", RecordList(record=STREAM_SUMMARY,
                                                           max_items=limits.MAX_STREAMS_IN_LIST)),)
    streams: list


EVENT_RECORD = Record(fields=(Field("id", EVENT_ID), Field("seq", SEQ), Field("frame", COUNTER),
                              Field("time", Float(0.0)), Field("p", Float(0.0, 1.0)),
                              Field("revision", Int(0, 2**31 - 1)), Field("final", Bool(), False, True),
                              Field("confirmed", Bool(), False, True)))


@dataclass(slots=True, eq=False)
class SnapshotReply(Message):
    """The state of a stream as of sequence number `seq` (Clone pattern): apply published messages with a
    higher seq on top. `q` holds q_t(0..lag) for the last processed frame t = `frame` (nil before any frame);
    `events` the most recent boundary events (oldest first). `frame` is the input frame where the last analysis
    frame starts and `step` the stream's decimation, as in `update`."""
    TYPE: ClassVar[str] = "snapshot_reply"
    FIELDS: ClassVar[tuple] = (Field("stream", STREAM_ID), Field("incarnation", INCARNATION), Field("seq", SEQ),
                               Field("dims", DIMS), Field("dt", Float(limits.MIN_DT, limits.MAX_DT)), Field("lag", LAG),
                               Field("frame", Optional(inner=COUNTER), False, None),
                               Field("q", Optional(inner=Array(dtypes=("<f8",), ndims=(1,),
                                                               max_rows=limits.MAX_LAG + 1, nan=True)), False, None),
                               Field("events", RecordList(record=EVENT_RECORD), False, []),
                               Field("next_counter", COUNTER, False, 0),
                               Field("step", Int(1, limits.MAX_DECIMATION), False, 1))
    stream: str
    incarnation: int
    seq: int
    dims: int
    dt: float
    lag: int
    frame: int | None = None
    q: np.ndarray | None = None
    events: list = field(default_factory=list)
    next_counter: int = 0
    step: int = 1

    def validate(self):
        if (self.q is None) != (self.frame is None):
            raise ProtocolError(ErrorCode.BAD_ARRAY, "q and frame are both set or both nil")
        if self.q is not None and self.q.shape[0] != self.lag + 1:
            raise ProtocolError(ErrorCode.BAD_ARRAY, f"q has {self.q.shape[0]} values for lag={self.lag}")


# --------------------------------------------------------------------------------------------- registries
def _registry(*classes) -> dict[str, type[Message]]:
    return {c.TYPE: c for c in classes}


INGEST = _registry(Open, Frames, Close, Heartbeat)
REPLY = _registry(Opened, ErrorMessage, Ack, Closed, StreamProfile)
PUBLISH = _registry(StreamOpened, Update, Boundary, StreamClosed, DaemonHeartbeat, StreamProfile)
CONTROL = _registry(StatusRequest, ListStreamsRequest, SnapshotRequest, CloseStreamRequest)
CONTROL_REPLY = _registry(StatusReply, StreamsReply, SnapshotReply, Closed, ErrorMessage)
ALL = {**INGEST, **REPLY, **PUBLISH, **CONTROL, **CONTROL_REPLY}

DAEMON_TOPIC = b"$daemon"   # PUB topic of daemon_heartbeat; '$' cannot appear in a stream id


def _check_schema_matches_dataclass() -> None:
    # The canonical field order is FIELDS; keep the dataclass in the same order so positional use is safe.
    for cls in ALL.values():
        names = tuple(f.name for f in dataclasses.fields(cls))
        assert names == tuple(f.name for f in cls.FIELDS), (cls.TYPE, names)


_check_schema_matches_dataclass()
