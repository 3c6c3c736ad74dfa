"""Binary event streams (observers' key presses): within a segment every 0/1 entry is Bernoulli(p), p ~ Beta.

A frame holds L binary channels (e.g. one per observer trial). For a segment with K events among its N*L
entries, log p(D) = log B(gamma + K, delta + N*L - K) - log B(gamma, delta) (Endres et al. 2011, for the human
segmentation density). Defaults gamma = delta = 1 (a uniform prior on the event probability).
Statistics per hypothesis: K and the number of entries seen, so a frame costs O(L) for all hypotheses at once.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy.special import betaln

from .base import ObservationModel, Stats


class BernoulliBeta(ObservationModel):
    name = "bernoulli_beta"

    def __init__(self, dims: int = 1, gamma: float = 1.0, delta: float = 1.0):
        if int(dims) < 1:
            raise ValueError(f"dims must be >= 1, got {dims}")
        if not (gamma > 0 and delta > 0):
            raise ValueError("gamma and delta must be positive")
        self.dims = int(dims)
        self.gamma = float(gamma)
        self.delta = float(delta)

    def new_stats(self, capacity: int) -> Stats:
        return {"events": np.zeros(capacity), "entries": np.zeros(capacity)}

    def reset(self, stats: Stats, slot: int) -> None:
        stats["events"][slot] = 0.0
        stats["entries"][slot] = 0.0

    def step(self, stats: Stats, n: int, frames: np.ndarray, rel: np.ndarray, out: np.ndarray) -> None:
        frames = np.asarray(frames, dtype=np.float64)
        if frames.ndim == 1:
            k = np.full(n, frames.sum())
            observed = np.full(n, not np.isnan(frames[0]))
        else:
            k = frames[:n].sum(axis=1)
            observed = ~np.isnan(frames[:n, 0])
        k = np.where(observed, k, 0.0)
        m = np.where(observed, float(self.dims), 0.0)
        K = stats["events"][:n]
        N = stats["entries"][:n]
        a, b = self.gamma + K, self.delta + N - K
        out[:n] = betaln(a + k, b + m - k) - betaln(a, b)
        K += k
        N += m

    def check_block(self, X: np.ndarray, allow_missing: bool = False) -> np.ndarray:
        X = super().check_block(X, allow_missing)
        finite = X[np.isfinite(X)]
        if not np.all((finite == 0) | (finite == 1)):
            raise ValueError("BernoulliBeta frames must be 0 or 1")
        return X

    def segment_loglik(self, X: np.ndarray) -> float:
        X = np.asarray(X, dtype=np.float64)
        X = X[~np.isnan(X).any(axis=1)]
        K = float(X.sum())
        M = float(X.size)
        return float(betaln(self.gamma + K, self.delta + M - K) - betaln(self.gamma, self.delta))

    def _settings(self) -> dict[str, Any]:
        return {"dims": self.dims, "gamma": self.gamma, "delta": self.delta}
