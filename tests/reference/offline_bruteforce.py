"""Brute-force reference for the offline tests: enumerate every segmentation of a short series (T <= 12, i.e.
at most 2^11 = 2048 of them) and compute the posterior quantities by direct summation."""
from __future__ import annotations

import itertools

import numpy as np
from scipy.special import gammaln, logsumexp


def all_segmentations(T):
    """Every boundary set (sorted tuple of frames in 1..T-1)."""
    gaps = range(1, T)
    for m in range(T):
        yield from itertools.combinations(gaps, m)


def segmentation_loglik(bounds, T, seg_loglik):
    """Sum of ``seg_loglik(c, e)`` (frames c..e inclusive) over the segments of ``bounds``."""
    edges = [0, *bounds, T]
    return sum(seg_loglik(edges[i], edges[i + 1] - 1) for i in range(len(edges) - 1))


def table_seg_loglik(S):
    Lmax = S.shape[1]

    def f(c, e):
        n = e - c + 1
        return S[c, n - 1] if n <= Lmax else -np.inf
    return f


def log_binom(n, k):
    return gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1)


def enumerate_posterior(T, seg_loglik, log_prior):
    """``segs, logpost, log_evidence``: every segmentation, its log posterior and log P(D), for a prior given
    as ``log_prior(bounds)``."""
    segs = list(all_segmentations(T))
    lj = np.array([segmentation_loglik(b, T, seg_loglik) + log_prior(b) for b in segs])
    Z = logsumexp(lj)
    return segs, lj - Z, Z


def binning_prior(T, M_max):
    def log_prior(b):
        M = len(b)
        if M > M_max:
            return -np.inf
        return -np.log(min(M_max, T - 1) + 1) - log_binom(T - 1, M)
    return log_prior


def renewal_prior(T, h):
    def log_prior(b):
        M = len(b)
        return M * np.log(h) + (T - 1 - M) * np.log1p(-h)
    return log_prior


def boundary_marginals(T, segs, logpost):
    p = np.zeros(T)
    for b, lp in zip(segs, logpost):
        for f in b:
            p[f] += np.exp(lp)
    return p


def segment_marginals(T, Lmax, segs, logpost):
    """``(T, Lmax)``: P(frames c..c+j are exactly one segment)."""
    P = np.zeros((T, Lmax))
    for b, lp in zip(segs, logpost):
        edges = [0, *b, T]
        for i in range(len(edges) - 1):
            n = edges[i + 1] - edges[i]
            if n <= Lmax:
                P[edges[i], n - 1] += np.exp(lp)
    return P


def evidence_by_count(T, M_max, segs, seg_loglik):
    """log P(D | M) for M = 0..M_max under the binning prior, and the MAP boundary set for every M."""
    out = np.full(M_max + 1, -np.inf)
    best = [None] * (M_max + 1)
    best_ll = np.full(M_max + 1, -np.inf)
    per_m = [[] for _ in range(M_max + 1)]
    for b in segs:
        if len(b) > M_max:
            continue
        ll = segmentation_loglik(b, T, seg_loglik)
        per_m[len(b)].append(ll)
        if ll > best_ll[len(b)]:
            best_ll[len(b)], best[len(b)] = ll, b
    for m in range(min(M_max, T - 1) + 1):
        out[m] = logsumexp(per_m[m]) - log_binom(T - 1, m)
    return out, best
