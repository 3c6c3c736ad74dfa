"""Engine threads: the frames of one drain, run on every core, each stream on exactly one thread.

The pipeline task receives a batch of messages and admits them (StreamSession.admit); the batch's frames are
grouped by stream and the streams spread over `workers` lanes. Each lane is a LaneBatch
(service/online/lane.py): ONE compiled call that runs all its streams' frames and holds no GIL. The pipeline
thread runs lane 0 itself, helper threads the others, and the task waits until every lane is done
(fork-join); then it publishes (StreamSession.finish). A helper takes the GIL twice per batch (to enter and to
leave its call), not per message: per message, it would wait for the pipeline thread's Python each time.
Nothing else changes hands: sockets, metrics, sessions and replies stay on the event-loop thread, a
stream's messages run in arrival order in one lane, and no two threads ever touch the same stream. A drain
that holds one stream only (a lightly loaded daemon) runs inline with no hand-off at all.
"""
from __future__ import annotations

import os
import queue
import threading
from typing import Callable, Sequence


def available_cpus() -> int:
    """CPUs this process may run on (its affinity mask; a container's cpuset), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):   # not Linux
        return max(1, os.cpu_count() or 1)


def resolve_workers(configured: int) -> int:
    """[engine] workers: 0 means one lane per available CPU."""
    return configured if configured > 0 else available_cpus()


def spread(groups: Sequence[list], lanes: int) -> list[list]:
    """Assign groups (one stream's work each, kept whole and in order) to at most `lanes` lanes, largest first,
    each to the lane with the least work so far (longest-processing-time rule). Returns the non-empty lanes."""
    lanes = max(1, min(lanes, len(groups)))
    if lanes == 1:
        return [[item for group in groups for item in group]]
    out: list[list] = [[] for _ in range(lanes)]
    load = [0] * lanes
    for group in sorted(groups, key=len, reverse=True):
        k = load.index(min(load))
        out[k].extend(group)
        load[k] += len(group)
    return [lane for lane in out if lane]


class EnginePool:
    """`workers - 1` helper threads; `run_lanes` runs lane 0 on the calling thread and the rest on helpers."""

    def __init__(self, workers: int, name: str = "actseg-engine"):
        self.workers = max(1, int(workers))
        self._jobs: list[queue.SimpleQueue] = []
        self._done: queue.SimpleQueue = queue.SimpleQueue()
        self._threads: list[threading.Thread] = []
        for i in range(1, self.workers):
            jobs: queue.SimpleQueue = queue.SimpleQueue()
            thread = threading.Thread(target=self._serve, args=(jobs,), name=f"{name}-{i}", daemon=True)
            thread.start()
            self._jobs.append(jobs)
            self._threads.append(thread)

    def _serve(self, jobs: queue.SimpleQueue) -> None:
        while True:
            job = jobs.get()
            if job is None:
                return
            fn, lane = job
            try:
                fn(lane)
                self._done.put(None)
            except BaseException as exc:   # handed back to the caller, which re-raises it on its own thread
                self._done.put(exc)

    def run_lanes(self, fn: Callable[[list], None], lanes: list[list]) -> None:
        """fn(lane) for every lane, concurrently; returns when all are done (re-raising the first failure)."""
        if not lanes:
            return
        helpers = lanes[1:self.workers]
        for jobs, lane in zip(self._jobs, helpers):
            jobs.put((fn, lane))
        failure = None
        try:
            fn(lanes[0])
            for lane in lanes[self.workers:]:   # more lanes than threads: the caller runs the rest
                fn(lane)
        except BaseException as exc:
            failure = exc
        for _ in helpers:                       # always collect every helper: none may outlive this call
            exc = self._done.get()
            failure = failure or exc
        if failure is not None:
            raise failure

    def close(self) -> None:
        for jobs in self._jobs:
            jobs.put(None)
        for thread in self._threads:
            thread.join(timeout=5)
        self._jobs, self._threads = [], []
