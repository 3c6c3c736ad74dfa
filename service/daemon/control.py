"""The control socket: status, list_streams, snapshot and close_stream for operators and late subscribers.

One asyncio task owns the control ROUTER. Requests are answered from the pipeline's streams on the same event
loop, so a reply always shows a consistent state; nothing here runs an engine.

Control must not slow the streams down, whoever asks how often: the task works at most SLICE_SECONDS per turn of
the event loop and then yields (the pipeline runs between two slices); each peer (admission.py) may make
`[limits] control_rate` requests per second, beyond which it is answered OVERLOADED; and the stream summaries of
`list_streams` are built once per LIST_CACHE_SECONDS (at once after an open or a close), so a client that loops
on it costs an encoded reply's send, not a pass over every stream."""
from __future__ import annotations

import asyncio
import logging
import time

import zmq

from actseg.protocol import (CONTROL, Closed, CloseStreamRequest, ErrorCode, ListStreamsRequest, ProtocolError,
                             SnapshotRequest, StatusReply, StatusRequest, StreamsReply, encode)
from actseg.protocol.codec import decode
from actseg.service.daemon.admission import TokenBucket, peer_of
from actseg.service.stream.session import StreamSession

log = logging.getLogger("actseg.daemon")

CONTROL_MAX_BYTES = 64 * 1024
DRAIN_BUDGET = 512            # requests per wake-up before yielding to the other tasks
LIST_MAX = 4096               # streams in one streams_reply
CLOSE_WAIT_S = 120.0          # a close_stream waiting for its stream's calibration worker answers by then
SLICE_SECONDS = 0.002         # control work per event-loop turn
LIST_CACHE_SECONDS = 0.1      # a streams_reply is rebuilt at most this often (and after every open or close)


class ControlServer:
    def __init__(self, pipeline, version: str, started: float):
        self.pipeline = pipeline
        self.version, self.started = version, started
        self._closes: set = set()      # tasks answering closes that wait for a worker (kept: not collected)
        cfg = pipeline.cfg
        self.rate = TokenBucket(cfg.limits.control_rate)
        self._curve = bool(cfg.curve.server_secret_key)
        self._ipc = cfg.control.startswith("ipc://")
        self._list: tuple = (None, 0.0, None)   # (pipeline.membership, built at, encoded streams_reply)

    async def run(self, sock: zmq.asyncio.Socket) -> None:
        raw = zmq.Socket.shadow(sock.underlying)
        while True:
            if not await sock.poll(timeout=1000, flags=zmq.POLLIN):
                continue
            self.drain(raw)
            await asyncio.sleep(0)     # (a ready poll() does not yield): the pipeline's turn between slices

    def drain(self, raw) -> int:
        """Answer queued requests for at most SLICE_SECONDS (or DRAIN_BUDGET requests); returns how many."""
        stop_at = time.perf_counter() + SLICE_SECONDS
        handled = 0
        while handled < DRAIN_BUDGET:
            try:
                frames = raw.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            handled += 1
            if len(frames) >= 2:
                envelope = [f.bytes for f in frames[:-1]]
                if self.rate.take(peer_of(frames[-1], self._curve, self._ipc), time.monotonic()):
                    self.handle(raw, envelope, frames[-1].bytes)
                else:
                    self.pipeline.metrics.refused.labels("control_rate").inc()
                    self.pipeline.replier.error(raw, envelope, ErrorCode.OVERLOADED,
                                                "control requests beyond this peer's rate ([limits] control_rate)")
            if time.perf_counter() > stop_at:
                break
        return handled

    def handle(self, raw, envelope, payload: bytes) -> None:
        pipeline = self.pipeline
        replier, metrics = pipeline.replier, pipeline.metrics
        try:
            msg = decode(payload, CONTROL)
        except ProtocolError as exc:
            metrics.decode_errors.labels(exc.code.name).inc()
            replier.error(raw, envelope, exc.code, exc.message)
            return
        metrics.messages_in.labels(msg.TYPE).inc()
        session = None
        if isinstance(msg, (SnapshotRequest, CloseStreamRequest)):
            session = pipeline.sessions.get(msg.stream)
            if session is None:
                replier.error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open",
                              msg.TYPE, msg.stream)
                return
        if isinstance(msg, StatusRequest):
            reply = StatusReply(self.version, time.monotonic() - self.started, len(pipeline.sessions),
                                pipeline.frames_in, replier.errors_sent, pipeline.durable,
                                pipeline.admission.used, pipeline.admission.budget, len(pipeline.left_on_disk))
        elif isinstance(msg, ListStreamsRequest):
            replier.send_encoded(raw, envelope, self._streams_reply())
            return
        elif isinstance(msg, SnapshotRequest):
            reply = session.snapshot()
        elif isinstance(msg, CloseStreamRequest):
            self.pipeline.ratelog.info(("control", "close"), "close requested over the control socket",
                                       stream=msg.stream)
            if not pipeline.close_when_free(msg.stream, "closed_by_control"):
                # as a rig's close: once its fit or replay is in
                task = asyncio.ensure_future(self._answer_close(raw, list(envelope), session))
                self._closes.add(task)
                task.add_done_callback(self._closes.discard)
                return
            reply = Closed(msg.stream, session.frames, session.next_counter)
        else:  # pragma: no cover - CONTROL has no other types
            replier.error(raw, envelope, ErrorCode.BAD_REQUEST, f"cannot serve {msg.TYPE}")
            return
        replier.reply(raw, envelope, reply)

    def _streams_reply(self) -> bytes:
        membership, built, data = self._list
        now = time.monotonic()
        pipeline = self.pipeline
        if data is None or membership != pipeline.membership or now - built >= LIST_CACHE_SECONDS:
            data = encode(StreamsReply([s.summary() for s in list(pipeline.sessions.values())[:LIST_MAX]]),
                          validate=False)
            self._list = (pipeline.membership, now, data)
        return data

    async def _answer_close(self, raw, envelope: list, session: StreamSession, limit: float = CLOSE_WAIT_S) -> None:
        """A control close that waits for the stream's worker: answer `closed` once the stream is gone."""
        sessions = self.pipeline.sessions
        deadline = time.monotonic() + limit
        while sessions.get(session.stream) is session and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        if sessions.get(session.stream) is session:
            self.pipeline.replier.error(
                raw, envelope, ErrorCode.INTERNAL, f"stream {session.stream} did not close within {limit:g} s "
                "(its calibration is still running); it closes when that is in", "close_stream", session.stream)
            return
        self.pipeline.replier.reply(raw, envelope, Closed(session.stream, session.frames, session.next_counter))
