"""Where self-calibration work runs: fits in worker processes at the lowest CPU priority, switch replays on a
thread. Neither runs on the event loop, and a fit never holds the daemon's GIL.

Worker processes are started with "spawn" (the daemon has threads, so fork would be unsafe) when the daemon
starts and each imports the fitting code once; a fit's input is a window of analysis frames (at most
self_calibration.WINDOW_S of them), its output an Outcome of plain values.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import time

from actseg.service.daemon import self_calibration as selfcal


def _worker_init() -> None:
    try:
        os.nice(19)          # the streams' engines come first; a fit takes the CPU they leave
    except OSError:
        pass
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import actseg.service.calibration  # noqa: F401  (imported once per worker, not per fit)


def _fit(args) -> selfcal.Outcome:
    return selfcal.run_calibration(*args)


def _warm() -> bool:
    return True


class CalibrationWorkers:
    def __init__(self, workers: int = 1):
        self.workers = int(workers)
        self._processes: cf.ProcessPoolExecutor | None = None
        self._thread: cf.ThreadPoolExecutor | None = None
        self._started: dict = {}     # future -> (session, index, monotonic start)

    def start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._processes = cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_worker_init)
        self._processes.submit(_warm)      # start the processes now, not at the first stream's fit
        self._thread = cf.ThreadPoolExecutor(1, thread_name_prefix="actseg-switch")

    def ensure_started(self) -> None:
        if self._processes is None:
            self.start()

    def fit(self, args, session=None, index: int = 0) -> cf.Future:
        if self._processes is None:
            self.start()
        try:
            future = self._processes.submit(_fit, args)
        except (cf.BrokenExecutor, RuntimeError):   # a worker died (OOM, kill): start afresh, once
            self._processes.shutdown(wait=False, cancel_futures=True)
            self._processes = None
            self.start()
            future = self._processes.submit(_fit, args)
        self._started[future] = (session, index, time.monotonic())
        future.add_done_callback(lambda f: self._started.pop(f, None))
        return future

    def prepare(self, fn) -> cf.Future:
        if self._thread is None:
            self.start()
        return self._thread.submit(fn)

    @staticmethod
    def outcome(future: cf.Future) -> selfcal.Outcome:
        """The fit's outcome; a worker that failed (died, raised) is a failed calibration, not a daemon error."""
        try:
            return future.result()
        except Exception as exc:
            return selfcal.Outcome("failed", {}, 0.0, f"calibration worker failed ({type(exc).__name__}); "
                                                      "the stream goes on with the settings in use")

    def overdue(self, timeout_s: float) -> list:
        """(session, index) of fits running longer than timeout_s (each reported once; the fit is abandoned)."""
        now = time.monotonic()
        late = [(f, v) for f, v in list(self._started.items()) if now - v[2] > timeout_s]
        for f, _ in late:
            self._started.pop(f, None)
            f.cancel()
        return [(v[0], v[1]) for _, v in late if v[0] is not None]

    def close(self) -> None:
        if self._processes is not None:
            self._processes.shutdown(wait=False, cancel_futures=True)
            self._processes = None
        if self._thread is not None:
            self._thread.shutdown(wait=False, cancel_futures=True)
            self._thread = None
