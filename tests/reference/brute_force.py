"""Brute-force references: enumerate every segmentation of a tiny input (2^(T-1) of them).

Nothing here shares code with the engine's recursions except each model's closed-form ``segment_loglik``.
"""
from __future__ import annotations

import itertools
import math

import numpy as np


def segmentations(T: int):
    """Every tuple of boundaries (frames that start a segment, frame 0 excluded) of frames 0..T-1."""
    gaps = range(1, T)
    for m in range(T):
        yield from itertools.combinations(gaps, m)


def renewal_log_prior(boundaries, T: int, hazard) -> float:
    """log P(segmentation) under a renewal prior; hazard(r) = P(frame starts a segment | r_{t-1} = r)."""
    bset = set(boundaries)
    lp, r = 0.0, 0
    for s in range(1, T):
        h = hazard(r)
        if s in bset:
            lp += math.log(h) if h > 0 else -math.inf   # impossible under a minimum duration
            r = 0
        else:
            lp += math.log1p(-h) if h < 1 else -math.inf
            r += 1
    return lp


def segment_starts(boundaries, T):
    starts = [0, *boundaries]
    return list(zip(starts, [*boundaries, T]))


def filtering_posterior(model, X, hazard, lag):
    """After each frame t: (run-length posterior, q_t(0..lag), log evidence), by enumeration."""
    X = np.asarray(X, float)
    results = []
    for t in range(X.shape[0]):
        T = t + 1
        logs, bsets = [], []
        for b in segmentations(T):
            lp = renewal_log_prior(b, T, hazard)
            lp += sum(model.segment_loglik(X[s:e]) for s, e in segment_starts(b, T))
            logs.append(lp)
            bsets.append(b)
        logs = np.array(logs)
        log_z = np.logaddexp.reduce(logs)
        w = np.exp(logs - log_z)
        w[~np.isfinite(logs)] = 0.0
        run = np.zeros(T)
        q = np.zeros(lag + 1)
        for wi, b in zip(w, bsets):
            last = b[-1] if b else 0
            run[t - last] += wi
            starts = {0, *b}
            for d in range(min(lag, t) + 1):
                if t - d in starts:
                    q[d] += wi
        results.append((run, q, float(log_z)))
    return results


def binning_posterior(loglik, T: int, max_boundaries: int):
    """Paper's prior: M uniform on 0..max_boundaries, placements uniform given M. Returns (P(b), P(M|D), log P(D))."""
    logs, bsets = [], []
    for b in segmentations(T):
        M = len(b)
        if M > max_boundaries:
            continue
        lp = -math.log(max_boundaries + 1) - math.log(math.comb(T - 1, M))
        lp += sum(loglik(s, e) for s, e in segment_starts(b, T))
        logs.append(lp)
        bsets.append(b)
    logs = np.array(logs)
    log_z = np.logaddexp.reduce(logs)
    w = np.exp(logs - log_z)
    pb = np.zeros(T)
    pm = np.zeros(max_boundaries + 1)
    for wi, b in zip(w, bsets):
        pb[list(b)] += wi
        pm[len(b)] += wi
    return pb, pm, float(log_z)
