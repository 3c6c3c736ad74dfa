"""The compiled bookkeeping every model's lane kernel shares (see lane.py for the whole picture).

A lane call runs jobs j = 0..m-1 in order. Its inputs, built by lane.LaneBatch.prepare:
    jobs[j]    int64 row: SLOT, PREV, X0, X1, Q0, Q1, N, T, DONE (the column names below)
               SLOT       the stream's slot in the kernel's typed List of handles
               PREV       the call's previous job of the same stream, or -1 (then N, T hold the stream's state)
               X0, X1     the job's frames are Xflat[X0:X1] (rows of L values)
               Q0, Q1     its q block is Qflat[Q0:Q1] (rows of D+1)
               N, T, DONE before: the stream's (n, t) and DONE = NOT_STARTED; after: n after the job, t before
                          it, frames done; N = -1 for a job that did not run because an earlier job of its
                          stream stopped early (unbounded slots full). A job that raised is left RUNNING, the
                          jobs after it NOT_STARTED: the caller knows exactly which streams a failure touched.
    totals[j]  running sums as for gw_filter_block: log evidence, pruned mass (carried from job to job of a
               stream) and missing frames (per job)
"""
from __future__ import annotations

from numba import njit

SLOT, PREV, X0, X1, Q0, Q1, N, T, DONE = range(9)
NOT_STARTED, RUNNING = -1, -2      # DONE of a job the call never reached, of the job it stopped in


@njit(cache=True, inline="always")
def lane_job_start(j, jobs, totals, L):
    """(n, t, run?) for job j, continuing from the call's previous job of the same stream."""
    p = jobs[j, PREV]
    if p < 0:
        jobs[j, DONE] = RUNNING    # until the kernel writes the frames done
        return jobs[j, N], jobs[j, T], True
    frames_p = (jobs[p, X1] - jobs[p, X0]) // L
    if jobs[p, N] < 0 or jobs[p, DONE] < frames_p:     # the stream's state is not where this job starts
        jobs[j, N] = -1
        jobs[j, T] = 0
        jobs[j, DONE] = 0
        return 0, 0, False
    jobs[j, T] = jobs[p, T] + jobs[p, DONE]
    jobs[j, DONE] = RUNNING
    totals[j, 0] = totals[p, 0]
    totals[j, 1] = totals[p, 1]
    totals[j, 2] = 0.0
    return jobs[p, N], jobs[j, T], True
