"""The daemon: ZeroMQ sockets, each owned by exactly one asyncio task, around one StreamSession per stream.

    ingest  ROUTER  rigs: open / frames / close / heartbeat  ->  opened / error / ack / closed
    publish PUB     subscribers: [topic = stream id, message]; daemon_heartbeat on topic "$daemon"
    control ROUTER  status / list_streams / snapshot

Receive loops poll, then drain with NOBLOCK until EAGAIN (or a budget, so one flood cannot starve the other
tasks): one await per wake-up, not per message. The pipeline task owns the ingest ROUTER and the PUB socket: it
decodes, validates, runs the engine and publishes the results at the end of each drain (a separate publish task
would add an event-loop round trip per message; docs/decisions/daemon-threads-and-hot-path.md). Other tasks that publish (idle timeouts, daemon heartbeats) queue their messages and
wake it; the control task owns the control ROUTER, the monitor task the sockets' monitors (monitor.py).
The pipeline reads messages in batches; a batch's frames run on the engine threads ([engine] workers, one per
CPU by default; engine_pool.py), each stream on one thread and each thread's streams in one compiled call
(service/online/lane.py), while the sockets stay with the pipeline task.
Malformed input is answered with an error, counted, logged (rate-limited) and never reaches an engine; a
stream's refused or failing input touches no other stream. With [curve] all three sockets are Curve servers
behind an allow-list of client keys (auth.py).
"""
from __future__ import annotations

import asyncio
import gc
import logging
import os
import signal
import time
from collections import deque

import zmq
import zmq.asyncio

from actseg.protocol import (CONTROL, DAEMON_TOPIC, INGEST, Ack, Close, Closed, CloseStreamRequest, DaemonHeartbeat,
                             ErrorCode, ErrorMessage, Frames, Heartbeat, ListStreamsRequest, Open, Opened, ProtocolError,
                             SnapshotRequest, StatusReply, StatusRequest, StreamsReply, Update, encode)
from actseg.protocol.codec import decode, encode_update, peek_reference
from actseg.service.daemon.addresses import StartupError, bind_error, check_addresses
from actseg.service.daemon.auth import curve_server_from_config
from actseg.service.daemon.checkpoints import CheckpointStore
from actseg.service.daemon.config import DaemonConfig
from actseg.service.daemon.engine_pool import EnginePool, resolve_workers, spread
from actseg.service.daemon.metrics import Metrics
from actseg.service.daemon.monitor import SocketMonitors
from actseg.service.daemon.recorder import SessionRecorder, finish_leftovers
from actseg.service.daemon.sdnotify import SystemdNotifier
from actseg.service.daemon.session import (FramesOutcome, SessionError, StreamSession, resolve_settings,
                                           same_settings)
from actseg.service.daemon.calibration_workers import CalibrationWorkers
from actseg.service.online.lane import LaneBatch, LaneRegistry

log = logging.getLogger("actseg.daemon")
# "ready" (with the bound endpoints) and "stopped" are logged whatever the configured level: supervisors and
# tests read the endpoints from that line.
lifecycle = logging.getLogger("actseg.daemon.lifecycle")
lifecycle.setLevel(logging.INFO)

VERSION = "actseg 0.1.0 protocol 1"
DRAIN_BUDGET = 512            # messages per wake-up before yielding to the other tasks
DRAIN_SECONDS = 0.020         # ... or this much time
LINGER_MS = 1000              # pending replies/publications get this long to leave at close
CONTROL_MAX_BYTES = 64 * 1024
BATCH_MAX = 64                # messages read before their frames run (on the engine threads) and are published
_SNDMORE_NOBLOCK = zmq.SNDMORE | zmq.NOBLOCK
_SKIPPED = object()           # a job not run: its stream's engine failed on an earlier message


def _run_lane(batch: LaneBatch) -> None:
    """One lane of a batch (on an engine thread or the loop thread): one compiled call for all its streams,
    which holds the GIL only to enter and leave it (service/online/lane.py)."""
    started = time.perf_counter()
    batch.run()
    batch.seconds = time.perf_counter() - started


class RateLimitedLog:
    """At most `burst` log lines per key per `window` seconds; the rest are counted and reported once.

    Keys hold peer-chosen names (stream ids), so the table is bounded: beyond `max_keys` the oldest windows
    are reported and forgotten (a flood of fresh names cannot grow the daemon's memory)."""

    def __init__(self, burst: int = 10, window: float = 10.0, max_keys: int = 1024):
        self.burst, self.window, self.max_keys = burst, window, max_keys
        self._state: dict = {}

    def _evict(self) -> None:
        for old in list(self._state)[:max(1, len(self._state) // 4)]:   # dicts keep insertion order
            _start, _count, suppressed = self._state.pop(old)
            if suppressed:
                log.warning("similar messages suppressed", extra={"key": str(old)[:200], "suppressed": suppressed})

    def warning(self, key, msg: str, **extra) -> None:
        now = time.monotonic()
        if key not in self._state and len(self._state) >= self.max_keys:
            self._evict()
        start, count, suppressed = self._state.get(key, (now, 0, 0))
        if now - start > self.window:
            if suppressed:
                log.warning("similar messages suppressed", extra={"key": str(key), "suppressed": suppressed})
            start, count, suppressed = now, 0, 0
        if count < self.burst:
            log.warning(msg, extra=extra)
            count += 1
        else:
            suppressed += 1
        self._state[key] = (start, count, suppressed)


class Daemon:
    def __init__(self, config: DaemonConfig, environ=None):
        self.cfg = config
        self.metrics = Metrics()
        self.notifier = SystemdNotifier(environ)
        self.sessions: dict[str, StreamSession] = {}
        self.activity: dict[str, float] = {}
        self.started = time.monotonic()
        self.frames_in = 0
        self.errors_sent = 0
        self.endpoints: dict[str, str] = {}
        self.metrics_port: int | None = None
        self._outbox: deque = deque()          # (topic, payload, type, t_received or None)
        self._stop_requested = None            # asyncio.Event, created in the loop
        self._ingest_wake = None               # wakes the pipeline task (input, or messages queued to publish)
        self._intake_open = True
        self._ratelog = RateLimitedLog()
        self.ctx = None
        self.store = CheckpointStore(config.state_dir) if config.state_dir else None
        self.durable = self.store is not None
        self._durable_acks: deque = deque()    # (envelope, stream, counter): checkpoints done, acks to send
        self._loop = None
        self.curve = None                      # auth.CurveServer when [curve] is configured
        self.monitors = SocketMonitors(self.metrics, self._ratelog.warning)
        self.pool = EnginePool(1)              # serve() starts the configured engine threads
        self.lanes = LaneRegistry()            # every stream's engine arrays, for the engine threads' lane calls
        self.calibrations = CalibrationWorkers(config.calibration.workers)   # self-calibrating streams' fits
        self._rig_messages: deque = deque()    # (envelope, message): sent to rigs by the pipeline task
        self._control_closes: set = set()      # tasks answering control closes that wait for a worker

    # ------------------------------------------------------------------------------------------ lifecycle
    def _socket(self, kind: int, endpoint: str, name: str, **options) -> zmq.asyncio.Socket:
        sock = self.ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, LINGER_MS)
        for opt, value in options.items():
            sock.setsockopt(getattr(zmq, opt), value)
        if self.curve is not None:
            self.curve.apply_server(sock)
        self.monitors.watch(name, sock)      # before bind: no connection goes unseen
        try:
            sock.bind(endpoint)
        except zmq.ZMQError as exc:          # taken since check_addresses(), or not probed (ipc://)
            sock.close(linger=0)
            raise bind_error(name, endpoint, exc) from None
        self.endpoints[name] = sock.getsockopt_string(zmq.LAST_ENDPOINT)
        return sock

    def _bind(self) -> None:
        lim = self.cfg.limits
        self.ctx = zmq.asyncio.Context()
        # Curve: the ZAP handler runs before the first socket binds (without one libzmq would admit any key)
        self.curve = curve_server_from_config(self.ctx, self.cfg.curve)
        if self.curve is not None:
            self.curve.start()
        self.ingest = self._socket(zmq.ROUTER, self.cfg.ingest, "ingest", MAXMSGSIZE=lim.max_message_bytes,
                                   RCVHWM=lim.ingest_hwm, SNDHWM=lim.ingest_hwm)
        self.pub = self._socket(zmq.PUB, self.cfg.publish, "publish", SNDHWM=lim.publish_hwm)
        self.control = self._socket(zmq.ROUTER, self.cfg.control, "control", MAXMSGSIZE=CONTROL_MAX_BYTES)
        # Synchronous views of the same sockets for NOBLOCK drains and sends (no future per message).
        self._ingest_raw = zmq.Socket.shadow(self.ingest.underlying)
        self._pub_raw = zmq.Socket.shadow(self.pub.underlying)

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) the engine kernels before READY, not on the first rig's open."""
        from actseg.service.daemon.session import build_segmenter
        import numpy as np
        seg = build_segmenter({"dims": 2, "dt": 0.01, "channels": [], "order": 3, "noise_sd": 0.05,
                               "coef_var": 160.0, "nu": None, "hazard": 0.01, "lag": 2,
                               "max_hypotheses": 4, "all_lags": False, "first_counter": 0})
        from actseg.service.daemon.events import make_policy
        Q = seg.run(np.zeros((3, 2)))
        # the engine threads' lane call and the typed List it reads (numba compiles the List's methods for
        # its item type in every process: about a second, which the first batch would otherwise stall on)
        batch = LaneBatch(self.lanes)
        batch.add(seg, np.zeros((3, 2)))
        batch.prepare()
        batch.run()
        batch.finish()
        self.lanes.release(seg)
        for kind in ("detector", "threshold"):
            policy = make_policy(2, 0.5, 0.01, kind)
            policy.feed(0, Q)
            policy.flush(Q.shape[0] - 1, Q[-1])    # the first stream to close would compile it otherwise

    async def serve(self) -> int:
        check_addresses(self.cfg)            # a port in use fails here, before the seconds of warm-up below
        loop = asyncio.get_running_loop()
        self._stop_requested = asyncio.Event()
        self._ingest_wake = asyncio.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self.request_stop)
            except (NotImplementedError, RuntimeError):   # not the main thread (tests run daemons in threads)
                pass
        self._loop = loop
        try:
            loop.add_signal_handler(signal.SIGHUP, self._reload_allow_list)
        except (NotImplementedError, RuntimeError, AttributeError):
            pass
        if self.cfg.record_dir:
            finish_leftovers(self.cfg.record_dir)
        self._warm_up()
        self.pool.close()
        self.pool = EnginePool(resolve_workers(self.cfg.engine.workers))
        self.metrics.engine_threads.set(self.pool.workers)
        self._restore()
        for session in self.sessions.values():
            self._advance(session)
        # Everything loaded so far (numpy, scipy, numba, the engine) lives as long as the daemon: move it out of
        # the cyclic collector's reach, so that a full collection scans only what the streams allocate (a full
        # collection over ~100k start-up objects stalls every stream for 15+ ms).
        gc.collect()
        gc.freeze()
        try:
            self._bind()
            if self.cfg.metrics_port:
                try:
                    self.metrics_port = self.metrics.serve(self.cfg.metrics_bind, self.cfg.metrics_port)
                except OSError as exc:
                    raise bind_error("metrics", f"{self.cfg.metrics_bind}:{self.cfg.metrics_port}", exc) from None
        except StartupError:
            self._abort_start()
            raise
        tasks = [asyncio.create_task(coro, name=name) for name, coro in (
            ("pipeline", self._ingest_loop()),
            ("control", self._control_loop()), ("housekeeping", self._housekeeping_loop()),
            ("monitor", self.monitors.run()))]
        lifecycle.info("ready", extra={**self.endpoints, "metrics_port": self.metrics_port, "pid": os.getpid(),
                                       "state_dir": self.cfg.state_dir, "record_dir": self.cfg.record_dir,
                                       "restored_streams": sorted(self.sessions),
                                       "engine_threads": self.pool.workers})
        self.notifier.ready(f"serving on {self.endpoints['ingest']}")
        stop = asyncio.create_task(self._stop_requested.wait())
        done, _ = await asyncio.wait([stop, *tasks], return_when=asyncio.FIRST_COMPLETED)
        failed = [t for t in done if t is not stop and t.exception() is not None]
        for t in failed:
            log.critical("task failed", extra={"task": t.get_name()}, exc_info=t.exception())
        await self._shutdown(tasks)
        return 1 if failed else 0

    def _abort_start(self) -> None:
        """A bind failed: release what start-up took (threads, the sockets bound so far, the context)."""
        self.pool.close()
        self.calibrations.close()
        self.monitors.close()
        for name in ("ingest", "pub", "control"):
            sock = getattr(self, name, None)
            if sock is not None:
                sock.close(linger=0)
        if self.curve is not None:
            self.curve.stop()
        if self.ctx is not None:
            self.ctx.term()
        if self.store is not None:
            self.store.close()

    def _reload_allow_list(self) -> None:
        """SIGHUP: re-read the allowed Curve client keys (nothing else is reloaded)."""
        if self.curve is not None:
            self.curve.reload()
        else:
            log.info("SIGHUP ignored: curve is not configured")

    def request_stop(self) -> None:
        if self._stop_requested is not None and not self._stop_requested.is_set():
            log.info("stop requested")
            self._stop_requested.set()
            wake = getattr(self, "_ingest_wake", None)
            if wake is not None:
                wake.set()

    async def _shutdown(self, tasks) -> None:
        """Stop intake, process what is already queued (up to drain_timeout), close streams, flush, exit."""
        self.notifier.stopping()
        deadline = time.monotonic() + self.cfg.shutdown.drain_timeout
        self._intake_open = False
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        # The tasks are gone: from here on this coroutine alone uses the sockets.
        raw = self._ingest_raw
        while time.monotonic() < deadline and self._drain_ingest(raw, deadline=deadline):
            pass
        self.pool.close()
        self.calibrations.close()
        if self.store is not None:
            # Streams survive the restart: a final checkpoint each, nothing published (they resume, not close).
            for session in self.sessions.values():
                if session.recorder is not None:
                    session.recorder.flush()
                self.store.write_async(session.stream, session.get_state())
            try:
                self.store.flush(timeout=max(0.1, deadline + 5.0 - time.monotonic()))
            except Exception as exc:
                log.error("final checkpoints incomplete", extra={"error": f"{type(exc).__name__}: {exc}"})
            self.store.close()
        else:
            # Without checkpoints the streams end here; subscribers learn it (reason "shutdown").
            for stream in list(self.sessions):
                self._end_stream(stream, "shutdown")
        self._flush_outbox()
        self.monitors.close()
        for sock in (self.ingest, self.pub, self.control):
            sock.close(linger=min(LINGER_MS, max(0, int((deadline - time.monotonic()) * 1000))))
        if self.curve is not None:
            self.curve.stop()
        self.ctx.term()
        self.metrics.close()
        self.notifier.close()
        lifecycle.info("stopped", extra={"frames_in": self.frames_in})

    # ------------------------------------------------------------------------------------------ checkpoints
    def _restore(self) -> None:
        """Every checkpointed stream comes back as it was at its checkpoint, awaiting its rig's re-send."""
        if self.store is None:
            return
        for stream, state in self.store.load_all():
            try:
                recorder = None
                if self.cfg.record_dir:
                    import json
                    recorder = SessionRecorder(self.cfg.record_dir, stream, json.loads(str(state["settings"])))
                session = StreamSession.from_state(state, self.cfg.limits, self.cfg.events.threshold,
                                                   self.cfg.events.keep_recent, recorder,
                                                   policy=self.cfg.events.policy)
            except Exception as exc:
                log.error("could not restore a stream", extra={"stream": stream,
                                                                "error": f"{type(exc).__name__}: {exc}"})
                continue
            session.awaiting_resume = True
            session.durable_counter = session.next_counter - 1
            session.last_checkpoint = time.monotonic()
            self.sessions[stream] = session
            self.activity[stream] = time.monotonic()
            self.metrics.streams_opened.inc()
            log.info("stream restored from its checkpoint", extra={"stream": stream, "frames": session.frames,
                                                                    "next_counter": session.next_counter})
        self.metrics.streams_active.set(len(self.sessions))

    def _maybe_checkpoint(self, session: StreamSession, now: float) -> None:
        ck = self.cfg.checkpoint
        if self.store is None or session.closed or session.checkpoint_pending or session.frames_since_checkpoint == 0:
            return
        due = (ck.every_frames and session.frames_since_checkpoint >= ck.every_frames) or \
            (ck.every_seconds and now - session.last_checkpoint >= ck.every_seconds)
        if not due:
            return
        started = time.perf_counter()
        state = session.get_state()      # copied here, on the loop; written by the store's thread
        counter = session.next_counter - 1
        session.checkpoint_pending = True
        session.frames_since_checkpoint = 0
        session.last_checkpoint = now
        future = self.store.write_async(session.stream, state)
        loop = self._loop

        def done(f, session=session, counter=counter, started=started):
            loop.call_soon_threadsafe(self._checkpoint_done, session, counter, f, started)
        future.add_done_callback(done)

    def _checkpoint_done(self, session: StreamSession, counter: int, future, started: float) -> None:
        session.checkpoint_pending = False
        exc = future.exception()
        if exc is not None:
            self.metrics.checkpoint_failures.inc()
            log.error("checkpoint failed", extra={"stream": session.stream, "error": f"{type(exc).__name__}: {exc}"})
            return
        self.metrics.checkpoints.inc()
        self.metrics.checkpoint_seconds.observe(time.perf_counter() - started)
        if session.closed:
            return
        session.durable_counter = max(session.durable_counter, counter)
        if session.last_peer is not None:
            self._durable_acks.append((session.last_peer, session.stream, session.durable_counter))
            wake = getattr(self, "_ingest_wake", None)
            if wake is not None:
                wake.set()

    def _send_durable_acks(self, raw) -> None:
        while self._durable_acks:
            envelope, stream, counter = self._durable_acks.popleft()
            self._reply(raw, list(envelope), Ack(stream, counter, True))
        while self._rig_messages:
            envelope, msg = self._rig_messages.popleft()
            self._reply(raw, list(envelope), msg)

    # ------------------------------------------------------------------------------------------ self-calibration
    def _advance(self, session: StreamSession) -> None:
        """Start whatever a self-calibrating stream needs next: its fit (a worker process) or its switch's
        replay (a thread). Both report back on the loop; the stream holds its frames past the switch frame
        until then (session.py)."""
        if session.schedule is None or session.closed:
            return
        loop = self._loop
        request = session.calibration_request()
        if request is not None:
            future = self.calibrations.fit(request[1:], owner=session)
            self.metrics.calibrations.labels("started").inc()
            log.info("calibration started", extra={"stream": session.stream, "calibration": request[0],
                                                   "frames": int(request[2].shape[0])})
            future.add_done_callback(lambda f, s=session, i=request[0]: loop.call_soon_threadsafe(
                self._calibrated, s, i, f))
        if session.switch_ready():
            session.preparing = True
            job = session.switch_job()
            if job is None:                      # a failed calibration: nothing to replay
                self._switched(session, None)
            else:
                future = self.calibrations.replay(*job, owner=session)
                future.add_done_callback(lambda f, s=session: loop.call_soon_threadsafe(self._switched, s, f))
        self._close_if_pending(session)

    def _live(self, session: StreamSession) -> bool:
        return not session.closed and self.sessions.get(session.stream) is session

    def _calibrated(self, session: StreamSession, index: int, future) -> None:
        if not self._live(session):
            return
        outcome = self.calibrations.outcome(future)
        self.metrics.calibrations.labels(outcome.status).inc()
        (log.info if outcome.status == "calibrated" else log.warning)(
            "calibration returned", extra={"stream": session.stream, "calibration": index,
                                           "status": outcome.status, "detail": outcome.message})
        session.calibration_done(index, outcome)
        self._advance(session)

    def _switched(self, session: StreamSession, future) -> None:
        if not self._live(session):
            return
        session.preparing = False
        try:
            prepared = session.prepared(None if future is None else future.result())
        except Exception as exc:   # the replay or the new model failed: the stream keeps the filter it has
            from actseg.service.daemon.self_calibration import Outcome
            from actseg.service.daemon.session import PreparedSwitch
            log.error("switch failed", extra={"stream": session.stream, "error": f"{type(exc).__name__}: {exc}"})
            prepared = PreparedSwitch(Outcome("failed", {}, 0.0, f"switch failed: {exc}"), None, None)
        msgs = session.apply_switch(prepared)
        if session.retired is not None:
            self.lanes.release(session.retired)
            session.retired = None
        self._publish(msgs, None)
        if session.last_peer is not None:
            self._rig_messages.extend((session.last_peer, m) for m in msgs if m.TYPE == "stream_profile")
        self._advance(session)
        if self._ingest_wake is not None:
            self._ingest_wake.set()

    def _close_if_pending(self, session: StreamSession) -> None:
        """A close that waited for the stream's worker (session.close_waits_for_worker) happens now."""
        if session.pending_close is None or session.close_waits_for_worker() or not self._live(session):
            return
        reason, envelope = session.pending_close
        self._end_stream(session.stream, reason)
        if envelope is not None:
            self._rig_messages.append((envelope, Closed(session.stream, session.frames, session.next_counter)))
            if self._ingest_wake is not None:
                self._ingest_wake.set()

    def _release_if_late(self, session: StreamSession) -> None:
        """A stream that has held its frames for [calibration] max_hold_s goes on without waiting (its switch
        then comes later than scheduled, see StreamSession.release_hold)."""
        if (session.held_X and session.hold_since is not None and self._live(session)
                and time.monotonic() - session.hold_since >= self.cfg.calibration.max_hold_s):
            log.warning("calibration late: the stream goes on and switches when it is in",
                        extra={"stream": session.stream, "held_frames": session.held})
            self.metrics.calibrations.labels("late").inc()
            self._publish(session.release_hold(), None)
            if self._ingest_wake is not None:
                self._ingest_wake.set()

    def _calibration_timeouts(self) -> None:
        """Worker jobs that did not return within [calibration] timeout_s fail (housekeeping): a fit's stream
        keeps its settings, a replay's keeps its filter; either way its callback reports it."""
        for _session in self.calibrations.overdue(self.cfg.calibration.timeout_s):
            self.metrics.calibrations.labels("timed_out").inc()

    # ------------------------------------------------------------------------------------------ publishing
    def _publish(self, msgs, t_received: float | None) -> None:
        """Queue messages for the PUB socket; the pipeline task sends them at the end of its current drain (or,
        for messages from other tasks, when woken)."""
        for msg in msgs:
            if type(msg) is Update:
                data = encode_update(msg.stream, msg.incarnation, msg.seq, msg.frame, msg.lag, msg.p, msg.ts, msg.step)
            else:
                data = encode(msg, validate=False)
            self._outbox.append((msg.stream.encode(), data, msg.TYPE, t_received))
        if msgs and self._ingest_wake is not None:
            self._ingest_wake.set()

    def _flush_outbox(self) -> None:
        raw, outbox, latency = self._pub_raw, self._outbox, self.metrics.publish_latency
        published = self.metrics.published_by_type
        while outbox:
            topic, payload, kind, t_received = outbox.popleft()
            try:
                # two sends, not send_multipart: that one asks libzmq for options per part (3.7 us vs 1.7 us)
                raw.send(topic, _SNDMORE_NOBLOCK)
                raw.send(payload, zmq.NOBLOCK, copy=len(payload) < 65536)
            except zmq.Again:      # PUB drops at the high-water mark instead; kept for safety
                self.metrics.frames_dropped.labels("publish_hwm").inc()
                continue
            published(kind).inc()
            if t_received is not None:
                latency.observe(time.perf_counter() - t_received)

    # ------------------------------------------------------------------------------------------ ingest
    async def _ingest_loop(self) -> None:
        """Wake on the socket's ZMQ_FD (a persistent reader: zmq.asyncio's poll() would register and remove a
        reader and a timer per wake-up, the main cost at one message per wake), then drain until EAGAIN.

        ZMQ_FD is edge-triggered and our own sends (acks, errors) can consume its edge, so after every drain
        ZMQ_EVENTS is checked: if input is still pending the loop drains again without waiting."""
        raw = self._ingest_raw
        loop = asyncio.get_running_loop()
        wake = self._ingest_wake
        fd = raw.getsockopt(zmq.FD)
        pollin = [(raw, zmq.POLLIN)]
        loop.add_reader(fd, wake.set)
        try:
            while self._intake_open:
                if self._durable_acks or self._rig_messages:
                    self._send_durable_acks(raw)
                if self._outbox:
                    self._flush_outbox()
                if not zmq.zmq_poll(pollin, 0):      # (~1 us; getsockopt(EVENTS) ~2 us)
                    await wake.wait()
                    wake.clear()
                    continue
                self._drain_ingest(raw)
                self._flush_outbox()
                if zmq.zmq_poll(pollin, 0):
                    await asyncio.sleep(0)  # more input: give the other tasks a turn between drains
        finally:
            loop.remove_reader(fd)

    def _drain_ingest(self, raw: zmq.Socket, deadline: float | None = None) -> int:
        """Receive and handle every queued ingest message (up to the budget); returns how many.

        Messages are taken in batches of up to BATCH_MAX: a batch's frames run on the engine threads together
        (engine_pool.py), then its updates are published before the next batch is read."""
        acks: dict = {}
        handled = 0
        stop_at = time.perf_counter() + DRAIN_SECONDS
        empty = False
        while handled < DRAIN_BUDGET and not empty:
            batch = []
            while len(batch) < BATCH_MAX and handled + len(batch) < DRAIN_BUDGET:
                try:
                    batch.append((raw.recv_multipart(zmq.NOBLOCK), time.perf_counter()))
                except zmq.Again:      # the queue is empty: this batch is the drain's last (one Again, ~4 us)
                    empty = True
                    break
            if not batch:
                break
            handled += len(batch)
            self.metrics.ingest_batch.observe(len(batch))
            pending: list = []
            for frames, t_received in batch:
                if len(frames) != 2:
                    self._run_pending(raw, pending, acks)
                    self._multipart(raw, frames)
                    continue
                self._intake(frames[:1], frames[1], t_received, acks, pending)
            self._run_pending(raw, pending, acks)
            self._flush_outbox()
            if time.perf_counter() > stop_at or (deadline is not None and time.monotonic() > deadline):
                break
        # Acks are throttled per stream (ack_interval); a rig that needs one now (flush, close) asks with a heartbeat.
        now = time.monotonic()
        interval = self.cfg.limits.ack_interval
        for (envelope, stream), session in acks.items():
            if session.closed:          # closed later in this same drain: its `closed` reply said it all
                continue
            session.last_peer = envelope
            if session.next_counter > session.first_counter and now - session.last_ack >= interval:
                session.last_ack = now
                self._reply(raw, list(envelope), Ack(stream, session.next_counter - 1, False))
            self._maybe_checkpoint(session, now)
        return handled

    def _multipart(self, raw, frames) -> None:
        """A rig message is one ZeroMQ frame (SPEC): a multipart message is refused whole, never half-used."""
        if len(frames) < 2:
            return    # a ROUTER always prepends the peer identity: nothing to answer
        self.metrics.decode_errors.labels(ErrorCode.MALFORMED.name).inc()
        self._ratelog.warning(("multipart",), "refused a multipart message", code=ErrorCode.MALFORMED.name,
                              parts=len(frames) - 1)
        self._error(raw, frames[:1], ErrorCode.MALFORMED,
                    f"a message is one ZeroMQ frame, got {len(frames) - 1}")

    def _reply(self, raw: zmq.Socket, envelope: list, msg) -> None:
        try:
            raw.send_multipart([*envelope, encode(msg, validate=False)], flags=zmq.NOBLOCK)
        except (zmq.Again, zmq.ZMQError):   # peer gone or its queue full: replies are best effort
            self.metrics.frames_dropped.labels("reply_undeliverable").inc()

    def _error(self, raw, envelope, code: ErrorCode, message: str, ref_type=None, stream=None, counter=None):
        self.errors_sent += 1
        self.metrics.errors_sent.labels(ErrorCode(code).name).inc()
        self._reply(raw, envelope, ErrorMessage(int(code), message[:1024], ref_type, stream, counter))

    def _intake(self, envelope: list, payload: bytes, t_received: float, acks: dict, pending: list) -> None:
        """Decode one message. Frames for an open stream join `pending`; anything else is handled at once, after
        the pending frames (so that every peer sees its replies in the order of its messages)."""
        raw = self._ingest_raw
        self.metrics.bytes_in.inc(len(payload))
        try:
            msg = decode(payload, INGEST)
        except ProtocolError as exc:
            self._run_pending(raw, pending, acks)
            self.metrics.decode_errors.labels(exc.code.name).inc()
            ref_type, stream, counter = peek_reference(payload)
            self._ratelog.warning(("decode", exc.code), "refused an undecodable message",
                                  code=exc.code.name, error=exc.message, bytes=len(payload), stream=stream)
            if ref_type == "frames":
                self.metrics.frames_dropped.labels("invalid").inc()
            self._error(raw, envelope, exc.code, exc.message, ref_type, stream, counter)
            return
        self.metrics.messages_in_by_type(msg.TYPE).inc()
        if isinstance(msg, Frames):
            session = self.sessions.get(msg.stream)
            if session is not None:
                try:
                    out = session.admit(msg)
                except SessionError as exc:
                    out = exc
                pending.append([envelope, msg, t_received, session, out])
                return
            self._run_pending(raw, pending, acks)
            self._frames_for_unknown_stream(raw, envelope, msg)
            return
        self._run_pending(raw, pending, acks)
        if isinstance(msg, Open):
            self._on_open(raw, envelope, msg)
        elif isinstance(msg, Close):
            self._on_close(raw, envelope, msg)
        elif isinstance(msg, Heartbeat):
            self._on_heartbeat(raw, envelope, msg)

    def _on_open(self, raw, envelope, msg: Open) -> None:
        try:
            settings = resolve_settings(msg, self.cfg.model, self.cfg.limits)
            existing = self.sessions.get(msg.stream)
            if existing is not None:
                if not same_settings(existing.settings, settings):
                    raise SessionError(ErrorCode.STREAM_EXISTS,
                                       f"stream {msg.stream} is open with different settings")
                self.activity[msg.stream] = time.monotonic()
                existing.awaiting_resume = False     # the rig knows where the stream stands now
                self._reply(raw, envelope, Opened(msg.stream, existing.incarnation, True, existing.next_counter,
                                                  max(existing.seq, 0), self.durable))
                if existing.durable_counter >= existing.first_counter:
                    self._reply(raw, envelope, Ack(msg.stream, existing.durable_counter, True))
                return
            if len(self.sessions) >= self.cfg.limits.max_streams:
                raise SessionError(ErrorCode.TOO_MANY_STREAMS,
                                   f"this daemon serves at most {self.cfg.limits.max_streams} streams")
            recorder = SessionRecorder(self.cfg.record_dir, msg.stream, settings) if self.cfg.record_dir else None
            try:
                session = StreamSession(msg.stream, settings, self.cfg.limits, self.cfg.events.threshold,
                                        self.cfg.events.keep_recent, recorder, policy=self.cfg.events.policy)
            except (ValueError, TypeError) as exc:
                if recorder is not None:
                    recorder.finish()
                raise SessionError(ErrorCode.BAD_SETTINGS, f"the engine refused the settings: {exc}") from None
        except SessionError as exc:
            self._ratelog.warning(("open", exc.code), "refused an open", stream=msg.stream, code=exc.code.name,
                                  error=exc.message)
            self._error(raw, envelope, exc.code, exc.message, "open", msg.stream)
            return
        self.sessions[msg.stream] = session
        self.activity[msg.stream] = time.monotonic()
        self.metrics.streams_opened.inc()
        self.metrics.streams_active.set(len(self.sessions))
        if session.schedule is not None:
            self.calibrations.ensure_started()   # worker processes start with the first self-calibrating stream
        opened = session.open_messages()
        self._publish(opened, None)
        self._reply(raw, envelope, Opened(msg.stream, session.incarnation, False, session.next_counter, session.seq,
                                          self.durable))
        self._reply(raw, envelope, opened[-1])
        log.info("stream opened", extra={"stream": msg.stream, "dims": settings["dims"], "lag": settings["lag"],
                                         "recording": recorder.base if recorder else None})

    def _frames_for_unknown_stream(self, raw, envelope, msg: Frames) -> None:
        self.metrics.frames_dropped.labels("unknown_stream").inc(msg.x.shape[0])
        self._ratelog.warning(("frames", msg.stream), "frames for a stream that is not open",
                              stream=msg.stream, counter=msg.counter, code=ErrorCode.UNKNOWN_STREAM.name)
        self._error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open", "frames",
                    msg.stream, msg.counter)

    def _run_pending(self, raw, pending: list, acks: dict) -> None:
        """Run the queued frames through their streams' engines (spread over the engine threads when more than
        one stream has work), then finish each message in arrival order."""
        if not pending:
            return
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
        for batch in lanes:
            self.metrics.engine_seconds.inc(batch.seconds)
            batch.finish()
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
        for job in jobs:
            self._finish_frames(raw, job, acks)
            session = job[3]
            if session.schedule is not None:
                if session.held_X and session.hold_since is None:
                    session.hold_since = time.monotonic()
                    self._release_if_late(session)
                self._advance(session)

    def _finish_frames(self, raw, job: list, acks: dict) -> None:
        envelope, msg, t_received, session, out = job
        n = msg.x.shape[0]
        if out is _SKIPPED or self.sessions.get(msg.stream) is not session:
            self._frames_for_unknown_stream(raw, envelope, msg)   # its stream failed earlier in this batch
            return
        self.activity[msg.stream] = time.monotonic()
        if isinstance(out, SessionError):
            exc = out
            self.metrics.frames_dropped.labels(exc.code.name.lower()).inc(n)
            self._ratelog.warning(("frames", msg.stream, exc.code), "refused frames", stream=msg.stream,
                                  code=exc.code.name, error=exc.message, counter=msg.counter)
            self._error(raw, envelope, exc.code, exc.message, "frames", msg.stream, exc.counter)
            if exc.fatal:
                log.error("stream failed and is closed", extra={"stream": msg.stream, "error": exc.message})
                self._end_stream(msg.stream, "error")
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
            self._ratelog.warning(("frames", msg.stream, w.code), "dropped frames already seen", stream=msg.stream,
                                  code=w.code.name, error=w.message, counter=w.counter)
            self._error(raw, envelope, w.code, w.message, "frames", msg.stream, w.counter)
        self._publish(out.published, t_received)
        acks[(tuple(envelope), msg.stream)] = session

    def _on_close(self, raw, envelope, msg: Close) -> None:
        session = self.sessions.get(msg.stream)
        if session is None:
            self._ratelog.warning(("close", msg.stream), "close of a stream that is not open", stream=msg.stream,
                                  code=ErrorCode.UNKNOWN_STREAM.name)
            self._error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open", "close",
                        msg.stream)
            return
        if session.close_waits_for_worker():     # closes (and answers) once its fit or replay is in
            if session.pending_close is None:
                session.pending_close = ("close", tuple(envelope))
            return
        self._end_stream(msg.stream, "close")
        self._reply(raw, envelope, Closed(msg.stream, session.frames, session.next_counter))

    def _on_heartbeat(self, raw, envelope, msg: Heartbeat) -> None:
        if msg.stream is None:
            return
        session = self.sessions.get(msg.stream)
        if session is None:
            self._ratelog.warning(("heartbeat", msg.stream), "heartbeat for a stream that is not open",
                                  stream=msg.stream, code=ErrorCode.UNKNOWN_STREAM.name)
            self._error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open", "heartbeat",
                        msg.stream)
            return
        self.activity[msg.stream] = time.monotonic()
        if session.next_counter > session.first_counter:
            self._reply(raw, envelope, Ack(msg.stream, session.next_counter - 1, False))
        if session.durable_counter >= session.first_counter:
            self._reply(raw, envelope, Ack(msg.stream, session.durable_counter, True))

    def _end_stream(self, stream: str, reason: str) -> None:
        session = self.sessions.pop(stream, None)
        self.activity.pop(stream, None)
        if session is None:
            return
        self.lanes.release(session.seg)
        try:
            msgs = session.close(reason)
            if session.retired is not None:
                self.lanes.release(session.retired)
            self._publish(msgs, None)
        except Exception:   # a failing recorder must not take the daemon down
            log.exception("closing the stream failed", extra={"stream": stream})
        if self.store is not None:
            self.store.remove(stream)
        self.metrics.streams_closed.labels(reason).inc()
        self.metrics.streams_active.set(len(self.sessions))
        log.info("stream closed", extra={"stream": stream, "reason": reason, "frames": session.frames})

    # ------------------------------------------------------------------------------------------ control
    async def _control_loop(self) -> None:
        raw = zmq.Socket.shadow(self.control.underlying)
        while True:
            if not await self.control.poll(timeout=1000, flags=zmq.POLLIN):
                continue
            for _ in range(DRAIN_BUDGET):
                try:
                    frames = raw.recv_multipart(zmq.NOBLOCK)
                except zmq.Again:
                    break
                if len(frames) >= 2:
                    self._handle_control(raw, frames[:-1], frames[-1])

    def _handle_control(self, raw, envelope, payload: bytes) -> None:
        try:
            msg = decode(payload, CONTROL)
        except ProtocolError as exc:
            self.metrics.decode_errors.labels(exc.code.name).inc()
            self._error(raw, envelope, exc.code, exc.message)
            return
        self.metrics.messages_in.labels(msg.TYPE).inc()
        session = None
        if isinstance(msg, (SnapshotRequest, CloseStreamRequest)):
            session = self.sessions.get(msg.stream)
            if session is None:
                self._error(raw, envelope, ErrorCode.UNKNOWN_STREAM, f"stream {msg.stream} is not open",
                            msg.TYPE, msg.stream)
                return
        if isinstance(msg, StatusRequest):
            reply = StatusReply(VERSION, time.monotonic() - self.started, len(self.sessions), self.frames_in,
                                self.errors_sent, self.durable)
        elif isinstance(msg, ListStreamsRequest):
            reply = StreamsReply([s.summary() for s in list(self.sessions.values())[:4096]])
        elif isinstance(msg, SnapshotRequest):
            reply = session.snapshot()
        elif isinstance(msg, CloseStreamRequest):
            log.info("close requested over the control socket", extra={"stream": msg.stream})
            if session.close_waits_for_worker():     # as a rig's close: once its fit or replay is in
                if session.pending_close is None:
                    session.pending_close = ("closed_by_control", None)
                task = asyncio.ensure_future(self._answer_control_close(raw, list(envelope), session))
                self._control_closes.add(task)           # a task nothing refers to may be collected mid-run
                task.add_done_callback(self._control_closes.discard)
                return
            self._end_stream(msg.stream, "closed_by_control")
            reply = Closed(msg.stream, session.frames, session.next_counter)
        else:  # pragma: no cover - CONTROL has no other types
            self._error(raw, envelope, ErrorCode.BAD_REQUEST, f"cannot serve {msg.TYPE}")
            return
        self._reply(raw, envelope, reply)

    async def _answer_control_close(self, raw, envelope: list, session: StreamSession,
                                    limit: float = 120.0) -> None:
        """A control close that waits for the stream's worker: answer `closed` once the stream is gone."""
        deadline = time.monotonic() + limit
        while self.sessions.get(session.stream) is session and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        if self.sessions.get(session.stream) is session:
            self._error(raw, envelope, ErrorCode.INTERNAL, f"stream {session.stream} did not close within "
                        f"{limit:g} s (its calibration is still running); it closes when that is in",
                        "close_stream", session.stream)
            return
        self._reply(raw, envelope, Closed(session.stream, session.frames, session.next_counter))

    # ------------------------------------------------------------------------------------------ housekeeping
    async def _housekeeping_loop(self) -> None:
        """Watchdog pings, daemon heartbeats on PUB, idle-stream timeouts, event-loop lag."""
        period = min(0.25, self.cfg.heartbeat.interval, self.notifier.watchdog_interval or 1.0)
        next_beat = next_dog = time.monotonic()
        idle = self.cfg.limits.stream_idle_timeout
        while True:
            before = time.monotonic()
            await asyncio.sleep(period)
            now = time.monotonic()
            self.metrics.loop_lag.set(max(0.0, now - before - period))
            if self.notifier.watchdog_interval and now >= next_dog:
                self.notifier.watchdog()
                next_dog = now + self.notifier.watchdog_interval
            if now >= next_beat:
                next_beat = now + self.cfg.heartbeat.interval
                beat = DaemonHeartbeat(time.time(), now - self.started, len(self.sessions))
                self._outbox.append((DAEMON_TOPIC, encode(beat, validate=False), beat.TYPE, None))
                self._ingest_wake.set()
            if self.store is not None and self.cfg.checkpoint.every_seconds:
                for session in list(self.sessions.values()):
                    self._maybe_checkpoint(session, now)
            self._calibration_timeouts()
            for session in list(self.sessions.values()):
                if session.held_X:
                    self._release_if_late(session)
            if idle > 0:
                for stream, last in list(self.activity.items()):
                    if now - last > idle:
                        session = self.sessions.get(stream)
                        if session is not None and session.close_waits_for_worker():
                            if session.pending_close is None:
                                session.pending_close = ("idle", None)
                            continue
                        log.info("closing an idle stream", extra={"stream": stream, "idle_seconds": now - last})
                        self._end_stream(stream, "idle")


def run_daemon(config: DaemonConfig) -> int:
    return asyncio.run(Daemon(config).serve())
