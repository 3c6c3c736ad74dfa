"""The one place the offline algorithms get segment likelihoods: the observation model's own table.

``model.segment_loglik_table(X, max_len)`` is the engine's O(L^2)-per-step rank-one recursion vectorised over
segment starts, so the offline results and the online filter use literally the same numbers.
"""
from __future__ import annotations

import numpy as np


def build_table(model, X: np.ndarray, max_len: int) -> np.ndarray:
    """``(T, max_len)`` with ``[c, j] = log p(x_c .. x_{c+j})``, ``-inf`` where ``c + j >= T``; validated."""
    X = np.asarray(X, dtype=float)
    T = X.shape[0]
    S = np.asarray(model.segment_loglik_table(X, int(max_len)), dtype=float)
    if S.shape != (T, max_len):
        raise ValueError(f"{type(model).__name__}.segment_loglik_table returned {S.shape}, expected {(T, max_len)}")
    S = np.ascontiguousarray(S)
    # Entries past the end must be impossible whatever the model wrote there; the DP never reads them, but
    # segment posteriors and tests do.
    c = np.arange(T)[:, None]
    j = np.arange(max_len)[None, :]
    past_end = c + j >= T
    if np.any(np.isfinite(S[past_end])):
        S = S.copy()
        S[past_end] = -np.inf
    if np.any(np.isnan(S)):
        raise ValueError("segment log-likelihood table contains NaN")
    return S
