"""Sum-product and max-product recursions over segmentations, as functions of a segment log-likelihood table.

Every routine here sees the data only through ``S``, the observation model's ``segment_loglik_table``:
``S[c, j] = log p(x_c .. x_{c+j})`` (one segment of ``j + 1`` frames starting at frame ``c``), shape
``(T, Lmax)``, ``-inf`` where ``c + j >= T``. Segments longer than ``Lmax`` frames are impossible (their
likelihood term is zero), which bands every recursion to ``Lmax`` and costs O(T * Lmax) per boundary count.

Frames are ``0 .. T-1``; a boundary at ``b`` (1 <= b <= T-1) means frame ``b`` starts a segment; frame 0 always
starts the first one. A segmentation with ``m`` boundaries has ``m + 1`` segments.

Layouts are chosen so the innermost loop runs over the boundary count with unit stride (``alpha[t, :]``), which
keeps the O(M_max * T * Lmax) passes of Bayesian binning compiled, cache-friendly and free of temporaries: we
never hold an M_max x T x Lmax array (at T=4800, Lmax=240, M_max=100 that would be 920 MB).

Log-sum-exp over the band is done in two passes per (t, all m): a max pass, then an exp-accumulate pass shifted
by that max, so nothing under- or overflows however different the counts' evidences are.
"""
from __future__ import annotations

import numpy as np
from numba import njit

NEG_INF = -np.inf


# --------------------------------------------------------------------------------------------------------------
# Bayesian binning (the paper's prior: a fixed number of boundaries, placements equally likely)
# --------------------------------------------------------------------------------------------------------------
# Renewal prior (segments end after each frame with a hazard depending on the segment's length so far)
# --------------------------------------------------------------------------------------------------------------
# The prior enters as two tables indexed by segment length j = 1..Lmax (index 0 unused):
#   log_end[j]  = log P(a segment has exactly j frames and the next frame starts a new one)
#               = sum_{r<j-1} log(1 - H[r]) + log H[j-1]
#   log_surv[j] = log P(a segment lasts at least j frames) = sum_{r<j-1} log(1 - H[r])   (the last segment)
# For a constant hazard h: log_end[j] = (j-1) log(1-h) + log h, log_surv[j] = (j-1) log(1-h).

@njit(cache=True)
def renewal_forward(S, log_end, log_surv):
    """``F[t]`` = log P(x_0 .. x_{t-1}, frame t starts a segment), t = 0..T-1 (F[0] = 0), and
    ``F[T]`` = log P(D) (the last segment just survives to the end). Also the max-product ``G`` and its
    back-pointer (the length of the segment ending at frame t-1)."""
    T, Lmax = S.shape
    F = np.full(T + 1, NEG_INF)
    G = np.full(T + 1, NEG_INF)
    back = np.zeros(T + 1, np.int32)
    F[0] = 0.0
    G[0] = 0.0
    for t in range(1, T + 1):
        prior = log_surv if t == T else log_end
        jmax = min(Lmax, t)
        mx = NEG_INF
        for j in range(1, jmax + 1):
            s = S[t - j, j - 1]
            if s == NEG_INF:
                continue
            v = F[t - j] + s + prior[j]
            if v > mx:
                mx = v
            w = G[t - j] + s + prior[j]
            if w > G[t]:
                G[t] = w
                back[t] = j
        if mx == NEG_INF:
            continue
        acc = 0.0
        for j in range(1, jmax + 1):
            s = S[t - j, j - 1]
            if s == NEG_INF:
                continue
            acc += np.exp(F[t - j] + s + prior[j] - mx)
        F[t] = mx + np.log(acc)
    return F, G, back


@njit(cache=True)
def renewal_backward(S, log_end, log_surv):
    """``Bk[t]`` = log P(x_t .. x_{T-1} | frame t starts a segment), t = 0..T-1; ``Bk[0]`` = log P(D)."""
    T, Lmax = S.shape
    Bk = np.full(T + 1, NEG_INF)
    Bk[T] = 0.0
    for t in range(T - 1, -1, -1):
        jmax = min(Lmax, T - t)
        mx = NEG_INF
        for j in range(1, jmax + 1):
            s = S[t, j - 1]
            if s == NEG_INF:
                continue
            v = s + (log_surv[j] if t + j == T else log_end[j] + Bk[t + j])
            if v > mx:
                mx = v
        if mx == NEG_INF:
            continue
        acc = 0.0
        for j in range(1, jmax + 1):
            s = S[t, j - 1]
            if s == NEG_INF:
                continue
            acc += np.exp(s + (log_surv[j] if t + j == T else log_end[j] + Bk[t + j]) - mx)
        Bk[t] = mx + np.log(acc)
    return Bk


@njit(cache=True)
def renewal_sample(S, F, log_end, log_surv, seed, n):
    """Exact posterior samples by backward sampling on ``F``: the segment ending at frame t-1 starts at t-j with
    probability exp(F[t-j] + S[t-j, j-1] + prior[j] - F[t]). Returns a flat array of boundary frames and the
    offsets of each sample in it (sample i is ``flat[offsets[i]:offsets[i+1]]``, increasing)."""
    np.random.seed(seed)
    T, Lmax = S.shape
    offsets = np.zeros(n + 1, np.int64)
    cap = max(16, 2 * n)
    flat = np.empty(cap, np.int64)
    buf = np.empty(T, np.int64)
    for i in range(n):
        t = T
        k = 0
        while t > 0:
            u = np.random.random()
            prior = log_surv if t == T else log_end
            total = F[t]
            jmax = min(Lmax, t)
            cum = 0.0
            chosen = 0
            for j in range(1, jmax + 1):
                s = S[t - j, j - 1]
                if s == NEG_INF or F[t - j] == NEG_INF:
                    continue
                chosen = j                 # the last feasible j absorbs rounding
                cum += np.exp(F[t - j] + s + prior[j] - total)
                if cum > u:
                    break
            t -= chosen
            if t > 0:
                buf[k] = t
                k += 1
        while offsets[i] + k > cap:
            cap *= 2
            grown = np.empty(cap, np.int64)
            grown[:offsets[i]] = flat[:offsets[i]]
            flat = grown
        for q in range(k):
            flat[offsets[i] + q] = buf[k - 1 - q]
        offsets[i + 1] = offsets[i] + k
    return flat[:offsets[n]].copy(), offsets


def backtrack_renewal(back, T):
    """Boundaries of the max-product (MAP) segmentation under the renewal prior."""
    bounds = []
    t = T
    while t > 0:
        j = int(back[t])
        if j <= 0:
            raise ValueError("no feasible segmentation")
        t -= j
        if t > 0:
            bounds.append(t)
    return bounds[::-1]
