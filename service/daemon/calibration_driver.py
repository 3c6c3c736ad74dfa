"""The daemon's side of self-calibration: hands each stream's fit and switch replay to the worker processes
(calibration_workers.py) and applies what they return on the event loop.

What a stream does at its calibration points and at its switch is the stream's own business (session.py,
self_calibration.py); this module only moves the work off the loop and back, publishes what the switch
produces, and enforces [calibration] max_hold_s and timeout_s."""
from __future__ import annotations

import logging
import time

from actseg.protocol import Closed
from actseg.service.daemon.calibration_workers import CalibrationWorkers
from actseg.service.stream.self_calibration import Outcome
from actseg.service.stream.session import PreparedSwitch, StreamSession

log = logging.getLogger("actseg.daemon")


class CalibrationDriver:
    def __init__(self, pipeline, workers: CalibrationWorkers, config, metrics):
        self.pipeline, self.workers, self.cfg, self.metrics = pipeline, workers, config, metrics

    def advance(self, session: StreamSession) -> None:
        """Start whatever a self-calibrating stream needs next: its fit or its switch's replay. Both report
        back on the loop; the stream holds its frames past the switch frame until then."""
        if session.schedule is None or session.closed:
            return
        loop = self.pipeline.loop
        request = session.calibration_request()
        if request is not None:
            future = self.workers.fit(request[1:], owner=session)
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
                future = self.workers.replay(*job, owner=session)
                future.add_done_callback(lambda f, s=session: loop.call_soon_threadsafe(self._switched, s, f))
        self.close_if_pending(session)

    def _calibrated(self, session: StreamSession, index: int, future) -> None:
        if not self.pipeline.live(session):
            return
        outcome = self.workers.outcome(future)
        self.metrics.calibrations.labels(outcome.status).inc()
        (log.info if outcome.status == "calibrated" else log.warning)(
            "calibration returned", extra={"stream": session.stream, "calibration": index,
                                           "status": outcome.status, "detail": outcome.message})
        session.calibration_done(index, outcome)
        self.advance(session)

    def _switched(self, session: StreamSession, future) -> None:
        pipeline = self.pipeline
        if not pipeline.live(session):
            return
        session.preparing = False
        try:
            prepared = session.prepared(None if future is None else future.result())
        except Exception as exc:   # the replay or the new model failed: the stream keeps the filter it has
            log.error("switch failed", extra={"stream": session.stream, "error": f"{type(exc).__name__}: {exc}"})
            prepared = PreparedSwitch(Outcome("failed", {}, 0.0, f"switch failed: {exc}"), None, None)
        msgs = session.apply_switch(prepared)
        if session.retired is not None:
            pipeline.lanes.release(session.retired)
            session.retired = None
        pipeline.publish(msgs, None)
        if session.last_peer is not None:
            pipeline.send_to_rig(session.last_peer, *(m for m in msgs if m.TYPE == "stream_profile"))
        self.advance(session)
        pipeline.wake_up()

    def close_if_pending(self, session: StreamSession) -> None:
        """A close that waited for the stream's worker (session.close_waits_for_worker) happens now."""
        if session.pending_close is None or session.close_waits_for_worker() or not self.pipeline.live(session):
            return
        reason, envelope = session.pending_close
        self.pipeline.end_stream(session.stream, reason)
        if envelope is not None:
            self.pipeline.send_to_rig(envelope, Closed(session.stream, session.frames, session.next_counter))

    def release_if_late(self, session: StreamSession) -> None:
        """A stream that has held its frames for [calibration] max_hold_s goes on without waiting (its switch
        then comes later than scheduled, see StreamSession.release_hold)."""
        if (session.held_X and session.hold_since is not None and self.pipeline.live(session)
                and time.monotonic() - session.hold_since >= self.cfg.calibration.max_hold_s):
            log.warning("calibration late: the stream goes on and switches when it is in",
                        extra={"stream": session.stream, "held_frames": session.held})
            self.metrics.calibrations.labels("late").inc()
            self.pipeline.publish(session.release_hold(), None)

    def after_frames(self, session: StreamSession) -> None:
        """After a stream's frames ran: start its hold clock, and its fit or switch when due."""
        if session.held_X and session.hold_since is None:
            session.hold_since = time.monotonic()
            self.release_if_late(session)
        self.advance(session)

    def timeouts(self) -> None:
        """Worker jobs that did not return within [calibration] timeout_s fail: a fit's stream keeps its
        settings, a replay's keeps its filter; either way its callback reports it."""
        for _session in self.workers.overdue(self.cfg.calibration.timeout_s):
            self.metrics.calibrations.labels("timed_out").inc()

    def release_late_holds(self, sessions) -> None:
        for session in sessions:
            if session.held_X:
                self.release_if_late(session)
