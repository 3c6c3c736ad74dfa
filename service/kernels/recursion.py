"""Compiled kernels of the run-length filter that do not depend on the observation model.

Hypothesis j (slot j, 0 <= j < n) says "the running segment started runlen[j] frames ago"; logw[j] is its
normalised log posterior probability. Slot n is the new hypothesis "frame t starts a segment".
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


# exp(x) is exactly 0.0 in double precision for x < -745.14, but glibc's exp takes a slow path for every such
# underflow (it sets errno), and improbable hypotheses (log weights of -1000 and below) are common. _exp gives the
# same value without the call.
_EXP_ZERO_BELOW = -746.0


@njit(cache=True, inline="always")
def _exp(x):
    return 0.0 if x < _EXP_ZERO_BELOW else math.exp(x)   # (NaN still goes to exp: it must show)


@njit(cache=True)
def _logsumexp(a, n):
    m = -math.inf
    for j in range(n):
        if a[j] > m:
            m = a[j]
    if m == -math.inf:
        return m
    acc = 0.0
    for j in range(n):
        acc += _exp(a[j] - m)
    return m + math.log(acc)


@njit(cache=True)
def reweight(logw, runlen, n, logpred, log_h, log_1mh):
    """One filtering step over the run length (Fearnhead & Liu 2007; Adams & MacKay 2007), in log space.

    Before: logw[:n] = log P(r_{t-1} = runlen | x_0..x_{t-1}); logpred[:n+1] = log p(x_t | hypothesis), with
    logpred[n] the predictive under the prior (a segment starting at t). After: logw[:n+1] = log
    P(r_t | x_0..x_t), runlen advanced, slot n holding run length 0. Returns log p(x_t | x_0..x_{t-1}).
    """
    last = log_h.shape[0] - 1
    if n == 0:
        log_change = 0.0            # frame 0 starts a segment with certainty
    elif last == 0:
        log_change = log_h[0]       # constant hazard: sum_j w_j h = h, the weights being normalised
    else:
        m = -math.inf
        for j in range(n):
            r = runlen[j] if runlen[j] < last else last
            term = logw[j] + log_h[r]
            if term > m:
                m = term
        if m == -math.inf:
            log_change = -math.inf  # e.g. every running segment is shorter than a minimum duration
        else:
            acc = 0.0
            for j in range(n):
                r = runlen[j] if runlen[j] < last else last
                acc += _exp(logw[j] + log_h[r] - m)
            log_change = m + math.log(acc)
    for j in range(n):
        r = runlen[j] if runlen[j] < last else last
        logw[j] += log_1mh[r] + logpred[j]
        runlen[j] += 1
    logw[n] = log_change + logpred[n]
    runlen[n] = 0
    log_z = _logsumexp(logw, n + 1)
    for j in range(n + 1):
        logw[j] -= log_z
    return log_z


@njit(cache=True, inline="always")
def _remove(logw, runlen, n, j, moves, n_moves):
    """Drop slot j of 0..n-1 by moving the last slot into it; records the move; returns the moves so far."""
    last = n - 1
    if j != last:
        logw[j] = logw[last]
        runlen[j] = runlen[last]
        moves[n_moves, 0] = last
        moves[n_moves, 1] = j
        n_moves += 1
    return n_moves


@njit(cache=True)
def prune(logw, runlen, n, max_keep, log_threshold, moves):
    """Bound the hypotheses: drop those below ``log_threshold`` (never the most probable), then the least
    probable until at most ``max_keep`` remain; keep slots compact by moving the last slot into each hole.

    Writes (src, dst) slot moves for the model's statistics into ``moves`` and returns
    (new n, number of moves, probability mass dropped). The survivors are renormalised.
    """
    n_moves = 0
    dropped = 0.0
    best = 0
    for j in range(n):
        if logw[j] > logw[best]:
            best = j
    j = 0
    while j < n:
        if logw[j] < log_threshold and j != best:
            dropped += _exp(logw[j])
            if best == n - 1:
                best = j      # the most probable slot is about to move into j
            n_moves = _remove(logw, runlen, n, j, moves, n_moves)
            n -= 1
        else:
            j += 1
    while n > max_keep:
        worst = 0
        for k in range(n):
            if logw[k] < logw[worst]:
                worst = k
        dropped += _exp(logw[worst])
        n_moves = _remove(logw, runlen, n, worst, moves, n_moves)
        n -= 1
    if dropped > 0.0:
        # the survivors held 1 - dropped of the (normalised) mass
        log_keep = math.log1p(-dropped) if dropped < 0.5 else _logsumexp(logw, n)
        for k in range(n):
            logw[k] -= log_keep
    return n, n_moves, dropped


@njit(cache=True)
def lag_step(logw, runlen, n, t, log_h, ring, out):
    """Bounded-lag boundary probabilities q_t(d) = P(frame t-d starts a segment | x_0..x_t), d = 0..D.

    Given a boundary at c the past before c is independent of the data from c on (the renewal property), so
    with the run length r_t = r < d,  P(boundary at t-d | r_t = r, x_0..x_t) = u_s(d-r-1),  s = t-r-1, where
        u_s(d') = P(frame s-d' starts a segment | x_0..x_s, frame s+1 starts a segment).
    Hence  q_t(d) = P(r_t = d) + sum_{r<d} P(r_t = r) u_{t-r-1}(d-r-1),
    and u_t obeys the same recursion with P(r_t = r) replaced by P(r_t = r) H(r) / sum_r' P(r_t = r') H(r')
    (H the hazard by run length). For a constant hazard u_t = q_t (docs/algorithms.md).
    ``ring`` (D x (D+1)) keeps u of the last D frames (row s mod D). O(D^2) a frame, plus O(n) for a
    duration-dependent hazard.
    """
    D = out.shape[0] - 1
    last = log_h.shape[0] - 1
    pr = np.zeros(D + 1)
    for j in range(n):
        r = runlen[j]
        if r <= D:
            pr[r] += _exp(logw[j])
    top = D if D < t else t
    for d in range(D + 1):
        out[d] = pr[d] if d <= top else 0.0
    # out[d] = pr[d] + sum_{r<d} pr[r] u_{t-r-1}(d-r-1), the terms added in increasing r for every d (r outer:
    # one ring row per r, and no integer modulo in the inner loop; the same additions in the same order)
    for r in range(top):
        p = pr[r]
        if p == 0.0:
            continue      # adds exactly nothing (u is in [0, 1])
        u_row = ring[(t - r - 1) % D]
        for d in range(r + 1, top + 1):
            out[d] += p * u_row[d - r - 1]
    for d in range(top + 1):
        if not out[d] < 1.0:
            out[d] = 1.0   # a probability: rounding can leave it an ulp above 1
    if D == 0:
        return
    row = t % D
    if last == 0:
        for d in range(D + 1):
            ring[row, d] = out[d]
        return
    # duration-dependent hazard: weights P(r_t = r) H(r), normalised over every hypothesis
    z = 0.0
    for j in range(n):
        r = runlen[j] if runlen[j] < last else last
        z += _exp(logw[j] + log_h[r])
    ph = np.zeros(D + 1)
    if z > 0.0:
        for r in range(D + 1):
            rr = r if r < last else last
            ph[r] = pr[r] * _exp(log_h[rr]) / z
    u = np.zeros(D + 1)   # computed aside: with r = D-1 the recursion reads the row it replaces
    for d in range(top + 1):
        u[d] = ph[d]
    for r in range(top):  # as for out above
        p = ph[r]
        if p == 0.0:
            continue
        u_row = ring[(t - r - 1) % D]
        for d in range(r + 1, top + 1):
            u[d] += p * u_row[d - r - 1]
    for d in range(D + 1):
        ring[row, d] = u[d]
