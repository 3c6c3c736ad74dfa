"""Where self-calibration work runs: worker processes at the lowest CPU priority (SCHED_IDLE), never the event loop.

Two kinds of job, both plain functions of plain values (arrays, dicts, numbers):
  fit     a calibration window -> an Outcome (self_calibration.run_calibration)
  replay  the calibrated settings and the stream's recent analysis frames -> the new filter's state, which the
          daemon turns back into a segmenter (OnlineSegmenter.from_state: the same numbers as running it there)
Worker processes are started with "spawn" (the daemon has threads, so fork would be unsafe) with the first
self-calibrating stream, and each imports the fitting code once. A worker exits when the daemon that started it
is gone (even after kill -9), and a fit that outlives its timeout is stopped by restarting the workers; the jobs
that were waiting are submitted again.
"""
from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import os
import threading
import time

from actseg.service.stream import self_calibration as selfcal
from actseg.service.stream.session import replay_filter

PARENT_CHECK_S = 1.0


def _exit_with_parent(parent: int) -> None:
    while True:
        time.sleep(PARENT_CHECK_S)
        if os.getppid() != parent:
            os._exit(0)


def _worker_init(parent: int) -> None:
    # the streams' engines come first: SCHED_IDLE runs a worker only on CPU time nothing else wants (nice 19
    # still takes a share of a busy core), nice 19 where the policy is not available
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        try:
            os.nice(19)
        except OSError:
            pass
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()


def _fit(args) -> selfcal.Outcome:
    return selfcal.run_calibration(*args)


def _replay(engine_settings: dict, rows) -> dict:
    return replay_filter(engine_settings, rows).get_state()


def _warm() -> bool:
    return True


class CalibrationWorkers:
    def __init__(self, workers: int = 1):
        self.workers = int(workers)
        self._processes: cf.ProcessPoolExecutor | None = None
        # our future -> [fn, args, owner, when it got a worker (None while it waits), the pool's future], in the
        # order submitted: the first `workers` of them are the ones running
        self._jobs: dict = {}
        self._lock = threading.Lock()   # _jobs is read by the pool's thread (relay) and the event loop

    def start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._processes = cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_worker_init,
                                                 initargs=(os.getpid(),))
        self._processes.submit(_warm)      # start the processes now, not at the first stream's fit

    def ensure_started(self) -> None:
        if self._processes is None:
            self.start()

    def _submit(self, ours: cf.Future, fn, args, owner) -> None:
        self.ensure_started()
        try:
            inner = self._processes.submit(fn, *args)
        except (cf.BrokenExecutor, RuntimeError):   # a worker died (OOM, kill): start afresh, once
            self._restart()
            inner = self._processes.submit(fn, *args)
        with self._lock:
            self._jobs[ours] = [fn, args, owner, None, inner]
            self._clock_running()

        def relay(f, ours=ours):
            with self._lock:
                job = self._jobs.get(ours)
                if job is None or job[4] is not f or f.cancelled():
                    return                # abandoned (timed out) or resubmitted after a restart
                del self._jobs[ours]
                self._clock_running()
            exc = f.exception()
            if exc is not None:
                ours.set_exception(exc)
            else:
                ours.set_result(f.result())
        inner.add_done_callback(relay)

    def _clock_running(self) -> None:
        """Start the clock of the jobs that now have a worker (a job's timeout counts from then)."""
        now = time.monotonic()
        for job in list(self._jobs.values())[:self.workers]:
            if job[3] is None:
                job[3] = now

    def fit(self, args, owner=None) -> cf.Future:
        """A calibration fit (``run_calibration(*args)``); the future's result is its Outcome."""
        ours: cf.Future = cf.Future()
        self._submit(ours, _fit, (args,), owner)
        return ours

    def replay(self, engine_settings: dict, rows, owner=None) -> cf.Future:
        """The state of a filter with these settings after ``rows`` (a switch's replay of the history)."""
        ours: cf.Future = cf.Future()
        self._submit(ours, _replay, (engine_settings, rows), owner)
        return ours

    @staticmethod
    def outcome(future: cf.Future) -> selfcal.Outcome:
        """The fit's outcome; a worker that failed (died, raised) is a failed calibration, not a daemon error."""
        try:
            return future.result()
        except TimeoutError as exc:
            return selfcal.Outcome("failed", {}, 0.0, f"calibration timed out ({exc}); the stream goes on with "
                                                      "the settings in use")
        except Exception as exc:
            return selfcal.Outcome("failed", {}, 0.0, f"calibration worker failed ({type(exc).__name__}); "
                                                      "the stream goes on with the settings in use")

    def overdue(self, timeout_s: float) -> list:
        """Owners of the jobs running longer than timeout_s. They are abandoned (their futures fail with
        TimeoutError), the workers are restarted to stop them, and every other waiting job is submitted again."""
        now = time.monotonic()
        with self._lock:
            late = [(ours, self._jobs.pop(ours)[2]) for ours, job in list(self._jobs.items())
                    if job[3] is not None and now - job[3] > timeout_s]
        if not late:
            return []
        owners = []
        for ours, owner in late:
            owners.append(owner)
            ours.set_exception(TimeoutError(f"no answer within {timeout_s:g} s"))
        self._restart()
        return owners

    def _restart(self) -> None:
        old, self._processes = self._processes, None
        if old is not None:
            for p in list(getattr(old, "_processes", {}).values()):   # stop a fit that would not end
                p.terminate()
            old.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            waiting, self._jobs = self._jobs, {}
        self.start()
        for ours, (fn, args, owner, _started, _inner) in waiting.items():
            self._submit(ours, fn, args, owner)

    def close(self) -> None:
        if self._processes is not None:
            for p in list(getattr(self._processes, "_processes", {}).values()):
                p.terminate()
            self._processes.shutdown(wait=False, cancel_futures=True)
            self._processes = None
        for ours in list(self._jobs):
            ours.cancel()
        self._jobs = {}
