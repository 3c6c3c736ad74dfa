"""Many streams' frames through their online filters in one compiled call that holds no GIL.

The daemon runs a batch of messages from many streams. Calling each stream's kernel from Python costs a GIL
hand-off per message: the engine thread gives the GIL up for the kernel and must win it back from the event
loop's thread after every call, and while the loop thread runs Python that takes up to a switch interval
(5 ms). Here a whole batch (a "lane" of jobs) is one call: the engine thread takes the GIL twice per batch.

Each stream's arrays are registered once in a numba typed List (``LaneRegistry``; registering costs about a
quarter of a millisecond, most of it numba typing the handle, once per stream; building a typed List per batch
would cost ~30 us a stream). The per-batch inputs are flat
arrays: the jobs' frames one after another, a table of offsets with each job's (n, t), and its running
sums (service/kernels/lane_jobs.py), which ``prepare`` and ``OnlineSegmenter.lane_end`` read and write exactly
as ``_absorb`` does, so a lane gives the numbers ``run()`` gives, to the bit
(tests/service/online/test_online_lane.py).

A model takes part by setting ``lane_kernel`` and ``lane_handle`` (models/base.py); streams whose model does
not are run with ``run_finite()`` by ``LaneBatch`` too, in their order.
"""
from __future__ import annotations

import numba
import numpy as np

from ..kernels.lane_handles import append_handle, new_handles, set_handle
from ..kernels.lane_jobs import DONE, N, NOT_STARTED, Q0, Q1, RUNNING
from .segmenter import OnlineSegmenter


class _Kind:
    """The registered handles of one lane kernel: a typed List with reusable slots, changed only through the
    cached functions of kernels/lane_handles.py (typed.List's own methods would compile at every start)."""

    def __init__(self, kernel, first: tuple):
        self.kernel = kernel
        # a freed slot must not keep a closed stream's arrays alive: it holds empty arrays of the same types
        self.placeholder = tuple(np.empty((0,) * a.ndim, dtype=a.dtype) if isinstance(a, np.ndarray) else a
                                 for a in first)
        self.item_type = numba.typeof(self.placeholder)     # the List's item type (from its first item)
        self.handles = new_handles(self.placeholder)
        self.size = 1                    # slots in `handles` (slot 0 starts free)
        self.free: list[int] = [0]


class LaneRegistry:
    """Per segmenter: its slot in its kernel's typed List (registered on first use, again after a grow). An
    entry holds the segmenter, so its id stays its own until release()."""

    def __init__(self):
        self._kinds: dict = {}
        self._slots: dict = {}     # id(segmenter) -> (segmenter, kind, slot, lane_key)

    def slot(self, seg: OnlineSegmenter):
        """(kind, slot) for this segmenter, or None when its model has no lane kernel (it runs with
        run_finite())."""
        entry = self._slots.get(id(seg))
        if entry is not None and entry[3] == seg.lane_key:
            return entry[1], entry[2]
        kernel = seg.lane_kernel
        if kernel is None:
            return None
        handle = seg.lane_handle()
        kind = self._kinds.get(kernel)
        if kind is None:
            kind = self._kinds[kernel] = _Kind(kernel, handle)
        if numba.typeof(handle) != kind.item_type:     # e.g. another array layout: it runs with run_finite()
            self.release(seg)
            return None
        if entry is not None:
            slot = entry[2]                      # re-registered after a grow: same slot, new arrays
        elif kind.free:
            slot = kind.free.pop()
        else:
            slot = kind.size
            append_handle(kind.handles, kind.placeholder)
            kind.size += 1
        set_handle(kind.handles, slot, handle)
        self._slots[id(seg)] = (seg, kind, slot, seg.lane_key)
        return kind, slot

    def release(self, seg: OnlineSegmenter) -> None:
        entry = self._slots.pop(id(seg), None)
        if entry is not None:
            _seg, kind, slot, _key = entry
            set_handle(kind.handles, slot, kind.placeholder)
            kind.free.append(slot)

    def __len__(self) -> int:
        return len(self._slots)


class LaneBatch:
    """Frames of many streams: ``add`` and ``prepare`` on the loop thread, ``run`` on an engine thread (for a
    kernel's jobs one compiled call without the GIL; the GIL only to enter and leave it), ``finish`` back on the
    loop thread. Then ``results[k]`` is job k's q block (T, D+1) or the exception that stopped it.

    The jobs of one stream are added in their order, and prepare() reads each stream's (n, t): no other batch
    with the same streams may be running, or waiting to be finished, when it is called.
    """

    def __init__(self, registry: LaneRegistry):
        self.registry = registry
        self.jobs: list = []       # (segmenter, X, (kind, slot) or None)
        self.results: list = []
        self._calls: list = []     # (kind, its jobs' indices, then the kernel's inputs)
        self._failures: dict = {}  # id(a call's job table) -> the exception its kernel raised
        self.owners: list | None = None   # the caller's own record of each job (the daemon: its messages)
        self.seconds = 0.0                # the caller's measure of run()

    def add(self, seg: OnlineSegmenter, X: np.ndarray) -> None:
        """X: float64, C-contiguous (T, dims), finite or NaN for missing rows (the engine's check is done)."""
        self.jobs.append((seg, X, self.registry.slot(seg)))

    def __len__(self) -> int:
        return len(self.jobs)

    def prepare(self) -> None:
        """One kernel call per kind of model, over its jobs in order (a stream's jobs all go to the same call:
        streams are independent, so the calls and the jobs without a kernel may run in any order)."""
        self.results = [None] * len(self.jobs)
        by_kind: dict = {}
        for k, (_seg, _X, where) in enumerate(self.jobs):
            if where is not None:
                by_kind.setdefault(where[0], []).append(k)
        self._calls = [self._inputs(kind, ks) for kind, ks in by_kind.items()]

    def _inputs(self, kind: _Kind, ks: list) -> tuple:
        """The call's tables (lane_jobs.py), built as Python lists and converted once: numpy's per-element
        writes would cost more than the rest of a small batch's bookkeeping."""
        rows, sums, blocks = [], [], []
        last: dict = {}
        x = q = 0
        for r, k in enumerate(ks):
            seg, X, where = self.jobs[k]
            x_end = x + X.size
            q_end = q + X.shape[0] * (seg.lag + 1)
            p = last.get(id(seg), -1)
            if p < 0:
                rows.append((where[1], -1, x, x_end, q, q_end, seg.n, seg.t, NOT_STARTED))
                sums.append((seg.log_evidence, seg.pruned_mass, 0.0))
            else:                        # the kernel continues from job p's state (lane_jobs.py)
                rows.append((where[1], p, x, x_end, q, q_end, 0, 0, NOT_STARTED))
                sums.append((0.0, 0.0, 0.0))
            last[id(seg)] = r
            blocks.append(X.reshape(-1))
            x, q = x_end, q_end
        Xflat = np.concatenate(blocks) if len(blocks) > 1 else blocks[0]
        return kind, ks, np.array(rows, dtype=np.int64), Xflat, np.empty(q), np.array(sums, dtype=np.float64)

    def run(self) -> None:
        """The engine work (on an engine thread)."""
        results = self.results
        for kind, ks, jobs, Xflat, Qflat, totals in self._calls:
            try:
                kind.kernel(kind.handles, jobs, Xflat, Qflat, totals)
            except Exception as exc:     # finish() tells the job it stopped in from those it did or never reached
                self._failures[id(jobs)] = exc
        failed: dict = {}     # id(segmenter) -> its failing job
        for k, (seg, X, where) in enumerate(self.jobs):
            if where is None:
                if id(seg) in failed:
                    results[k] = results[failed[id(seg)]]
                    continue
                try:
                    results[k] = seg.run_finite(X)
                except Exception as exc:   # its stream's state may be corrupt: the caller ends the stream
                    results[k] = exc
                    failed[id(seg)] = k

    def finish(self) -> None:
        """Hand the kernels' results back to the segmenters (on the loop thread, after run). When a kernel raised,
        only the stream of the job it stopped in fails: the jobs before it are complete, and the jobs it never
        reached run here with run_finite() (their streams' state is where the call found it)."""
        results = self.results
        for _kind, ks, jobs, _Xflat, Qflat, totals in self._calls:
            failure = self._failures.get(id(jobs))
            failed: set = set()
            for k, row, sums in zip(ks, jobs.tolist(), totals.tolist()):
                if isinstance(results[k], Exception):
                    continue
                seg, X, _where = self.jobs[k]
                try:
                    if row[DONE] == RUNNING:
                        failed.add(id(seg))
                        results[k] = failure
                    elif row[DONE] == NOT_STARTED:
                        results[k] = failure if id(seg) in failed else seg.run_finite(X)
                    else:
                        Q = Qflat[row[Q0]:row[Q1]].reshape(X.shape[0], seg.lag + 1)
                        seg.lane_end(row[N], row[DONE], sums[0], sums[1], sums[2], X, Q)
                        results[k] = Q
                except Exception as exc:
                    failed.add(id(seg))
                    results[k] = exc
        self._calls = []
        self._failures = {}
