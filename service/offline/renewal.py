"""Exact offline smoothing under the renewal prior (Fearnhead 2006 forward-backward).

The prior is the online engine's: frame 0 starts a segment and after every frame the next one starts a new
segment with probability H[r] (r + 1 = frames in the running segment; ``actseg.service.hazards``). For a constant
hazard h each of the T-1 gaps is independently a boundary with probability h, P({b}) = h^M (1-h)^(T-1-M).
Unlike the online engine's bounded-lag output, the smoother works for any hazard, not just a constant one. Forward ``F[t] = log P(x_0..x_{t-1}, boundary at t)``, backward
``Bk[t] = log P(x_t..x_{T-1} | boundary at t)``, so P(boundary at b | D) = exp(F[b] + Bk[b] - log P(D)),
in O(T * Lmax) segment likelihoods. With ``max_segment_len`` the results are conditioned on "no segment longer
than max_segment_len" (log_evidence is then log P(D, no long segment)).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from actseg.service.hazards import Hazard, as_hazard
from actseg.service.offline import chain_dp
from actseg.service.offline.table import build_table
from actseg.service.offline.trajectory import predictive_trajectory_from_segments


@dataclass
class RenewalResult:
    T: int
    hazard: Hazard
    max_segment_len: int
    boundary_prob: np.ndarray          # (T,) P(boundary at b | D); [0] == 0
    log_evidence: float                # log P(D)
    map_boundaries: list[int]          # MAP segmentation (max-product)
    model: object = field(repr=False, default=None)
    table: np.ndarray = field(repr=False, default=None)
    forward: np.ndarray = field(repr=False, default=None)    # F, (T+1,)
    backward: np.ndarray = field(repr=False, default=None)   # Bk, (T+1,)
    log_end: np.ndarray = field(repr=False, default=None)    # prior tables by segment length (see chain_dp)
    log_surv: np.ndarray = field(repr=False, default=None)
    timings: dict = field(default_factory=dict)

    @property
    def expected_boundaries(self) -> float:
        return float(self.boundary_prob.sum())

    def segment_logpost(self) -> np.ndarray:
        """``(T, Lmax)``: log P(frames c..c+j are exactly one segment | D)."""
        S = self.table
        T, Lmax = S.shape
        j = np.arange(1, Lmax + 1)[None, :]
        end = np.arange(T)[:, None] + j
        after = np.where(end < T, self.log_end[j] + self.backward[np.minimum(end, T)], self.log_surv[j])
        with np.errstate(invalid="ignore"):
            out = self.forward[:T, None] + S + after - self.log_evidence
        out[(end > T) | np.isnan(out)] = -np.inf
        return out

    def sample(self, n: int, rng: np.random.Generator | None = None) -> list[np.ndarray]:
        """``n`` exact, independent posterior samples of whole segmentations (increasing boundary frames)."""
        rng = np.random.default_rng() if rng is None else rng
        seed = int(rng.integers(0, 2**31 - 1))
        flat, offsets = chain_dp.renewal_sample(self.table, self.forward, self.log_end, self.log_surv, seed, int(n))
        return [flat[offsets[i]:offsets[i + 1]].copy() for i in range(n)]

    def predictive_trajectory(self, X: np.ndarray) -> np.ndarray:
        """``(T, L)`` posterior mean of each frame under the fitted piecewise model."""
        return predictive_trajectory_from_segments(self.model, X, self.segment_logpost())


def length_prior_tables(hazard: Hazard, max_len: int) -> tuple[np.ndarray, np.ndarray]:
    """``log_end, log_surv`` of shape (max_len + 1,), indexed by segment length (see ``chain_dp``)."""
    H = np.asarray(hazard.hazard(np.arange(max_len)), dtype=float)
    if np.any((H < 0) | (H > 1)) or not np.all(np.isfinite(H)):
        raise ValueError("hazard values must lie in [0, 1]")
    with np.errstate(divide="ignore"):
        log_stay = np.log1p(-H)
        log_h = np.log(H)
    log_surv = np.zeros(max_len + 1)
    log_surv[2:] = np.cumsum(log_stay[:-1])        # no boundary after frames 1..j-1 of the segment
    log_end = np.full(max_len + 1, -np.inf)
    log_end[1:] = log_surv[1:] + log_h
    log_surv[0] = -np.inf
    return log_end, log_surv


class RenewalSmoother:
    """``RenewalSmoother(model, hazard=h, max_segment_len=None).fit(X) -> RenewalResult``.

    ``hazard``: a number (constant hazard per frame, as ``OnlineSegmenter``) or an ``actseg.service.Hazard``.
    """

    def __init__(self, model, hazard: float | Hazard = 1 / 120, max_segment_len: int | None = None):
        hazard = as_hazard(hazard)
        if max_segment_len is not None and max_segment_len < 1:
            raise ValueError("max_segment_len must be >= 1 frame")
        self.model = model
        self.hazard = hazard
        self.max_segment_len = None if max_segment_len is None else int(max_segment_len)

    def fit(self, X: np.ndarray, table: np.ndarray | None = None) -> RenewalResult:
        X = np.asarray(X, dtype=float)
        T = X.shape[0]
        if T < 1:
            raise ValueError("need at least one frame")
        Lmax = T if self.max_segment_len is None else min(self.max_segment_len, T)
        t0 = time.perf_counter()
        S = build_table(self.model, X, Lmax) if table is None else np.ascontiguousarray(table, dtype=float)
        if S.shape != (T, Lmax):
            raise ValueError(f"table shape {S.shape}, expected {(T, Lmax)}")
        timings = {"table_s": time.perf_counter() - t0}
        return fit_renewal_table(S, self.hazard, model=self.model, timings=timings)


def fit_renewal_table(S: np.ndarray, hazard: float | Hazard, model=None,
                      timings: dict | None = None) -> RenewalResult:
    """Renewal-prior smoothing on a segment log-likelihood table ``S`` (T, Lmax)."""
    S = np.ascontiguousarray(S, dtype=float)
    T, Lmax = S.shape
    hazard = as_hazard(hazard)
    timings = dict(timings or {})
    t0 = time.perf_counter()
    log_end, log_surv = length_prior_tables(hazard, Lmax)
    F, G, back = chain_dp.renewal_forward(S, log_end, log_surv)
    Bk = chain_dp.renewal_backward(S, log_end, log_surv)
    log_evidence = float(F[T])
    if not np.isfinite(log_evidence):
        raise ValueError("no segmentation is feasible: raise max_segment_len")
    boundary_prob = np.zeros(T)
    boundary_prob[1:] = np.exp(F[1:T] + Bk[1:T] - log_evidence)
    map_boundaries = chain_dp.backtrack_renewal(back, T)
    timings["dp_s"] = time.perf_counter() - t0
    return RenewalResult(T=T, hazard=hazard, max_segment_len=Lmax, boundary_prob=boundary_prob,
                         log_evidence=log_evidence, map_boundaries=[int(b) for b in map_boundaries], model=model,
                         table=S, forward=F, backward=Bk, log_end=log_end, log_surv=log_surv, timings=timings)
