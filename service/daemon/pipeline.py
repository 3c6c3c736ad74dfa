"""The ingest -> streams -> publish pipeline: one asyncio task that owns the ingest ROUTER and the PUB socket.

It decodes and validates each rig message, admits frames into their stream's StreamSession, runs a batch's
frames on the engine threads ([engine] workers; engine_pool.py, each thread's streams in one compiled call,
service/online/lane.py), publishes the results at the end of each drain and answers the rigs. A separate
publish task would add an event-loop round trip per message (docs/decisions/daemon-threads-and-hot-path.md):
other tasks that publish (heartbeats, idle timeouts, switches) queue their messages here and wake it.

The receive loop polls, then drains with NOBLOCK until EAGAIN or a budget, so that one flood cannot starve the
other tasks: one await per wake-up, not per message. Malformed input is answered with an error, counted,
logged (rate-limited) and never reaches an engine; a stream's refused or failing input touches no other stream.

Bounded work per loop turn (service/stream/work_bounds.py): a drain stops taking messages once their engine
work reaches TURN_WORK, and a message of more than one slice runs its first slice now and *carries* the rest:
each later turn first runs the next slice of the carried streams in turn (up to TURN_WORK of them), then new
messages; a carried stream's later messages wait behind it in its carry, so its order is kept while the other
streams, control and the watchdog go on. The PUB socket's high-water mark
is lowered (publish_hwm(), set once at bind) so that the largest message any stream can publish, times the
mark, stays within [limits] publish_buffer_bytes per subscriber.
"""
from __future__ import annotations

import asyncio
import errno
import logging
import time
from collections import deque
from time import perf_counter_ns

import zmq

from actseg.protocol import (INGEST, Ack, Close, Closed, ErrorCode, Frames, Heartbeat, Open, Opened, ProtocolError,
                             Update, encode)
from actseg.protocol.codec import decode, encode_ack, encode_update, peek_reference
from actseg.service.daemon.admission import Admission, AdmissionError, engine_budget, peer_of
from actseg.service.daemon.calibration_driver import CalibrationDriver
from actseg.service.daemon.calibration_workers import CalibrationWorkers
from actseg.service.daemon.engine_pool import EnginePool, spread
from actseg.service.daemon.logs import RateLimitedLog
from actseg.service.daemon.metrics import Metrics
from actseg.service.daemon.recorder import RecordDir
from actseg.service.daemon.replies import Replier
from actseg.service.stream import work_bounds
from actseg.service.stream.session import FramesOutcome, SessionError, StreamSession
from actseg.service.online.lane import LaneBatch, LaneRegistry
from actseg.service.stream.settings import engine_bytes, resolve_settings, same_settings

log = logging.getLogger("actseg.daemon")

DRAIN_BUDGET = 512            # messages per wake-up before yielding to the other tasks
DRAIN_SECONDS = 0.020         # ... or this much time
BATCH_MAX = 64                # messages read before their frames run (on the engine threads) and are published
TURN_WORK = work_bounds.MAX_SLICE_WORK   # engine work units of new messages per drain before yielding, and
                                         # of carried slices (at least one of each)
CARRY_BYTES = 64 * 2**20      # frames held in carries, all streams together; beyond: OVERLOADED


def publish_hwm(limits) -> int:
    """SNDHWM counts messages: the mark that keeps a subscriber that never reads within publish_buffer_bytes,
    whatever the streams publish (no message is larger than work_bounds.MAX_PUBLICATION). Set once at bind:
    libzmq applies a changed mark to connected pipes too, but changing it under live connections is not safe."""
    hwm = max(1, limits.publish_buffer_bytes // work_bounds.MAX_PUBLICATION)
    return min(hwm, limits.publish_hwm) if limits.publish_hwm else hwm
# plain ints: pyzmq converts an enum flag on every call
_SNDMORE_NOBLOCK = int(zmq.SNDMORE | zmq.NOBLOCK)
_NOBLOCK = int(zmq.NOBLOCK)
_SKIPPED = object()           # a job not run: its stream's engine failed on an earlier message
_MULTIPART = object()         # a received message of more than one part (refused whole)
_IN_BLOCK = object()          # a job's message was admitted into its stream's block (nothing to run)


def _recv_with_part(raw):
    """One message as bytes, and its last part as a zmq.Frame: its properties name the peer (admission.py).
    A ROUTER's message is the peer's identity and at least one part; the parts' own `more` flags, not a
    ZMQ_RCVMORE query per part, tell where it ends."""
    parts = [raw.recv(_NOBLOCK)]
    last = raw.recv(0, copy=False)
    parts.append(last.bytes)
    while last.more:
        last = raw.recv(0, copy=False)
        parts.append(last.bytes)
    return parts, last


def _recv_bytes(raw):
    """A socket-like object of the in-process tests: no properties, no peer."""
    return raw.recv_multipart(zmq.NOBLOCK), None


def _run_lane(batch: LaneBatch) -> None:
    """One lane of a batch (on an engine thread or the loop thread): one compiled call for all its streams,
    which holds the GIL only to enter and leave it (service/online/lane.py)."""
    started = time.perf_counter()
    batch.run()
    batch.seconds = time.perf_counter() - started


def cannot_resume_text(lost) -> str:
    """The CANNOT_RESUME message for a checkpoints.Refusal: what was lost and how the stream starts afresh."""
    where = (f"open it afresh with first_counter >= {lost.next_counter}" if lost.next_counter is not None
             else "open it afresh")
    return (f"stream {lost.stream} cannot be resumed: its checkpoint was refused ({lost.reason}); frames it "
            f"acknowledged as durable are lost: {where}")


class Pipeline:
    """The daemon's open streams and the task that feeds them.

    Standalone (tests): `Pipeline(config)`, then set `ingest_raw` / `pub_raw` to socket-like objects and call
    `drain(raw)`; the daemon passes its shared metrics, engine pool, workers and checkpointer."""

    def __init__(self, config, metrics: Metrics | None = None, ratelog: RateLimitedLog | None = None,
                 replier: Replier | None = None, calibrations: CalibrationWorkers | None = None,
                 checkpointer=None, record_dir: RecordDir | None = None):
        self.cfg = config
        self.metrics = metrics or Metrics()
        self.ratelog = ratelog or RateLimitedLog()
        self.record_dir = record_dir
        self.unresumable: dict = {}              # stream -> checkpoints.Refusal: its acknowledged frames are gone
        self.replier = replier or Replier(self.metrics)
        self.checkpointer = checkpointer
        self.durable = checkpointer is not None
        self.calibration = CalibrationDriver(self, calibrations or CalibrationWorkers(config.calibration.workers),
                                             config, self.metrics)
        self.sessions: dict[str, StreamSession] = {}
        self.admission = Admission(config.limits, engine_budget(config.limits.max_engine_bytes))
        self.metrics.engine_budget.set(self.admission.budget)
        self.left_on_disk: dict[str, int] = {}   # stream -> engine bytes: checkpoints not restored (no room)
        self.membership = 0                      # counts opens and closes (control's list_streams cache)
        self._curve = bool(config.curve.server_secret_key)
        self._ipc = config.ingest.startswith("ipc://")
        self.activity: dict[str, float] = {}     # stream -> when its rig was last heard from (monotonic)
        self.frames_in = 0
        self.pool = EnginePool(1)                # the daemon replaces it with the configured engine threads
        self.lanes = LaneRegistry()              # every stream's engine arrays, for the engine threads' lane calls
        self.ingest_raw = None                   # synchronous views of the sockets (NOBLOCK drains and sends)
        self.pub_raw = None
        self.loop = None
        self.intake_open = True
        self._wake = None                        # asyncio.Event: input, or messages queued to send
        self._outbox: deque = deque()            # (topic, payload, type, t_received or None)
        self._rig_messages: deque = deque()      # (envelope, message): to rigs, from outside a drain
        self._carry: dict[str, deque] = {}       # stream -> (envelope, message, t_received): taken in later turns
        self._carry_bytes = 0                    # frames' bytes in the carries
        self._received: deque = deque()          # [frames, part, t_received, decoded message]: not yet admitted
        self._nested_ns = 0                      # time in _run_pending, taken out of the stage that called it
        self._admits = 0                         # frames messages admitted by StreamSession.admit

    # ------------------------------------------------------------------------------------------ queues
    def start(self, loop, wake: asyncio.Event, ingest_raw, pub_raw) -> None:
        self.loop, self._wake, self.ingest_raw, self.pub_raw = loop, wake, ingest_raw, pub_raw

    def wake_up(self) -> None:
        if self._wake is not None:
            self._wake.set()

    def publish(self, msgs, t_received: float | None) -> None:
        """Queue messages for the PUB socket; they leave at the end of the current drain (or, for messages from
        other tasks, when the pipeline task wakes)."""
        for msg in msgs:
            if type(msg) is Update:
                data = encode_update(msg.stream, msg.incarnation, msg.seq, msg.frame, msg.lag, msg.p, msg.ts, msg.step)
            else:
                data = encode(msg, validate=False)
            self._outbox.append((msg.stream.encode(), data, msg.TYPE, t_received))
        if msgs:
            self.wake_up()

    def publish_encoded(self, topic: bytes, payload: bytes, kind: str) -> None:
        self._outbox.append((topic, payload, kind, None))
        self.wake_up()

    def send_to_rig(self, envelope, *msgs) -> None:
        """Replies decided outside a drain (durable acks, switches, deferred closes) go out from this task."""
        self._rig_messages.extend((envelope, m) for m in msgs)
        self.wake_up()

    def durable_ack(self, session: StreamSession) -> None:
        """A checkpoint made the stream's frames up to durable_counter durable: its rig may forget them."""
        if session.last_peer is not None:
            self.send_to_rig(session.last_peer, Ack(session.stream, session.durable_counter, True))

    def send_rig_messages(self, raw) -> None:
        while self._rig_messages:
            envelope, msg = self._rig_messages.popleft()
            self.replier.reply(raw, list(envelope), msg)

    def flush_outbox(self) -> int:
        """Send the queued publications; returns how many were sent."""
        raw, outbox, latency = self.pub_raw, self._outbox, self.metrics.publish_latency
        published = self.metrics.published_by_type
        sent = 0
        while outbox:
            topic, payload, kind, t_received = outbox.popleft()
            try:
                # two sends, not send_multipart: that one asks libzmq for options per part
                raw.send(topic, _SNDMORE_NOBLOCK)
                raw.send(payload, _NOBLOCK, copy=len(payload) < 65536)
            except zmq.Again:      # PUB drops at the high-water mark instead; kept for safety
                self.metrics.frames_dropped.labels("publish_hwm").inc()
                continue
            published(kind).inc()
            sent += 1
            if t_received is not None:
                latency.observe(time.perf_counter() - t_received)
        return sent

    def live(self, session: StreamSession) -> bool:
        return not session.closed and self.sessions.get(session.stream) is session

    def add(self, session: StreamSession, peer: str | None = None) -> None:
        """A stream joins the daemon, holding its engine memory (admission.py) until end_stream."""
        self.sessions[session.stream] = session
        self.activity[session.stream] = time.monotonic()
        self.admission.charge(session.stream, peer, engine_bytes(session.settings))
        self.membership += 1
        self.metrics.engine_bytes.set(self.admission.used)
        self.metrics.streams_opened.inc()
        self.metrics.streams_active.set(len(self.sessions))

    # ------------------------------------------------------------------------------------------ the task
    async def run(self) -> None:
        """Wake on the socket's ZMQ_FD (a persistent reader: zmq.asyncio's poll() would register and remove a
        reader and a timer per wake-up, the main cost at one message per wake), then drain until EAGAIN.

        ZMQ_FD is edge-triggered and our own sends (acks, errors) can consume its edge, so after every drain
        ZMQ_EVENTS is checked: if input is still pending the loop drains again without waiting."""
        raw = self.ingest_raw
        loop = asyncio.get_running_loop()
        wake = self._wake
        fd = raw.getsockopt(zmq.FD)
        pollin = [(raw, zmq.POLLIN)]
        loop.add_reader(fd, wake.set)
        try:
            while self.intake_open:
                if self._rig_messages:
                    self.send_rig_messages(raw)
                if self._outbox:
                    self.flush_outbox()
                if not self.backlog and not zmq.zmq_poll(pollin, 0):
                    await wake.wait()
                    wake.clear()
                    continue
                self.drain(raw)
                self.flush_outbox()
                if self.backlog or zmq.zmq_poll(pollin, 0):
                    await asyncio.sleep(0)  # more to do: give the other tasks a turn between drains
        finally:
            loop.remove_reader(fd)

    def drain(self, raw: zmq.Socket, deadline: float | None = None) -> int:
        """Receive and handle every queued ingest message (up to the budget); returns how many.

        Carried messages come first (one slice of each carried stream), then new messages in batches of up to
        BATCH_MAX, each batch in stages (timed per batch, metrics.StageClock): receive, decode, admit (in
        arrival order; a frames message that only fills its stream's block in progress is admitted there and
        then, StreamSession.admit_into_block), then the engine threads run the batch's analysis frames together
        (engine_pool.py), the events follow, the updates are encoded and published before the next batch is
        read. The drain ends once its engine work reaches TURN_WORK: messages received but not yet admitted
        wait in `_received` and go first in the next drain."""
        acks: dict = {}
        handled = 0
        stages = self.metrics.stages
        stop_at = time.perf_counter() + DRAIN_SECONDS
        if self._carry:                # the carried slices have their own budget: new messages always get a turn
            handled += self._run_carry(raw, acks, [0])
        work = [0]                     # engine work units of new messages this turn (_dispatch adds to it)
        received = self._received
        while handled < DRAIN_BUDGET and work[0] < TURN_WORK:
            room = min(BATCH_MAX, DRAIN_BUDGET - handled) - len(received)
            if room > 0:
                self._receive(raw, room)
            if not received:
                break
            n = self._admit_batch(raw, acks, work)
            handled += n
            self.metrics.ingest_batch.observe(n)
            t0 = perf_counter_ns()
            sent = self.flush_outbox()
            stages.add("publish", perf_counter_ns() - t0, sent)
            if time.perf_counter() > stop_at or (deadline is not None and time.monotonic() > deadline):
                break
        self._ack(raw, acks)
        return handled

    @property
    def backlog(self) -> bool:
        """Input taken from the socket (or carried) that a later drain still has to handle."""
        return bool(self._received or self._carry)

    def _receive(self, raw, room: int) -> None:
        """Stage recv: up to `room` messages from the socket into `_received`; then stage decode for them."""
        t0 = perf_counter_ns()
        t_received = time.perf_counter()
        recv = _recv_with_part if isinstance(raw, zmq.Socket) else _recv_bytes
        batch = []
        try:
            for _ in range(room):
                frames, part = recv(raw)
                batch.append([frames, part, t_received, None])
        except zmq.Again:
            pass
        t1 = perf_counter_ns()
        if not batch:
            return
        m = self.metrics
        nbytes = 0
        counted: dict = {}
        for entry in batch:
            frames = entry[0]
            if len(frames) != 2:
                entry[3] = _MULTIPART
                continue
            payload = frames[1]
            nbytes += len(payload)
            try:
                msg = decode(payload, INGEST)
            except ProtocolError as exc:
                # a copy never raised: the exception's traceback and context would hold this frame (the batch)
                entry[3] = ProtocolError(exc.code, exc.message)
                continue
            entry[3] = msg
            kind = msg.TYPE
            counted[kind] = counted.get(kind, 0) + 1
        m.bytes_in.inc(nbytes)
        for kind, count in counted.items():
            m.messages_in_by_type(kind).inc(count)
        self._received.extend(batch)
        stages = m.stages
        stages.add("recv", t1 - t0, len(batch))
        stages.add("decode", perf_counter_ns() - t1, len(batch))

    def _admit_batch(self, raw, acks: dict, work: list) -> int:
        """Stage admit: the received messages in arrival order until TURN_WORK; then the batch's frames run
        (_run_pending: engine, events, encode). Returns how many messages were handled."""
        t0 = perf_counter_ns()
        nested0, admits0 = self._nested_ns, self._admits
        received, sessions, carry = self._received, self.sessions, self._carry
        pending: list = []
        quick: set = set()             # streams with messages admitted into their block in this batch
        busy: set = set()              # streams with messages in `pending`: their later ones are finished after
        count = admitted = accepted = 0
        while received and work[0] < TURN_WORK:
            frames, part, t_received, msg = received.popleft()
            count += 1
            if type(msg) is Frames:
                stream = msg.stream
                session = sessions.get(stream)
                if session is not None and stream not in carry and session.admit_into_block(msg):
                    admitted += 1
                    if stream in busy:     # finished in order after them (refused if the stream fails first)
                        pending.append([frames[:1], msg, t_received, session, _IN_BLOCK])
                        continue
                    accepted += msg.x.shape[0]
                    quick.add(stream)
                    acks[(frames[0], stream)] = session
                    continue
                busy.add(stream)
            self._intake(raw, frames, msg, t_received, acks, pending, work, part)
        if accepted:
            self.frames_in += accepted
            self.metrics.frames_in.inc(accepted)
        if quick:
            now = time.monotonic()
            activity = self.activity
            for stream in quick:
                activity[stream] = now
        admitted += self._admits - admits0
        self.metrics.stages.add("admit", perf_counter_ns() - t0 - (self._nested_ns - nested0), admitted)
        self._run_pending(raw, pending, acks)
        return count

    def _ack(self, raw, acks: dict) -> None:
        """Stage ack: one ack per (rig, stream) of the drain at most, throttled per stream (ack_interval); a
        rig that needs one now (flush, close) asks with a heartbeat. Then the streams' checkpoints when due."""
        if not acks:
            return
        t0 = perf_counter_ns()
        now = time.monotonic()
        interval = self.cfg.limits.ack_interval
        send = self.replier.send_encoded
        sent = 0
        for (identity, stream), session in acks.items():
            if session.closed:          # closed later in this same drain: its `closed` reply said it all
                continue
            envelope = (identity,)
            session.last_peer = envelope
            if session.next_counter > session.first_counter and now - session.last_ack >= interval:
                session.last_ack = now
                send(raw, envelope, encode_ack(stream, session.next_counter - 1, False))
                sent += 1
            if self.checkpointer is not None:
                self.checkpointer.maybe_checkpoint(session, now)
        self.metrics.stages.add("ack", perf_counter_ns() - t0, sent)

    # ------------------------------------------------------------------------------------------ one message
    def _multipart(self, raw, frames) -> None:
        """A rig message is one ZeroMQ frame (SPEC): a multipart message is refused whole, never half-used."""
        if len(frames) < 2:
            return    # a ROUTER always prepends the peer identity: nothing to answer
        self.metrics.decode_errors.labels(ErrorCode.MALFORMED.name).inc()
        self.ratelog.warning(("multipart",), "refused a multipart message", code=ErrorCode.MALFORMED.name,
                             parts=len(frames) - 1)
        self.replier.error(raw, frames[:1], ErrorCode.MALFORMED,
                           f"a message is one ZeroMQ frame, got {len(frames) - 1}")

    def _intake(self, raw, frames: list, msg, t_received: float, acks: dict, pending: list, work: list,
                part=None) -> None:
        """One decoded message (or its decoding's refusal). Frames for an open stream join `pending`; anything
        else is handled at once, after the pending frames (so that every peer sees its replies in the order of
        its messages). A message naming a stream with a carry joins that carry."""
        envelope = frames[:1]
        if msg is _MULTIPART:
            self._run_pending(raw, pending, acks)
            self._multipart(raw, frames)
            return
        if isinstance(msg, ProtocolError):
            exc, payload = msg, frames[1]
            self._run_pending(raw, pending, acks)
            self.metrics.decode_errors.labels(exc.code.name).inc()
            ref_type, stream, counter = peek_reference(payload)
            self.ratelog.warning(("decode", exc.code), "refused an undecodable message",
                                 code=exc.code.name, error=exc.message, bytes=len(payload), stream=stream)
            if ref_type == "frames":
                self.metrics.frames_dropped.labels("invalid").inc()
            self.replier.error(raw, envelope, exc.code, exc.message, ref_type, stream, counter)
            return
        peer = peer_of(part, self._curve, self._ipc) if part is not None and isinstance(msg, Open) else None
        stream = getattr(msg, "stream", None)
        if stream is not None and stream in self._carry:     # behind the stream's carried slices, in order
            self._join_carry(raw, envelope, msg, t_received, acks, pending, peer)
            return
        self._dispatch(raw, envelope, msg, t_received, acks, pending, work, peer)

    def _dispatch(self, raw, envelope, msg, t_received: float, acks: dict, pending: list, work: list,
                  peer: str | None = None) -> None:
        if isinstance(msg, Frames):
            session = self.sessions.get(msg.stream)
            if session is not None:
                try:
                    out = session.admit(msg)
                    self._admits += 1
                except SessionError as exc:
                    out = exc
                pending.append([envelope, msg, t_received, session, out])
                if type(out) is FramesOutcome:
                    if out.work is not None:
                        work[0] += out.work.X.shape[0] * session.frame_work
                    if out.rest is not None:      # the next slice goes first in the stream's carry
                        self._carry_bytes += out.rest.x.nbytes
                        self._carry.setdefault(msg.stream, deque()).appendleft((envelope, out.rest, t_received,
                                                                                None))
                return
            self._run_pending(raw, pending, acks)
            self._frames_for_unknown_stream(raw, envelope, msg)
            return
        self._run_pending(raw, pending, acks)
        if isinstance(msg, Open):
            self._on_open(raw, envelope, msg, peer)
        elif isinstance(msg, Close):
            self._on_close(raw, envelope, msg)
        elif isinstance(msg, Heartbeat):
            self._on_heartbeat(raw, envelope, msg)

    def _join_carry(self, raw, envelope, msg, t_received: float, acks: dict, pending: list,
                    peer: str | None) -> None:
        """Queue a message behind its stream's carry; frames beyond CARRY_BYTES (all carries) are refused."""
        if isinstance(msg, Frames):
            size = msg.x.nbytes
            if self._carry_bytes + size > CARRY_BYTES:
                self._run_pending(raw, pending, acks)
                self.metrics.frames_dropped.labels("overloaded").inc(msg.x.shape[0])
                self.ratelog.warning(("frames", msg.stream, ErrorCode.OVERLOADED), "refused frames: carries full",
                                     stream=msg.stream, counter=msg.counter, code=ErrorCode.OVERLOADED.name)
                self.replier.error(raw, envelope, ErrorCode.OVERLOADED,
                                   f"stream {msg.stream} is behind by more frames than the daemon holds; re-send "
                                   f"from counter {msg.counter} later", "frames", msg.stream, msg.counter)
                return
            self._carry_bytes += size
        self._carry[msg.stream].append((envelope, msg, t_received, peer))

    def _run_carry(self, raw, acks: dict, work: list) -> int:
        """The next carried message (or slice) of every carried stream, the streams in turn, until TURN_WORK;
        returns how many."""
        t0 = perf_counter_ns()
        nested0, admits0 = self._nested_ns, self._admits
        pending: list = []
        count = 0
        for stream in list(self._carry):
            queue = self._carry.pop(stream)
            envelope, msg, t_received, peer = queue.popleft()
            if queue:
                self._carry[stream] = queue          # at the end: the next turn starts with another stream
            if isinstance(msg, Frames):
                self._carry_bytes -= msg.x.nbytes
            count += 1
            self._dispatch(raw, envelope, msg, t_received, acks, pending, work, peer)
            if work[0] >= TURN_WORK:
                break
        stages = self.metrics.stages
        stages.add("admit", perf_counter_ns() - t0 - (self._nested_ns - nested0), self._admits - admits0)
        self._run_pending(raw, pending, acks)
        t1 = perf_counter_ns()
        sent = self.flush_outbox()
        stages.add("publish", perf_counter_ns() - t1, sent)
        return count

    def _on_open(self, raw, envelope, msg: Open, peer: str | None = None) -> None:
        reply = self.replier.reply
        recorder = None
        try:
            settings = resolve_settings(msg.settings(), self.cfg.model, self.cfg.limits)
            too_costly = work_bounds.settings_fit(settings)
            if too_costly is not None:
                raise SessionError(ErrorCode.LIMIT_EXCEEDED, too_costly)
            existing = self.sessions.get(msg.stream)
            if existing is None and msg.stream in self.left_on_disk:
                existing = self._restore_left(msg.stream, peer)
            if existing is not None:
                if not same_settings(existing.settings, settings):
                    raise SessionError(ErrorCode.STREAM_EXISTS,
                                       f"stream {msg.stream} is open with different settings")
                self.admission.claim(msg.stream, peer)
                self.activity[msg.stream] = time.monotonic()
                existing.awaiting_resume = False     # the rig knows where the stream stands now
                reply(raw, envelope, Opened(msg.stream, existing.incarnation, True, existing.next_counter,
                                            max(existing.seq, 0), self.durable))
                if existing.durable_counter >= existing.first_counter:
                    reply(raw, envelope, Ack(msg.stream, existing.durable_counter, True))
                return
            if len(self.sessions) >= self.cfg.limits.max_streams:
                raise SessionError(ErrorCode.TOO_MANY_STREAMS,
                                   f"this daemon serves at most {self.cfg.limits.max_streams} streams")
            self.admission.check(peer, engine_bytes(settings), msg.stream)
            lost = self.unresumable.get(msg.stream)
            if lost is not None and (lost.next_counter is None or settings.first_counter < lost.next_counter):
                raise SessionError(ErrorCode.CANNOT_RESUME, cannot_resume_text(lost), lost.next_counter)
            recorder = (self.record_dir.recorder(msg.stream, settings.to_json()) if self.record_dir is not None
                        else None)
            try:
                session = StreamSession(msg.stream, settings, self.cfg.limits, self.cfg.events.threshold,
                                        self.cfg.events.keep_recent, recorder, policy=self.cfg.events.policy)
            except (ValueError, TypeError) as exc:
                raise SessionError(ErrorCode.BAD_SETTINGS, f"the engine refused the settings: {exc}") from None
        except (SessionError, AdmissionError, OSError) as exc:
            if recorder is not None:
                try:
                    recorder.finish()
                except OSError:
                    pass
            self._refuse_open(raw, envelope, msg.stream, exc, peer)
            return
        self.add(session, peer)
        if self.unresumable.pop(msg.stream, None) is not None and self.checkpointer is not None:
            self.checkpointer.store.forget(msg.stream)      # started afresh past its loss
        if session.schedule is not None:
            self.calibration.workers.ensure_started()   # worker processes start with the first such stream
        opened = session.open_messages()
        self.publish(opened, None)
        reply(raw, envelope, Opened(msg.stream, session.incarnation, False, session.next_counter, session.seq,
                                    self.durable))
        reply(raw, envelope, opened[-1])
        self.ratelog.info(("stream", "opened"), "stream opened", stream=msg.stream, dims=settings.dims,
                          lag=settings.lag, recording=recorder.base if recorder else None,
                          peer=peer)

    def _refuse_open(self, raw, envelope, stream: str, exc: Exception, peer: str | None) -> None:
        """Answer a refused open: a SessionError, an AdmissionError (counted by reason) or an OSError (out of
        file descriptors, a record directory that takes no file: OVERLOADED, the daemon goes on)."""
        if isinstance(exc, OSError):
            code, message = ErrorCode.OVERLOADED, f"the daemon cannot open the stream now: {exc.strerror or exc}"
            self.metrics.refused.labels("descriptors" if exc.errno in (errno.EMFILE, errno.ENFILE)
                                        else "os_error").inc()
        else:
            code, message = exc.code, exc.message
            if isinstance(exc, AdmissionError):
                self.metrics.refused.labels(exc.reason).inc()
        self.ratelog.warning(("open", code), "refused an open", stream=stream, code=code.name, error=message,
                             peer=peer)
        self.replier.error(raw, envelope, code, message, "open", stream, getattr(exc, "counter", None))

    def _restore_left(self, stream: str, peer: str | None) -> StreamSession | None:
        """An open of a stream whose checkpoint was left on disk for want of memory: restore it now if there is
        room (AdmissionError if not); None if the checkpoint is gone or unreadable (the open starts afresh)."""
        if len(self.sessions) >= self.cfg.limits.max_streams:
            raise SessionError(ErrorCode.TOO_MANY_STREAMS,
                               f"this daemon serves at most {self.cfg.limits.max_streams} streams")
        self.admission.check(peer, self.left_on_disk[stream], stream)
        session = self.checkpointer.restore_one(stream) if self.checkpointer is not None else None
        self.left_on_disk.pop(stream, None)
        self.metrics.left_on_disk.set(len(self.left_on_disk))
        if session is None:
            for refusal in self.checkpointer.store.refused if self.checkpointer is not None else ():
                if refusal.stream == stream:           # answered CANNOT_RESUME, as at start-up
                    self.unresumable[stream] = refusal
            return None
        self.add(session, peer)
        self.calibration.advance(session)
        return session

    def _unresumable(self, raw, envelope, ref_type: str, stream: str) -> bool:
        """Answer CANNOT_RESUME for a stream whose checkpoint was refused (True), instead of UNKNOWN_STREAM."""
        lost = self.unresumable.get(stream)
        if lost is None:
            return False
        self.ratelog.warning(("cannot_resume", ref_type), "refused a message of a stream that cannot be resumed",
                             stream=stream, code=ErrorCode.CANNOT_RESUME.name, reason=lost.reason)
        self.replier.error(raw, envelope, ErrorCode.CANNOT_RESUME, cannot_resume_text(lost), ref_type, stream,
                           lost.next_counter)
        return True

    def _frames_for_unknown_stream(self, raw, envelope, msg: Frames) -> None:
        self.metrics.frames_dropped.labels("unknown_stream").inc(msg.x.shape[0])
        if self._unresumable(raw, envelope, "frames", msg.stream):
            return
        self.ratelog.warning(("frames", "unknown_stream"), "frames for a stream that is not open",
                             stream=msg.stream, counter=msg.counter, code=ErrorCode.UNKNOWN_STREAM.name)
        self.replier.error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open", "frames",
                           msg.stream, msg.counter)

    def _run_pending(self, raw, pending: list, acks: dict) -> None:
        """Run the queued frames through their streams' engines (spread over the engine threads when more than
        one stream has work), then finish each message in arrival order. Stages engine (the lanes), events
        (each message's update and boundary events, StreamSession.finish) and encode (the rest of each
        message's outcome: its counters, replies and publications, encoded into the outbox)."""
        if not pending:
            return
        t0 = perf_counter_ns()
        jobs = list(pending)
        pending.clear()
        groups: dict = {}
        for job in jobs:
            out = job[4]
            if type(out) is FramesOutcome and out.work is not None:    # (not a refusal, not all duplicates)
                groups.setdefault(id(job[3]), []).append(job)
        lanes = []
        for lane_jobs in spread(list(groups.values()), self.pool.workers) if groups else []:
            batch = LaneBatch(self.lanes)
            for job in lane_jobs:
                batch.add(job[3].seg, job[4].work.X)
            batch.prepare()
            batch.owners = lane_jobs
            lanes.append(batch)
        # one stream (or one engine thread) is one lane, which run_lanes runs inline: no hand-off
        self.pool.run_lanes(_run_lane, lanes)
        ran = 0
        for batch in lanes:
            self.metrics.engine_seconds.inc(batch.seconds)
            batch.finish()
            ran += len(batch.owners)
        t1 = perf_counter_ns()
        for batch in lanes:
            failed: set = set()
            for job, result in zip(batch.owners, batch.results):
                session, out = job[3], job[4]
                if id(session) in failed:
                    job[4] = _SKIPPED        # after its stream's failure: refused as for a stream not open
                elif isinstance(result, Exception):
                    job[4] = session.engine_failed(result, out.work.counter)
                    failed.add(id(session))
                else:
                    session.finish(out, result)
        t2 = perf_counter_ns()
        queued = len(self._outbox)
        for job in jobs:
            self._finish_frames(raw, job, acks)
            session = job[3]
            if session.schedule is not None:
                self.calibration.after_frames(session)
        t3 = perf_counter_ns()
        stages = self.metrics.stages
        stages.add("engine", t1 - t0, ran)
        stages.add("events", t2 - t1, ran)
        stages.add("encode", t3 - t2, len(self._outbox) - queued)
        self._nested_ns += t3 - t0

    def _finish_frames(self, raw, job: list, acks: dict) -> None:
        envelope, msg, t_received, session, out = job
        n = msg.x.shape[0]
        if out is _SKIPPED or self.sessions.get(msg.stream) is not session:
            self._frames_for_unknown_stream(raw, envelope, msg)   # its stream failed earlier in this batch
            return
        self.activity[msg.stream] = time.monotonic()
        if out is _IN_BLOCK:
            self.frames_in += n
            self.metrics.frames_in.inc(n)
            acks[(envelope[0], msg.stream)] = session
            return
        if isinstance(out, SessionError):
            exc = out
            self.metrics.frames_dropped.labels(exc.code.name.lower()).inc(n)
            self.ratelog.warning(("frames", exc.code), "refused frames", stream=msg.stream,
                                 code=exc.code.name, error=exc.message, counter=msg.counter)
            self.replier.error(raw, envelope, exc.code, exc.message, "frames", msg.stream, exc.counter)
            if exc.fatal:
                self.ratelog.error(("stream", "failed"), "stream failed and is closed", stream=msg.stream,
                                   error=exc.message)
                self.end_stream(msg.stream, "error")
            return
        m = self.metrics
        if out.accepted:
            self.frames_in += out.accepted
            m.frames_in.inc(out.accepted)
        if out.missing:
            m.sequence_gaps.inc()
            m.missing_frames.inc(out.missing)
        if out.nan_frames:
            m.missing_frames.inc(out.nan_frames)
            if out.partial_frames:
                m.partial_frames.inc(out.partial_frames)
        if out.duplicates:
            m.frames_dropped.labels("duplicate").inc(out.duplicates)
        if out.late:
            m.frames_dropped.labels("late").inc(out.late)
        if out.warning is not None:
            w = out.warning
            self.ratelog.warning(("frames", w.code), "dropped frames already seen", stream=msg.stream,
                                 code=w.code.name, error=w.message, counter=w.counter)
            self.replier.error(raw, envelope, w.code, w.message, "frames", msg.stream, w.counter)
        self.publish(out.published, t_received)
        acks[(envelope[0], msg.stream)] = session

    def _on_close(self, raw, envelope, msg: Close) -> None:
        session = self.sessions.get(msg.stream)
        if session is None and self._unresumable(raw, envelope, "close", msg.stream):
            return
        if session is None:
            self.ratelog.warning(("close", "unknown_stream"), "close of a stream that is not open", stream=msg.stream,
                                 code=ErrorCode.UNKNOWN_STREAM.name)
            self.replier.error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open",
                               "close", msg.stream)
            return
        if session.close_waits_for_worker():     # closes (and answers) once its fit or replay is in
            if session.pending_close is None:
                session.pending_close = ("close", tuple(envelope))
            return
        self.end_stream(msg.stream, "close")
        self.replier.reply(raw, envelope, Closed(msg.stream, session.frames, session.next_counter))

    def _on_heartbeat(self, raw, envelope, msg: Heartbeat) -> None:
        if msg.stream is None:
            return
        session = self.sessions.get(msg.stream)
        if session is None and self._unresumable(raw, envelope, "heartbeat", msg.stream):
            return
        if session is None:
            self.ratelog.warning(("heartbeat", "unknown_stream"), "heartbeat for a stream that is not open",
                                 stream=msg.stream, code=ErrorCode.UNKNOWN_STREAM.name)
            self.replier.error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open",
                               "heartbeat", msg.stream)
            return
        self.activity[msg.stream] = time.monotonic()
        if session.next_counter > session.first_counter:
            self.replier.reply(raw, envelope, Ack(msg.stream, session.next_counter - 1, False))
        if session.durable_counter >= session.first_counter:
            self.replier.reply(raw, envelope, Ack(msg.stream, session.durable_counter, True))

    # ------------------------------------------------------------------------------------------ closing
    def close_when_free(self, stream: str, reason: str, envelope=None) -> bool:
        """Close `stream` now, or (its fit or replay still running) once that is in; True if closed now."""
        session = self.sessions.get(stream)
        if session is None:
            return False
        if session.close_waits_for_worker():
            if session.pending_close is None:
                session.pending_close = (reason, envelope)
            return False
        self.end_stream(stream, reason)
        return True

    def end_stream(self, stream: str, reason: str) -> None:
        session = self.sessions.pop(stream, None)
        self.activity.pop(stream, None)
        if session is None:
            return
        self.lanes.release(session.seg)
        self.admission.release(stream)
        self.membership += 1
        self.metrics.engine_bytes.set(self.admission.used)
        try:
            msgs = session.close(reason)
            if session.retired is not None:
                self.lanes.release(session.retired)
            self.publish(msgs, None)
        except Exception:   # a failing recorder must not take the daemon down
            log.exception("closing the stream failed", extra={"stream": stream})
        if self.checkpointer is not None:
            self.checkpointer.remove(stream)
        self.metrics.streams_closed.labels(reason).inc()
        self.metrics.streams_active.set(len(self.sessions))
        self.ratelog.info(("stream", "closed"), "stream closed", stream=stream, reason=reason, frames=session.frames)
