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

@njit(cache=True)
def binning_forward(S, max_boundaries):
    """Forward sum-product and max-product over (end, number of boundaries).

    Returns ``alpha, best, back`` of shape ``(T + 1, max_boundaries + 1)``:
    ``alpha[t, m]`` = log sum over segmentations of frames ``0 .. t-1`` with exactly ``m`` boundaries of the
    product of segment likelihoods; ``best[t, m]`` the same with max instead of sum; ``back[t, m]`` the length
    of the last segment of that best segmentation (0 where none exists).
    """
    T, Lmax = S.shape
    K = max_boundaries + 1
    alpha = np.full((T + 1, K), NEG_INF)
    best = np.full((T + 1, K), NEG_INF)
    back = np.zeros((T + 1, K), np.int32)
    mx = np.empty(K)
    acc = np.empty(K)
    for t in range(1, T + 1):
        if t <= Lmax:                      # m = 0: one segment 0 .. t-1
            alpha[t, 0] = S[0, t - 1]
            best[t, 0] = S[0, t - 1]
            back[t, 0] = t
        mtop = min(K - 1, t - 1)           # t frames carry at most t-1 boundaries
        if mtop < 1:
            continue
        jmax = min(Lmax, t - 1)            # last segment t-j .. t-1 leaves a non-empty prefix
        for m in range(1, mtop + 1):
            mx[m] = NEG_INF
        # pass 1: max over the band (for the shift) and the max-product recursion
        for j in range(1, jmax + 1):
            s = S[t - j, j - 1]
            if s == NEG_INF:
                continue
            a_row = alpha[t - j]
            b_row = best[t - j]
            for m in range(1, mtop + 1):
                v = a_row[m - 1] + s
                if v > mx[m]:
                    mx[m] = v
                w = b_row[m - 1] + s
                if w > best[t, m]:
                    best[t, m] = w
                    back[t, m] = j
        # pass 2: accumulate exp shifted by the max
        for m in range(1, mtop + 1):
            acc[m] = 0.0
            if mx[m] == NEG_INF:
                mx[m] = 0.0                # all terms -inf: acc stays 0 and log(0) = -inf below
        for j in range(1, jmax + 1):
            s = S[t - j, j - 1]
            if s == NEG_INF:
                continue
            a_row = alpha[t - j]
            for m in range(1, mtop + 1):
                acc[m] += np.exp(a_row[m - 1] + s - mx[m])
        for m in range(1, mtop + 1):
            alpha[t, m] = mx[m] + np.log(acc[m]) if acc[m] > 0.0 else NEG_INF
    return alpha, best, back


@njit(cache=True)
def binning_backward(S, log_weight):
    """Backward sum-product with the prior weight of the total boundary count folded in.

    ``log_weight[M]`` = log P(M) P({b} | M) for one placement of M boundaries (for the paper's prior
    ``-log(M_max + 1) - log C(T-1, M)``), M = 0 .. M_max. Returns ``R`` of shape ``(T + 1, M_max + 2)``:
    for a segment starting at frame ``t`` that is the ``n``-th boundary (n = 0 for t = 0),
    ``R[t, n]`` = log sum over segmentations of frames ``t .. T-1`` (k further boundaries) of the product of
    their segment likelihoods times ``weight[n + k]``. ``R[0, 0]`` is log P(D).
    """
    T, Lmax = S.shape
    K = log_weight.shape[0]
    R = np.full((T + 1, K + 1), NEG_INF)   # column K: more boundaries than allowed
    mx = np.empty(K)
    acc = np.empty(K)
    for t in range(T - 1, -1, -1):
        nlo = 0 if t == 0 else 1
        ntop = min(K - 1, t)               # boundaries at frames 1..t number at most t
        if t == 0:
            ntop = 0
        jmax = min(Lmax, T - t)
        for n in range(nlo, ntop + 1):
            mx[n] = NEG_INF
        for j in range(1, jmax + 1):
            s = S[t, j - 1]
            if s == NEG_INF:
                continue
            if t + j == T:                 # last segment: the count is complete
                for n in range(nlo, ntop + 1):
                    v = s + log_weight[n]
                    if v > mx[n]:
                        mx[n] = v
            else:
                r_row = R[t + j]
                for n in range(nlo, ntop + 1):
                    v = s + r_row[n + 1]
                    if v > mx[n]:
                        mx[n] = v
        for n in range(nlo, ntop + 1):
            acc[n] = 0.0
            if mx[n] == NEG_INF:
                mx[n] = 0.0
        for j in range(1, jmax + 1):
            s = S[t, j - 1]
            if s == NEG_INF:
                continue
            if t + j == T:
                for n in range(nlo, ntop + 1):
                    acc[n] += np.exp(s + log_weight[n] - mx[n])
            else:
                r_row = R[t + j]
                for n in range(nlo, ntop + 1):
                    acc[n] += np.exp(s + r_row[n + 1] - mx[n])
        for n in range(nlo, ntop + 1):
            R[t, n] = mx[n] + np.log(acc[n]) if acc[n] > 0.0 else NEG_INF
    return R


@njit(cache=True)
def binning_segment_logpost(S, alpha, R, log_weight, log_evidence):
    """``out[c, j]`` = log P(frames c .. c+j form one segment | D) under Bayesian binning (``-inf`` if never)."""
    T, Lmax = S.shape
    K = log_weight.shape[0]
    out = np.full((T, Lmax), NEG_INF)
    for c in range(T):
        jmax = min(Lmax, T - c)
        for j in range(1, jmax + 1):
            s = S[c, j - 1]
            if s == NEG_INF:
                continue
            end = c + j
            if c == 0:                     # first segment: 0 boundaries before it
                out[c, j - 1] = s + (log_weight[0] if end == T else R[end, 1]) - log_evidence
                continue
            # the segment starting at c is the n-th boundary: n-1 boundaries in 0..c-1
            ntop = min(K - 1, c)
            mx = NEG_INF
            for n in range(1, ntop + 1):
                v = alpha[c, n - 1] + (log_weight[n] if end == T else R[end, n + 1])
                if v > mx:
                    mx = v
            if mx == NEG_INF:
                continue
            acc = 0.0
            for n in range(1, ntop + 1):
                acc += np.exp(alpha[c, n - 1] + (log_weight[n] if end == T else R[end, n + 1]) - mx)
            out[c, j - 1] = s + mx + np.log(acc) - log_evidence
    return out


@njit(cache=True)
def binning_segment_logpost_at(S, alpha, R, log_weight, log_evidence, j):
    """``out[c]`` = log P(frames c .. c+j-1 form one segment | D) for one length ``j`` (one column of
    ``binning_segment_logpost``, in O(T * M_max))."""
    T, Lmax = S.shape
    K = log_weight.shape[0]
    out = np.full(T, NEG_INF)
    for c in range(T - j + 1):
        s = S[c, j - 1]
        if s == NEG_INF:
            continue
        end = c + j
        if c == 0:
            out[c] = s + (log_weight[0] if end == T else R[end, 1]) - log_evidence
            continue
        ntop = min(K - 1, c)
        mx = NEG_INF
        for n in range(1, ntop + 1):
            v = alpha[c, n - 1] + (log_weight[n] if end == T else R[end, n + 1])
            if v > mx:
                mx = v
        if mx == NEG_INF:
            continue
        acc = 0.0
        for n in range(1, ntop + 1):
            acc += np.exp(alpha[c, n - 1] + (log_weight[n] if end == T else R[end, n + 1]) - mx)
        out[c] = s + mx + np.log(acc) - log_evidence
    return out


@njit(cache=True)
def binning_sample(S, alpha, counts, uniforms):
    """Exact posterior samples given the boundary count of each sample.

    ``counts[i]`` is the number of boundaries of sample ``i`` (drawn from P(M | D) by the caller);
    ``uniforms[i, k]`` (k < max count) drives the k-th backward step. Backward sampling: the segment ending at
    ``t`` with ``m`` boundaries before it... starts at ``t - j`` with probability
    ``exp(alpha[t-j, m-1] + S[t-j, j-1] - alpha[t, m])``. Returns ``(n, max count)`` boundary frames in
    increasing order, padded with -1.
    """
    T, Lmax = S.shape
    n = counts.shape[0]
    width = max(1, counts.max()) if n > 0 else 1
    out = np.full((n, width), -1, np.int64)
    for i in range(n):
        t = T
        m = counts[i]
        k = 0
        while m > 0:
            u = uniforms[i, k]
            k += 1
            total = alpha[t, m]
            jmax = min(Lmax, t - 1)
            cum = 0.0
            chosen = 0
            for j in range(1, jmax + 1):
                s = S[t - j, j - 1]
                if s == NEG_INF:
                    continue
                v = alpha[t - j, m - 1]
                if v == NEG_INF:
                    continue
                chosen = j                 # the last feasible j absorbs rounding
                cum += np.exp(v + s - total)
                if cum > u:
                    break
            t -= chosen
            m -= 1
            out[i, m] = t
    return out


def backtrack_best(back, T, m):
    """Boundaries of the max-product segmentation of frames 0..T-1 with ``m`` boundaries (from ``back``)."""
    bounds = []
    t = T
    while m > 0:
        j = int(back[t, m])
        if j <= 0:
            raise ValueError("no feasible segmentation with that many boundaries")
        t -= j
        bounds.append(t)
        m -= 1
    return bounds[::-1]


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
