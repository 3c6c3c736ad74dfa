"""When streams are checkpointed, what a finished checkpoint acknowledges, and the streams restored at start.

The files themselves (format, atomic writes, the writer thread) are checkpoints.py; this module decides when a
stream is due ([checkpoint] every_frames / every_seconds), copies its state on the event loop and, once the
writer thread has made it durable, reports the counter it covers so that the rig gets a durable ack."""
from __future__ import annotations

import json
import logging
import time
from typing import Callable

from actseg.service.daemon.checkpoints import CheckpointStore
from actseg.service.daemon.logs import RateLimitedLog, disk_error
from actseg.service.stream.session import StreamSession

log = logging.getLogger("actseg.daemon")


class Checkpointer:
    """Checkpoints of the daemon's streams in `store`; `on_durable(session)` runs on the loop after each."""

    def __init__(self, store: CheckpointStore, config, metrics, ratelog: RateLimitedLog | None = None,
                 record_dir=None):
        self.store, self.cfg, self.metrics = store, config, metrics
        self.ratelog = ratelog or RateLimitedLog()
        self.record_dir = record_dir          # recorder.RecordDir: restored streams record on
        self.on_durable: Callable[[StreamSession], None] = lambda session: None
        self.loop = None                  # the event loop the writer thread reports back to (set by start)

    def start(self, loop) -> None:
        self.loop = loop

    def restore(self, admit=None) -> list[StreamSession]:
        """Every checkpointed stream, as it was at its checkpoint, awaiting its rig's re-send. `admit(stream,
        settings)` may refuse a stream before its checkpoint is read (the daemon's memory budget): that
        checkpoint stays on disk, untouched. The checkpoints the store refused (another stream's, rolled back,
        missing) are in ``self.store.refused``."""
        def check(stream, z):
            return admit is None or admit(stream, json.loads(str(z["settings"])))
        restored = []
        for stream, state in self.store.load_all(check):
            session = self._session(stream, state)
            if session is not None:
                restored.append(session)
        self.metrics.checkpoints_refused.inc(len(self.store.refused))
        return restored

    def restore_one(self, stream: str) -> StreamSession | None:
        """One stream from its checkpoint (an open of a stream left on disk at start-up), or None."""
        state = self.store.load(stream)
        return None if state is None else self._session(stream, state)

    def _session(self, stream: str, state: dict) -> StreamSession | None:
        try:
            recorder = None
            if self.record_dir is not None:
                recorder = self.record_dir.recorder(stream, json.loads(str(state["settings"])))
            session = StreamSession.from_state(state, self.cfg.limits, self.cfg.events.threshold,
                                               self.cfg.events.keep_recent, recorder,
                                               policy=self.cfg.events.policy)
        except Exception as exc:
            log.error("could not restore a stream", extra={"stream": stream,
                                                            "error": f"{type(exc).__name__}: {exc}"})
            return None
        session.awaiting_resume = True
        session.durable_counter = session.next_counter - 1
        session.last_checkpoint = time.monotonic()
        self.ratelog.info(("stream", "restored"), "stream restored from its checkpoint", stream=stream,
                          frames=session.frames, next_counter=session.next_counter)
        return session

    def maybe_checkpoint(self, session: StreamSession, now: float) -> None:
        ck = self.cfg.checkpoint
        if session.closed or session.checkpoint_pending or session.frames_since_checkpoint == 0:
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
        loop = self.loop

        def done(f, session=session, counter=counter, started=started):
            loop.call_soon_threadsafe(self._done, session, counter, f, started)
        future.add_done_callback(done)

    def _done(self, session: StreamSession, counter: int, future, started: float) -> None:
        session.checkpoint_pending = False
        exc = future.exception()
        if exc is not None:       # the stream goes on; its frames stay without a durable ack until one succeeds
            self.metrics.checkpoint_failures.inc()
            disk_error(self.metrics, self.ratelog, "checkpoint", exc, session.stream)
            return
        self.metrics.checkpoints.inc()
        self.metrics.checkpoint_seconds.observe(time.perf_counter() - started)
        if session.closed:
            return
        session.durable_counter = max(session.durable_counter, counter)
        self.on_durable(session)

    def remove(self, stream: str) -> None:
        """A closed stream's checkpoint goes: a restart must not bring it back."""
        self.store.remove(stream)

    def final(self, sessions, timeout: float) -> int:
        """At shutdown: a last checkpoint of every stream (they resume after the restart, they do not close).
        Returns how many failed (logged with their streams): those streams will not resume where they stood."""
        writes = []
        for session in sessions:
            if session.recorder is not None:
                session.recorder.flush()
            writes.append((session.stream, self.store.write_async(session.stream, session.get_state())))
        try:
            self.store.flush(timeout=timeout)
        except Exception as exc:
            log.error("final checkpoints incomplete", extra={"error": f"{type(exc).__name__}: {exc}"})
        failed = {}
        for stream, future in writes:
            exc = future.exception() if future.done() else TimeoutError("not written in time")
            if exc is not None:
                failed[stream] = f"{type(exc).__name__}: {exc}"
                disk_error(self.metrics, self.ratelog, "checkpoint", exc, stream)
        if failed:
            log.error("final checkpoints failed: these streams will not resume (exit status 1)",
                      extra={"streams": sorted(failed)[:50], "failed": len(failed),
                             "error": next(iter(failed.values()))})
        self.store.close()
        return len(failed)

    def close(self) -> None:
        self.store.close()
