"""The compiled bookkeeping every model's lane kernel shares (see lane.py for the whole picture).

A lane call runs jobs j = 0..m-1 in order. Its inputs, built by lane.LaneBatch.prepare:
    index[j]   the stream's slot in the kernel's typed List of handles
    prev[j]    the call's previous job of the same stream, or -1 (then nt[j] holds the stream's own state)
    Xflat      every job's frames, one after another; job j's are Xflat[xoff[j]:xoff[j+1]] (rows of L values)
    Qflat      room for q; job j's block is Qflat[qoff[j]:qoff[j+1]] (rows of D+1)
    nt[j]      before: (n, t, 0) of the stream; after: (n after the job, t before it, frames done); n = -1 for a
               job that did not run because an earlier job of its stream stopped early (unbounded slots full)
    totals[j]  running sums as for gw_filter_block: log evidence, pruned mass (carried from job to job of a
               stream) and missing frames (per job)
"""
from __future__ import annotations

from numba import njit


@njit(cache=True, inline="always")
def lane_job_start(j, prev, nt, totals, xoff, L):
    """(n, t, run?) for job j, continuing from the call's previous job of the same stream."""
    p = prev[j]
    if p < 0:
        nt[j, 2] = 0
        return nt[j, 0], nt[j, 1], True
    frames_p = (xoff[p + 1] - xoff[p]) // L
    if nt[p, 0] < 0 or nt[p, 2] < frames_p:     # the stream's state is not where this job starts
        nt[j, 0] = -1
        nt[j, 1] = 0
        nt[j, 2] = 0
        return 0, 0, False
    nt[j, 1] = nt[p, 1] + nt[p, 2]
    nt[j, 2] = 0
    totals[j, 0] = totals[p, 0]
    totals[j, 1] = totals[p, 1]
    totals[j, 2] = 0.0
    return nt[p, 0], nt[j, 1], True
