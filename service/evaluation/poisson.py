"""The "line of no discrimination": a homogeneous Poisson process of boundaries scored against the humans.

A boundary detector that ignores the data entirely is a Poisson process of some rate lambda; sweeping lambda
traces a curve in the (false positives per second, hit rate) plane, and a detector is only informative where
it lies above that curve (Endres et al. 2011, Fig. 4).

**What we compute (exact, no Monte Carlo).** Machine boundaries only ever fall on frames, so the chance
detector is the Poisson process on the frame grid: each candidate boundary frame f = 1..T-1 (frame 0 always
starts a segment, it is never a boundary) independently carries a boundary with probability
q = min(lambda * dt, 1). (As dt -> 0 this is the continuous Poisson process of rate lambda; for human windows
that do not overlap, the hit probability of human boundary h is 1 - (1 - q)^n_h, n_h = the number of candidate
frames within +-w of h, -> 1 - exp(-lambda * |window|).) The expected number of hits under the maximum
matching of :mod:`actseg.service.evaluation.matching` is computed by an exact dynamic programme over frames:
the greedy matcher's state is the index of the first unmatched live human boundary, and its distribution is
propagated frame by frame (O(T x number of overlapping windows)). Then

    E[hit rate] = E[hits] / n_human,      E[FP/s] = (q * (T - 1) - E[hits]) / (T * dt).

With a human *posterior* (sampled segmentations) instead of a fixed point set, both are averaged over the human
samples (Monte Carlo over the humans only; the standard error is reported).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from .matching import TIME_TOLERANCE, as_sorted_times, count_hits_sorted

DEFAULT_RATES = np.linspace(0.0, 4.0, 41)  # boundaries per second


@njit(cache=True)
def _expected_hits_grid(human, probs, T, dt, reach):
    """E[hits] of the frame-grid Bernoulli process for each per-frame probability in ``probs``."""
    n = human.shape[0]
    R = probs.shape[0]
    out = np.zeros(R)
    for r in range(R):
        q = probs[r]
        P = np.zeros(n + 1)  # P[j] = prob. that human boundary j is the first unmatched live one
        P[0] = 1.0
        lo = 0
        hi = 0
        expected = 0.0
        for f in range(1, T):
            t = f * dt
            while lo < n and human[lo] < t - reach:  # boundary lo can no longer be hit: a miss
                P[lo + 1] += P[lo]
                P[lo] = 0.0
                lo += 1
            while hi < n and human[hi] <= t + reach:
                hi += 1
            # pointers lo..hi-1 sit on a human boundary inside this frame's window: a boundary here hits it
            for j in range(hi - 1, lo - 1, -1):
                move = q * P[j]
                P[j] -= move
                P[j + 1] += move
                expected += move
        out[r] = expected
    return out


def frame_probabilities(rates, dt: float) -> np.ndarray:
    return np.minimum(np.asarray(rates, dtype=np.float64) * dt, 1.0)


def poisson_expected_hits(rates, human_times, T: int, dt: float, window: float = 0.25) -> np.ndarray:
    """Exact E[hits] for each rate (boundaries/s) against one fixed set of human boundary times (s)."""
    human = as_sorted_times(human_times)
    rates = np.atleast_1d(np.asarray(rates, dtype=np.float64))
    return _expected_hits_grid(human, frame_probabilities(rates, dt), int(T), float(dt),
                               float(window) + TIME_TOLERANCE)


@dataclass(frozen=True)
class PoissonLine:
    rates: np.ndarray       # boundaries per second
    hit_rate: np.ndarray
    fp_per_s: np.ndarray
    hit_rate_se: np.ndarray  # 0 for a fixed human point set
    fp_per_s_se: np.ndarray
    n_human_samples: int     # 1 for a fixed point set
    method: str

    def to_dict(self) -> dict:
        return {"rates": self.rates.tolist(), "hit_rate": self.hit_rate.tolist(), "fp_per_s": self.fp_per_s.tolist(),
                "hit_rate_se": self.hit_rate_se.tolist(), "fp_per_s_se": self.fp_per_s_se.tolist(),
                "n_human_samples": self.n_human_samples, "method": self.method}


def _scores_for(rates, human, T, dt, window):
    hits = poisson_expected_hits(rates, human, T, dt, window)
    n_points = frame_probabilities(rates, dt) * (T - 1)
    hr = hits / human.size if human.size else np.full(len(rates), np.nan)
    return hr, (n_points - hits) / (T * dt)


def poisson_line(human, T: int, dt: float, window: float = 0.25, rates=None) -> PoissonLine:
    """Chance curve for a fixed human point set (array of times) or a list of sampled human point sets."""
    rates = DEFAULT_RATES if rates is None else np.atleast_1d(np.asarray(rates, dtype=np.float64))
    samples = [as_sorted_times(h) for h in human] if _is_sample_list(human) else [as_sorted_times(human)]
    hrs, fps = zip(*(_scores_for(rates, h, T, dt, window) for h in samples))
    hrs, fps = np.array(hrs), np.array(fps)
    n = len(samples)
    valid = np.isfinite(hrs[:, 0]) if rates.size else np.ones(n, bool)
    hr = hrs[valid].mean(axis=0) if valid.any() else np.full(rates.size, np.nan)
    fp = fps.mean(axis=0)
    if n > 1:
        hr_se = hrs[valid].std(axis=0, ddof=1) / np.sqrt(max(valid.sum(), 1)) if valid.sum() > 1 else np.zeros_like(hr)
        fp_se = fps.std(axis=0, ddof=1) / np.sqrt(n)
        method = f"exact frame-grid Poisson DP, averaged over {n} human posterior samples"
    else:
        hr_se = np.zeros_like(hr)
        fp_se = np.zeros_like(fp)
        method = "exact frame-grid Poisson DP"
    return PoissonLine(rates=rates, hit_rate=hr, fp_per_s=fp, hit_rate_se=hr_se, fp_per_s_se=fp_se,
                       n_human_samples=n, method=method)


def _is_sample_list(human) -> bool:
    if isinstance(human, np.ndarray):
        return human.dtype == object
    return isinstance(human, (list, tuple)) and len(human) > 0 and np.ndim(human[0]) == 1


def poisson_at_rate(rate: float, human, T: int, dt: float, window: float = 0.25) -> tuple[float, float]:
    """(hit rate, FP/s) of the chance detector with ``rate`` boundaries per second."""
    line = poisson_line(human, T, dt, window, rates=[rate])
    return float(line.hit_rate[0]), float(line.fp_per_s[0])


def poisson_at_fp(fp_per_s: float, human, T: int, dt: float, window: float = 0.25,
                  tol: float = 1e-6) -> tuple[float, float]:
    """(rate, hit rate) of the chance detector that makes ``fp_per_s`` false positives per second.

    FP/s of the chance detector grows monotonically with its rate, so bisection finds the rate; the returned
    hit rate is the chance level a detector with that many false positives must beat.
    """
    def fp_of(rate):
        return poisson_at_rate(rate, human, T, dt, window)[1]

    if fp_per_s <= 0:
        return 0.0, poisson_at_rate(0.0, human, T, dt, window)[0]
    hi = max(1.0, 2 * fp_per_s)
    max_rate = 1.0 / dt
    while fp_of(hi) < fp_per_s and hi < max_rate:
        hi = min(2 * hi, max_rate)
    if fp_of(hi) < fp_per_s:  # even a boundary on every frame makes fewer false positives
        return hi, poisson_at_rate(hi, human, T, dt, window)[0]
    lo = 0.0
    while hi - lo > tol * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        if fp_of(mid) < fp_per_s:
            lo = mid
        else:
            hi = mid
    rate = 0.5 * (lo + hi)
    return rate, poisson_at_rate(rate, human, T, dt, window)[0]


def simulate_poisson_hits(rate: float, human_times, T: int, dt: float, window: float, n: int,
                          rng: np.random.Generator) -> np.ndarray:
    """Monte Carlo check of :func:`poisson_expected_hits`: hits of ``n`` simulated chance detectors."""

    human = as_sorted_times(human_times)
    q = min(rate * dt, 1.0)
    reach = window + TIME_TOLERANCE
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        frames = np.flatnonzero(rng.random(T - 1) < q) + 1
        out[i] = count_hits_sorted(frames * dt, human, reach)
    return out
