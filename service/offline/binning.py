"""Exact Bayesian binning with the prior of Endres et al. (2011).

Prior: the number of boundaries M is uniform on 0..M_max; given M, each of the C(T-1, M) placements of M
boundaries on the T-1 gaps between frames is equally likely. The factor graph is a chain, so sum-product over
(segment end, boundary count) gives P(D | M) for every M, P(M | D), the boundary density marginalised over M,
exact samples of whole segmentations, and max-product the MAP segmentation for the MAP M.

``max_segment_len`` (frames) forbids longer segments: the results are then the paper's posterior *conditioned on
"no segment is longer than max_segment_len"* (``log_evidence_M[M]`` is log P(D, no long segment | M), a lower
bound on the paper's log P(D | M) that is tight when the data rule long segments out). We keep the paper's
1/C(T-1, M) rather than renormalising over admissible placements on purpose: renormalising would reweight the
counts M by P(no long segment | M) and move P(M | D) away from the paper's even when no long segment is
plausible.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.special import gammaln, logsumexp

from actseg.service.offline import chain_dp
from actseg.service.offline.trajectory import predictive_trajectory_from_segments
from actseg.service.offline.table import build_table


def log_binomial(n: int, k: np.ndarray) -> np.ndarray:
    k = np.asarray(k, dtype=float)
    return gammaln(n + 1) - gammaln(k + 1) - gammaln(n - k + 1)


@dataclass
class BinningResult:
    """Posterior quantities of one Bayesian-binning fit (see ``BayesianBinning``)."""

    T: int
    max_boundaries: int
    max_segment_len: int
    boundary_prob: np.ndarray          # (T,) P(boundary at b | D); [0] == 0
    posterior_M: np.ndarray            # (M_max+1,) P(M | D)
    log_evidence_M: np.ndarray         # (M_max+1,) log P(D | M)
    log_evidence: float                # log P(D) under the uniform prior on M
    map_M: int
    map_boundaries: list[int]          # MAP segmentation given M = map_M
    model: object = field(repr=False, default=None)
    table: np.ndarray = field(repr=False, default=None)     # (T, Lmax) segment log-likelihoods
    alpha: np.ndarray = field(repr=False, default=None)     # forward messages (T+1, M_max+1)
    backward: np.ndarray = field(repr=False, default=None)  # backward messages (T+1, M_max+2)
    log_weight: np.ndarray = field(repr=False, default=None)
    timings: dict = field(default_factory=dict)
    _segment_logpost: np.ndarray = field(repr=False, default=None)

    @property
    def expected_boundaries(self) -> float:
        return float(np.dot(np.arange(len(self.posterior_M)), self.posterior_M))

    def segment_logpost(self) -> np.ndarray:
        """``(T, Lmax)``: log P(frames c..c+j are exactly one segment | D)."""
        if self._segment_logpost is None:
            self._segment_logpost = chain_dp.binning_segment_logpost(
                self.table, self.alpha, self.backward, self.log_weight, self.log_evidence)
        return self._segment_logpost

    def sample(self, n: int, rng: np.random.Generator | None = None) -> list[np.ndarray]:
        """``n`` exact, independent samples of whole segmentations from P({b} | D) (M marginalised): each an
        increasing array of boundary frames."""
        rng = np.random.default_rng() if rng is None else rng
        counts = rng.choice(len(self.posterior_M), size=n, p=self.posterior_M / self.posterior_M.sum())
        counts = counts.astype(np.int64)
        uniforms = rng.random((n, max(1, int(counts.max(initial=0)))))
        padded = chain_dp.binning_sample(self.table, self.alpha, counts, uniforms)
        return [padded[i, :counts[i]].copy() for i in range(n)]

    def predictive_trajectory(self, X: np.ndarray) -> np.ndarray:
        """``(T, L)`` posterior mean of each frame under the fitted piecewise model (the paper's Fig. 3):
        sum over segments of P(segment | D) times the segment's posterior-mean fit."""
        return predictive_trajectory_from_segments(self.model, X, self.segment_logpost())


class BayesianBinning:
    """``BayesianBinning(model, max_boundaries=M, max_segment_len=None).fit(X) -> BinningResult``.

    ``model`` is any engine observation model (``segment_loglik_table``); ``max_segment_len`` in frames
    (None: unbounded, O(M_max T^2)).
    """

    def __init__(self, model, max_boundaries: int = 100, max_segment_len: int | None = None):
        if max_boundaries < 0:
            raise ValueError("max_boundaries must be >= 0")
        if max_segment_len is not None and max_segment_len < 1:
            raise ValueError("max_segment_len must be >= 1 frame")
        self.model = model
        self.max_boundaries = int(max_boundaries)
        self.max_segment_len = None if max_segment_len is None else int(max_segment_len)

    def fit(self, X: np.ndarray, table: np.ndarray | None = None) -> BinningResult:
        """Fit to frames ``X`` (T, L). ``table`` may pass a precomputed ``segment_loglik_table`` (same X)."""
        X = np.asarray(X, dtype=float)
        T = X.shape[0]
        if T < 1:
            raise ValueError("need at least one frame")
        Lmax = T if self.max_segment_len is None else min(self.max_segment_len, T)
        timings = {}
        t0 = time.perf_counter()
        S = build_table(self.model, X, Lmax) if table is None else np.ascontiguousarray(table, dtype=float)
        if S.shape != (T, Lmax):
            raise ValueError(f"table shape {S.shape}, expected {(T, Lmax)}")
        timings["table_s"] = time.perf_counter() - t0
        return fit_table(S, self.max_boundaries, model=self.model, timings=timings)


def fit_table(S: np.ndarray, max_boundaries: int, model=None, timings: dict | None = None) -> BinningResult:
    """Bayesian binning on a segment log-likelihood table ``S`` (T, Lmax) (see ``chain_dp``)."""
    S = np.ascontiguousarray(S, dtype=float)
    T, Lmax = S.shape
    M_req = int(max_boundaries)
    M_max = min(M_req, T - 1)                 # T frames have T-1 gaps; larger counts have no placement
    timings = dict(timings or {})
    t0 = time.perf_counter()
    alpha, best, back = chain_dp.binning_forward(S, M_max)
    counts = np.arange(M_max + 1)
    log_prior_placement = -log_binomial(T - 1, counts)               # log P({b} | M)
    log_evidence_M = alpha[T] + log_prior_placement                  # log P(D | M)
    log_weight = log_prior_placement - np.log(M_max + 1)             # log P(M) P({b} | M)
    log_joint_M = log_evidence_M - np.log(M_max + 1)
    log_evidence = float(logsumexp(log_joint_M))
    if not np.isfinite(log_evidence):
        raise ValueError("no segmentation is feasible: raise max_boundaries or max_segment_len")
    posterior_M = np.exp(log_joint_M - log_evidence)
    R = chain_dp.binning_backward(S, log_weight)
    # P(boundary at b, D) = sum_n alpha[b, n-1] R[b, n]: the boundary at b is the n-th one
    boundary_prob = np.zeros(T)
    if T > 1 and M_max > 0:
        log_pb = logsumexp(alpha[1:T, :M_max] + R[1:T, 1:M_max + 1], axis=1)
        boundary_prob[1:] = np.exp(log_pb - log_evidence)
    map_M = int(np.argmax(posterior_M))
    map_boundaries = chain_dp.backtrack_best(back, T, map_M)
    timings["dp_s"] = time.perf_counter() - t0
    pad = M_req - M_max                       # report every requested count; impossible ones have P = 0
    if pad:
        posterior_M = np.concatenate([posterior_M, np.zeros(pad)])
        log_evidence_M = np.concatenate([log_evidence_M, np.full(pad, -np.inf)])
    return BinningResult(T=T, max_boundaries=M_req, max_segment_len=Lmax, boundary_prob=boundary_prob,
                         posterior_M=posterior_M, log_evidence_M=log_evidence_M, log_evidence=log_evidence,
                         map_M=map_M, map_boundaries=[int(b) for b in map_boundaries], model=model, table=S,
                         alpha=alpha, backward=R, log_weight=log_weight, timings=timings)
