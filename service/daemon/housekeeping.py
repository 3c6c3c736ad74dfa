"""Periodic work on the event loop: systemd watchdog pings, daemon heartbeats on PUB, time-based checkpoints,
calibration timeouts and holds, idle-stream timeouts, and the event loop's own lag (a metric)."""
from __future__ import annotations

import asyncio
import logging
import time

from actseg.protocol import DAEMON_TOPIC, DaemonHeartbeat, encode

log = logging.getLogger("actseg.daemon")


class Housekeeping:
    def __init__(self, config, pipeline, checkpointer, notifier, metrics, started: float):
        self.cfg, self.pipeline, self.checkpointer = config, pipeline, checkpointer
        self.notifier, self.metrics, self.started = notifier, metrics, started

    async def run(self) -> None:
        period = min(0.25, self.cfg.heartbeat.interval, self.notifier.watchdog_interval or 1.0)
        next_beat = next_dog = time.monotonic()
        while True:
            before = time.monotonic()
            await asyncio.sleep(period)
            now = time.monotonic()
            self.metrics.loop_lag.set(max(0.0, now - before - period))
            self.pipeline.ratelog.report_expired(now)
            if self.notifier.watchdog_interval and now >= next_dog:
                self.notifier.watchdog()
                next_dog = now + self.notifier.watchdog_interval
            if now >= next_beat:
                next_beat = now + self.cfg.heartbeat.interval
                self.heartbeat(now)
            self.turn(now)

    def heartbeat(self, now: float) -> None:
        beat = DaemonHeartbeat(time.time(), now - self.started, len(self.pipeline.sessions))
        self.pipeline.publish_encoded(DAEMON_TOPIC, encode(beat, validate=False), beat.TYPE)

    def turn(self, now: float) -> None:
        """One round of the time-based work (also callable from tests, without the loop)."""
        pipeline = self.pipeline
        if self.checkpointer is not None and self.cfg.checkpoint.every_seconds:
            for session in list(pipeline.sessions.values()):
                self.checkpointer.maybe_checkpoint(session, now)
        pipeline.calibration.timeouts()
        pipeline.calibration.release_late_holds(list(pipeline.sessions.values()))
        idle = self.cfg.limits.stream_idle_timeout
        if idle > 0:
            for stream, last in list(pipeline.activity.items()):
                if now - last <= idle:
                    continue
                session = pipeline.sessions.get(stream)
                if session is None:
                    pipeline.activity.pop(stream, None)
                elif pipeline.close_when_free(stream, "idle"):
                    pipeline.ratelog.info(("stream", "idle"), "closed an idle stream", stream=stream,
                                          idle_seconds=now - last)
