"""The daemon's lifecycle: bind, restore, serve, drain, stop. The work lives in the pieces it starts:

    pipeline.py      ingest ROUTER + PUB socket: rig messages -> streams -> updates (one task)
    control.py       control ROUTER: status, list_streams, snapshot, close_stream (one task)
    housekeeping.py  watchdog, daemon heartbeats, timed checkpoints, idle streams (one task)
    monitor.py       the sockets' connection events (one task)
    checkpointer.py  when streams are checkpointed and restored (files: checkpoints.py)

Each socket is owned by exactly one task. With [curve] all three sockets are Curve servers behind an allow-list
of client keys (auth.py).
"""
from __future__ import annotations

import asyncio
import gc
import logging
import os
import resource
import signal
import time

import numpy as np
import zmq
import zmq.asyncio

from actseg.protocol import ErrorCode
from actseg.service.daemon.addresses import StartupError, bind_error, check_addresses
from actseg.service.daemon.admission import AdmissionError
from actseg.service.daemon.auth import curve_server_from_config
from actseg.service.daemon.calibration_workers import CalibrationWorkers
from actseg.service.daemon.checkpointer import Checkpointer
from actseg.service.daemon.checkpoints import CheckpointStore
from actseg.service.daemon.config import DaemonConfig
from actseg.service.daemon.control import CONTROL_MAX_BYTES, ControlServer
from actseg.service.daemon.engine_pool import EnginePool, resolve_workers
from actseg.service.stream.event_policy import make_policy
from actseg.service.daemon.housekeeping import Housekeeping
from actseg.service.daemon.logs import RateLimitedLog
from actseg.service.daemon.metrics import Metrics
from actseg.service.daemon.monitor import SocketMonitors, descriptor_limit
from actseg.service.daemon.pipeline import Pipeline, publish_hwm
from actseg.service.daemon.logs import disk_error
from actseg.service.daemon.recorder import RecordDir
from actseg.service.daemon.replies import Replier
from actseg.service.daemon.sdnotify import SystemdNotifier
from actseg.service.stream.session import build_segmenter, checkpoint_settings
from actseg.service.stream.settings import engine_bytes
from actseg.service.online.lane import LaneBatch
from actseg.service.stream.settings import ResolvedSettings

log = logging.getLogger("actseg.daemon")
# "ready" (with the bound endpoints) and "stopped" are logged whatever the configured level: supervisors and
# tests read the endpoints from that line.
lifecycle = logging.getLogger("actseg.daemon.lifecycle")
lifecycle.setLevel(logging.INFO)

VERSION = "actseg 0.1.0 protocol 1"
LINGER_MS = 1000              # pending replies/publications get this long to leave at close


def raise_descriptor_limit() -> None:
    """Take the hard limit of open files as the soft one (a shell's or a unit's 1,024 is low for a daemon with
    hundreds of connections, recordings and checkpoints)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = hard if hard != resource.RLIM_INFINITY else 1 << 20
    if soft != resource.RLIM_INFINITY and soft < want:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (want, hard))
        except (ValueError, OSError):
            pass


def warm_up_kernels(lanes) -> None:
    """Compile (or load from numba's cache) the engine kernels before READY, not on the first rig's open: every
    array type a stream's frames reach them with, the engine threads' lane call (with `lanes`, the pipeline's
    LaneRegistry) and the event policies."""
    seg = build_segmenter(ResolvedSettings(dims=2, dt=0.01, order=3, noise_sd=0.05, coef_var=160.0, hazard=0.01,
                                           lag=2, max_hypotheses=4, granularity="movements", decimation=1,
                                           calibrate=False))
    Q = seg.run(np.zeros((3, 2)))
    # frames decoded from the wire are read-only views of the message, and numba compiles a kernel once per
    # array type, writability included: warm both, or the first stream compiles again after READY
    wire = np.zeros((3, 2))
    wire.setflags(write=False)
    seg.run_finite(wire)
    # the engine threads' lane call, and the cached functions that build and change its typed List of handles
    for X in (np.zeros((3, 2)), wire):
        batch = LaneBatch(lanes)
        batch.add(seg, X)
        batch.prepare()
        batch.run()
        batch.finish()
    lanes.release(seg)
    for kind in ("detector", "threshold"):
        policy = make_policy(2, 0.5, 0.01, kind)
        policy.feed(0, Q)
        policy.flush(Q.shape[0] - 1, Q[-1])    # the first stream to close would compile it otherwise


class Daemon:
    def __init__(self, config: DaemonConfig, environ=None):
        self.cfg = config
        self.started = time.monotonic()
        self.metrics = Metrics()
        self.notifier = SystemdNotifier(environ)
        self.ratelog = RateLimitedLog()
        rec = config.recording
        self.record_dir = RecordDir(
            config.record_dir, rec.max_total_bytes, rec.max_files, rec.max_file_bytes,
            on_error=lambda what, exc, stream=None: disk_error(self.metrics, self.ratelog, "recording", exc, stream),
            on_delete=self._recording_deleted) if config.record_dir else None
        self.checkpointer = (Checkpointer(CheckpointStore(config.state_dir), config, self.metrics, self.ratelog,
                                          self.record_dir) if config.state_dir else None)
        self.calibrations = CalibrationWorkers(config.calibration.workers)   # self-calibrating streams' fits
        self.pipeline = Pipeline(config, self.metrics, self.ratelog, Replier(self.metrics), self.calibrations,
                                 self.checkpointer, self.record_dir)
        self.final_checkpoints_failed = 0
        if self.checkpointer is not None:
            self.checkpointer.on_durable = self.pipeline.durable_ack
        self.control_server = ControlServer(self.pipeline, VERSION, self.started)
        self.housekeeping = Housekeeping(config, self.pipeline, self.checkpointer, self.notifier, self.metrics,
                                         self.started)
        self.monitors = SocketMonitors(self.metrics, self.ratelog.warning)
        self.endpoints: dict[str, str] = {}
        self.metrics_port: int | None = None
        self.ctx = None
        self.curve = None                      # auth.CurveServer when [curve] is configured
        self._stop_requested = None            # asyncio.Event, created in the loop

    @property
    def sessions(self):
        return self.pipeline.sessions

    @property
    def pool(self) -> EnginePool:
        return self.pipeline.pool

    # ------------------------------------------------------------------------------------------ start
    def _socket(self, kind: int, endpoint: str, name: str, **options) -> zmq.asyncio.Socket:
        sock = self.ctx.socket(kind)
        sock.setsockopt(zmq.LINGER, LINGER_MS)
        sock.setsockopt(zmq.HANDSHAKE_IVL, int(self.cfg.limits.handshake_timeout * 1000))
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
        self.pub = self._socket(zmq.PUB, self.cfg.publish, "publish", SNDHWM=publish_hwm(lim))
        self.control = self._socket(zmq.ROUTER, self.cfg.control, "control", MAXMSGSIZE=CONTROL_MAX_BYTES)

    def _warm_up(self) -> None:
        warm_up_kernels(self.pipeline.lanes)

    def _restore(self) -> None:
        """The checkpointed streams, the most recently written first, as many as max_streams and the engine
        budget admit (admission.py). The rest stay on disk, untouched: named in a log line each, counted in
        `status` and actseg_streams_left_on_disk, and restored when their rig re-opens them and there is room
        (or by a daemon with more memory)."""
        if self.checkpointer is None:
            return
        pipeline, admission = self.pipeline, self.pipeline.admission
        reserved: set = set()

        def admit(stream: str, settings: dict) -> bool:
            need = engine_bytes(checkpoint_settings(settings))
            try:
                if len(reserved) >= self.cfg.limits.max_streams:
                    raise AdmissionError(ErrorCode.TOO_MANY_STREAMS, "max_streams",
                                         f"this daemon serves at most {self.cfg.limits.max_streams} streams")
                admission.check(None, need, stream)
            except AdmissionError as exc:
                pipeline.left_on_disk[stream] = need
                log.warning("stream left on disk: not restored", extra={"stream": stream, "reason": exc.reason,
                                                                        "engine_bytes": need, "error": exc.message})
                return False
            admission.charge(stream, None, need)       # held while the next checkpoints are read
            reserved.add(stream)
            return True

        restored = self.checkpointer.restore(admit)
        for session in restored:
            pipeline.add(session)
        for stream in reserved - {s.stream for s in restored}:
            admission.release(stream)                  # admitted, then unreadable
        for refusal in self.checkpointer.store.refused:     # answered CANNOT_RESUME (pipeline.py)
            pipeline.unresumable[refusal.stream] = refusal
        self.metrics.left_on_disk.set(len(pipeline.left_on_disk))
        if pipeline.left_on_disk:
            log.warning("streams left on disk for want of engine memory or stream slots; their checkpoints stay "
                        "and they resume when re-opened with room to spare",
                        extra={"left_on_disk": len(pipeline.left_on_disk), "restored": len(restored),
                               "engine_bytes": admission.used, "engine_budget": admission.budget})

    def _recording_deleted(self, path) -> None:
        self.metrics.recordings_deleted.inc()
        self.ratelog.info(("recording", "deleted"), "recording deleted by the quota ([recording])", path=str(path))

    # ------------------------------------------------------------------------------------------ serve
    async def serve(self) -> int:
        check_addresses(self.cfg)            # a port in use fails here, before the seconds of warm-up below
        loop = asyncio.get_running_loop()
        self._stop_requested = asyncio.Event()
        wake = asyncio.Event()
        for sig in (signal.SIGTERM, signal.SIGINT):
            try:
                loop.add_signal_handler(sig, self.request_stop)
            except (NotImplementedError, RuntimeError):   # not the main thread (tests run daemons in threads)
                pass
        try:
            loop.add_signal_handler(signal.SIGHUP, self._reload_allow_list)
        except (NotImplementedError, RuntimeError, AttributeError):
            pass
        if self.record_dir is not None:
            self.record_dir.start()
        self._warm_up()
        raise_descriptor_limit()
        self.pipeline.pool.close()
        self.pipeline.pool = EnginePool(resolve_workers(self.cfg.engine.workers))
        self.metrics.engine_threads.set(self.pool.workers)
        if self.checkpointer is not None:
            self.checkpointer.start(loop)
        self.pipeline.loop = loop
        self._restore()
        for session in list(self.sessions.values()):
            self.pipeline.calibration.advance(session)
        # Everything loaded so far (numpy, scipy, numba, the engine) lives as long as the daemon: move it out of
        # the cyclic collector's reach, so that a full collection scans only what the streams allocate.
        gc.collect()
        gc.freeze()
        self.monitors.max_connections = (self.cfg.limits.max_connections
                                         or self.monitors.default_max_connections())
        self.monitors.max_tracked = max(16, min(4096, descriptor_limit() // 16))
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
        # synchronous views of the pipeline's sockets for NOBLOCK drains and sends (no future per message)
        self.pipeline.start(loop, wake, zmq.Socket.shadow(self.ingest.underlying),
                            zmq.Socket.shadow(self.pub.underlying))
        tasks = [asyncio.create_task(coro, name=name) for name, coro in (
            ("pipeline", self.pipeline.run()),
            ("control", self.control_server.run(self.control)), ("housekeeping", self.housekeeping.run()),
            ("monitor", self.monitors.run()))]
        lifecycle.info("ready", extra={**self.endpoints, "metrics_port": self.metrics_port, "pid": os.getpid(),
                                       "state_dir": self.cfg.state_dir, "record_dir": self.cfg.record_dir,
                                       "restored_streams": sorted(self.sessions),
                                       "left_on_disk": sorted(self.pipeline.left_on_disk)[:100],
                                       "engine_budget": self.pipeline.admission.budget,
                                       "engine_threads": self.pool.workers,
                                       "max_connections": self.monitors.max_connections})
        self.notifier.ready(f"serving on {self.endpoints['ingest']}")
        stop = asyncio.create_task(self._stop_requested.wait())
        done, _ = await asyncio.wait([stop, *tasks], return_when=asyncio.FIRST_COMPLETED)
        failed = [t for t in done if t is not stop and t.exception() is not None]
        for t in failed:
            log.critical("task failed", extra={"task": t.get_name()}, exc_info=t.exception())
        await self._shutdown(tasks)
        if self.final_checkpoints_failed:
            return 1          # streams that were to survive the restart did not: the supervisor must know
        return 1 if failed else 0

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
            self.pipeline.wake_up()

    # ------------------------------------------------------------------------------------------ stop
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
        if self.checkpointer is not None:
            self.checkpointer.close()

    async def _shutdown(self, tasks) -> None:
        """Stop intake, process what is already queued (up to drain_timeout), close streams, flush, exit."""
        self.notifier.stopping()
        deadline = time.monotonic() + self.cfg.shutdown.drain_timeout
        pipeline = self.pipeline
        pipeline.intake_open = False
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        # The tasks are gone: from here on this coroutine alone uses the sockets.
        raw = pipeline.ingest_raw
        while time.monotonic() < deadline and pipeline.drain(raw, deadline=deadline):
            pass
        self.pool.close()
        self.calibrations.close()
        if self.checkpointer is not None:
            # Streams survive the restart: a final checkpoint each, nothing published (they resume, not close).
            self.final_checkpoints_failed = self.checkpointer.final(
                list(self.sessions.values()), max(0.1, deadline + 5.0 - time.monotonic()))
        else:
            # Without checkpoints the streams end here; subscribers learn it (reason "shutdown").
            for stream in list(self.sessions):
                pipeline.end_stream(stream, "shutdown")
        pipeline.flush_outbox()
        self.monitors.close()
        for sock in (self.ingest, self.pub, self.control):
            sock.close(linger=min(LINGER_MS, max(0, int((deadline - time.monotonic()) * 1000))))
        if self.curve is not None:
            self.curve.stop()
        self.ctx.term()
        self.metrics.close()
        self.notifier.close()
        lifecycle.info("stopped", extra={"frames_in": pipeline.frames_in})


def run_daemon(config: DaemonConfig) -> int:
    return asyncio.run(Daemon(config).serve())
