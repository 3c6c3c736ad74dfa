"""What a rig client does, without any I/O: build messages, track counters, keep unacknowledged frames, and
interpret the daemon's replies. RigPublisher (blocking) and AsyncRigPublisher (asyncio) wrap it with sockets.

Unacknowledged frames. Every batch sent stays in `unacked` until an `ack` covers its last counter, so after a
daemon restart (or a dropped connection) `resend_batches()` yields exactly what the daemon may not have.
The daemon drops duplicates by frame counter (a re-send of something it has is harmless: a DUPLICATE_FRAMES
warning). `max_unacked` bounds the buffer: the wrappers block until acks make room (end-to-end backpressure).
"""
from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from actseg.protocol import (REPLY, Ack, Close, Closed, ErrorCode, ErrorMessage, Heartbeat, Open, Opened,
                             ProtocolError, StreamProfile, StreamSettings, decode, encode)
from actseg.protocol.settings import check_names
from actseg.protocol.codec import encode_frames
from actseg.protocol.limits import MAX_BATCH_FRAMES, MAX_BATCH_VALUES
from actseg.client.errors import DaemonError


@dataclass
class StreamState:
    stream: str
    dims: int
    next_counter: int
    opened: Opened | None = None
    acked: int = -1                        # highest counter the daemon acknowledged
    unacked: deque = field(default_factory=deque)   # (first counter, ts, x) batches not yet acknowledged
    unacked_frames: int = 0
    last_ts: float = -np.inf
    frames_sent: int = 0
    closed: Closed | None = None
    processed: int = -1                    # highest counter the daemon has handled (any ack)
    open_bytes: bytes = b""                # the `open` message, re-sent to resume after a daemon restart
    resume_from: int | None = None         # RESUME_REQUIRED: re-open, then re-send unacked frames from here
    resumed_at: int | None = None          # the last resume point handled (later duplicates of the error are stale)


def requested_settings(dims=None, dt=None, channels=(), settings: StreamSettings | None = None,
                       **changes) -> StreamSettings:
    """What a rig's `open` asks for: dims, dt, channels and keyword settings (the names of StreamSettings that
    `open` carries; anything else is a TypeError), or a StreamSettings, optionally with keyword changes."""
    check_names(changes)
    if settings is not None:
        if dims is not None or dt is not None or tuple(channels):
            raise TypeError("give either settings or dims, dt and channels")
        return settings.replace(**changes) if changes else settings
    if dims is None or dt is None:
        raise TypeError("open needs dims and dt (or settings=StreamSettings(...))")
    return StreamSettings(int(dims), float(dt), tuple(channels), **changes)


class RigCore:
    def __init__(self, max_unacked: int = 100_000):
        self.max_unacked = int(max_unacked)
        self.streams: dict[str, StreamState] = {}
        self.pending_errors: deque = deque()   # DaemonErrors to raise on the next call
        self.warnings: list = []               # DaemonErrors that are only warnings (duplicates after re-send)
        self._answers: dict = {}               # (kind, stream) -> Opened / Closed / DaemonError for open/close
        self.profiles: dict = {}               # stream -> the latest StreamProfile

    # -- building messages ---------------------------------------------------------------------------------
    @staticmethod
    def open_message(stream: str, settings: StreamSettings) -> bytes:
        return encode(Open.of(stream, settings))

    def frames_message(self, stream: str, X, ts=None) -> tuple[bytes, int, np.ndarray, np.ndarray]:
        """Encode a batch (n, L) or one frame (L,); returns (bytes, first counter, ts, X) and books it."""
        st = self.streams.get(stream)
        if st is None:
            raise ValueError(f"stream {stream!r} is not open (call open first)")
        X = np.asarray(X)
        if X.ndim == 1:
            X = X[None, :]
        if X.dtype != np.float32:
            X = X.astype(np.float64, copy=False)
        X = np.ascontiguousarray(X)
        n = X.shape[0]
        if X.ndim != 2 or X.shape[1] != st.dims:
            raise ValueError(f"frames must have {st.dims} values, got shape {X.shape}")
        if not 1 <= n <= MAX_BATCH_FRAMES or n * st.dims > MAX_BATCH_VALUES:
            raise ValueError(f"a batch holds 1..{MAX_BATCH_FRAMES} frames and at most {MAX_BATCH_VALUES} values")
        if ts is None:
            ts = np.full(n, time.time())
        else:
            ts = np.asarray(ts, dtype=np.float64)
            if ts.shape != (n,):     # one timestamp for the batch (broadcast_to is the slow part at one frame)
                ts = np.ascontiguousarray(np.broadcast_to(ts, (n,)))
            elif not ts.flags.c_contiguous:
                ts = np.ascontiguousarray(ts)
        counter = st.next_counter
        data = encode_frames(stream, counter, ts, X)
        st.next_counter += n
        st.frames_sent += n
        st.last_ts = float(ts[-1])
        st.unacked.append((counter, ts, X))
        st.unacked_frames += n
        return data, counter, ts, X

    @staticmethod
    def close_message(stream: str) -> bytes:
        return encode(Close(stream))

    @staticmethod
    def heartbeat_message(stream: str | None = None) -> bytes:
        return encode(Heartbeat(stream, time.time()))

    def resend_batches(self, stream: str, from_counter: int | None = None):
        """The unacknowledged batches (first counter, ts, x) at or after from_counter, re-encoded."""
        st = self.streams[stream]
        for counter, ts, X in st.unacked:
            end = counter + X.shape[0]
            if from_counter is not None and end <= from_counter:
                continue
            skip = 0 if from_counter is None else max(0, from_counter - counter)
            yield encode_frames(stream, counter + skip, ts[skip:], X[skip:])

    # -- replies -------------------------------------------------------------------------------------------
    def last_profile(self, stream: str):
        """The latest `stream_profile` the daemon sent for this stream (None before its first)."""
        return self.profiles.get(stream)

    def register_open(self, stream: str, dims: int, first_counter: int, open_bytes: bytes = b"") -> None:
        st = self.streams.setdefault(stream, StreamState(stream, int(dims), int(first_counter)))
        if open_bytes:
            st.open_bytes = open_bytes

    def on_reply(self, payload: bytes) -> None:
        try:
            msg = decode(payload, REPLY)
        except ProtocolError as exc:   # a daemon bug or a version mismatch: surface it, do not crash here
            self.pending_errors.append(DaemonError(exc.code, f"undecodable reply: {exc.message}"))
            return
        if isinstance(msg, Ack):
            self._on_ack(msg)
        elif isinstance(msg, Opened):
            st = self.streams.get(msg.stream)
            if st is not None:
                st.opened = msg
            self._answers[("open", msg.stream)] = msg
        elif isinstance(msg, Closed):
            st = self.streams.get(msg.stream)
            if st is not None:
                st.closed = msg
            self._answers[("close", msg.stream)] = msg
        elif isinstance(msg, StreamProfile):
            self.profiles[msg.stream] = msg
        elif isinstance(msg, ErrorMessage):
            err = DaemonError.from_message(msg)
            if err.ref_type in ("open", "close") and err.stream is not None:
                self._answers[(err.ref_type, err.stream)] = err
            elif err.is_warning:
                self.warnings.append(err)
                del self.warnings[:-100]
            elif err.code == ErrorCode.RESUME_REQUIRED and err.stream in self.streams:
                st = self.streams[err.stream]
                if err.counter is not None and err.counter != st.resumed_at:
                    st.resume_from = err.counter
            else:
                if err.ref_type == "frames" and err.stream in self.streams and err.counter is not None:
                    self._forget_refused(self.streams[err.stream], err.counter)
                self.pending_errors.append(err)

    def _on_ack(self, msg: Ack) -> None:
        """Processed acks release frames unless the daemon checkpoints (opened.durable): then only durable acks
        do, because a frame the daemon processed but had not checkpointed is lost if it crashes."""
        st = self.streams.get(msg.stream)
        if st is None:
            return
        st.processed = max(st.processed, msg.counter)
        if st.opened is not None and st.opened.durable and not msg.durable:
            return
        if msg.counter <= st.acked:
            return
        st.acked = msg.counter
        while st.unacked:
            counter, ts, X = st.unacked[0]
            end = counter + X.shape[0] - 1
            if end <= msg.counter:
                st.unacked.popleft()
                st.unacked_frames -= X.shape[0]
            else:
                if counter <= msg.counter:   # partly covered: keep the rest
                    k = msg.counter - counter + 1
                    st.unacked[0] = (msg.counter + 1, ts[k:], X[k:])
                    st.unacked_frames -= k
                break

    @staticmethod
    def _forget_refused(st: StreamState, counter: int) -> None:
        """A refused batch will never be acknowledged: stop holding it (its counters become a gap)."""
        kept = deque()
        for batch in st.unacked:
            first, _ts, X = batch
            if first <= counter < first + X.shape[0]:
                st.unacked_frames -= X.shape[0]
            else:
                kept.append(batch)
        st.unacked = kept

    def take_answer(self, kind: str, stream: str):
        return self._answers.pop((kind, stream), None)

    def raise_pending(self) -> None:
        if self.pending_errors:
            raise self.pending_errors.popleft()

    def after_open(self, stream: str, opened: Opened) -> None:
        """A resumed stream continues at the daemon's next_counter unless we hold frames it lacks."""
        st = self.streams[stream]
        st.opened = opened
        if opened.resumed and not st.unacked:
            st.next_counter = max(st.next_counter, opened.next_counter)
            st.acked = max(st.acked, opened.next_counter - 1)
            st.processed = max(st.processed, opened.next_counter - 1)

    def check_resume(self, stream: str, opened: Opened) -> None:
        """A resuming open must not land behind what the daemon acknowledged durably: those frames are no longer
        held here, and re-sending from further on would make them a silent gap. (A daemon that refuses a
        rolled-back checkpoint says CANNOT_RESUME itself; this catches a state directory restored as a whole.)"""
        st = self.streams[stream]
        if opened.durable and opened.next_counter <= st.acked:
            raise DaemonError(ErrorCode.CANNOT_RESUME,
                              f"stream {stream} resumed at counter {opened.next_counter}, behind frames acknowledged "
                              f"durably up to {st.acked}: those frames are lost (the daemon's state was rolled back)",
                              "open", stream, st.acked + 1)

    def needs_room(self, stream: str) -> bool:
        return self.streams[stream].unacked_frames > self.max_unacked

    def all_acked(self, stream: str) -> bool:
        """Every frame sent has been handled by the daemon (refused batches are no longer held)."""
        st = self.streams[stream]
        return all(first + X.shape[0] - 1 <= st.processed for first, _ts, X in st.unacked)

    def take_resume(self, stream: str) -> int | None:
        st = self.streams.get(stream)
        if st is None or st.resume_from is None:
            return None
        counter, st.resume_from = st.resume_from, None
        st.resumed_at = counter
        return counter
