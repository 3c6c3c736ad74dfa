"""Posterior predictive trajectory: E[x_t | D] under a posterior over segmentations (the paper's Fig. 3).

E[x_t | D] = sum over segments [c, c+j] containing t of P(segment | D) * E[x_t | x_c..x_{c+j}, one segment].
Regrouping by start c: frame c+i gets sum_{j >= i} P(c, j) * fit_{c,j}(i), so per start we need a reverse
cumulative sum over lengths of probability-weighted fits, O(T * Lmax * L * S^2) in total.

The per-segment fit is the model's posterior mean:
- GaussWishartPoly: x ~ N(a tau, P^-1), a ~ N(A, B^-1 (x) P^-1), so E[x at relative time t] = A_hat tau(t)
  with B_hat A_hat^T = B A^T + sum tau x^T, B_hat = B + sum tau tau^T (the model's own A = prior_mean and
  B = coef_prec; independent of the Wishart part; missing frames add nothing but keep their time).
- BernoulliBeta: one event probability per segment shared by all L observer trials, so
  E[x] = (gamma + K) / (gamma + delta + N) with K events in N trials pooled over frames and channels.
"""
from __future__ import annotations

import numpy as np


def predictive_trajectory_from_segments(model, X: np.ndarray, seg_logpost: np.ndarray) -> np.ndarray:
    """``(T, L)`` posterior-mean trajectory given ``seg_logpost[c, j] = log P(frames c..c+j form a segment|D)``."""
    X = np.asarray(X, dtype=float)
    if X.ndim == 1:
        X = X[:, None]
    P = np.exp(seg_logpost)
    if hasattr(model, "coef_prec") and hasattr(model, "prior_mean"):
        return _polynomial_trajectory(X, P, dt=float(model.dt), coef_prec=np.asarray(model.coef_prec, float),
                                      prior_mean=np.asarray(model.prior_mean, float))
    if hasattr(model, "gamma") and hasattr(model, "delta"):
        return _beta_trajectory(X, P, gamma=float(model.gamma), delta=float(model.delta))
    raise TypeError(f"no posterior-mean fit known for {type(model).__name__}")


def _polynomial_trajectory(X, P, dt, coef_prec, prior_mean):
    T, L = X.shape
    Lmax = P.shape[1]
    S = coef_prec.shape[0]
    tau = (np.arange(Lmax)[:, None] * dt) ** np.arange(S)[None, :]          # (Lmax, S)
    outer = tau[:, :, None] * tau[:, None, :]                                  # (Lmax, S, S)
    prior = coef_prec
    Y0 = (coef_prec @ prior_mean.T).T                                          # B A^T, transposed: (L, S)
    observed = ~np.isnan(X).any(axis=1)
    Xz = np.where(observed[:, None], X, 0.0)
    shared_inv = None
    if observed.all():                                                         # B_hat depends on length only
        shared_inv = np.linalg.inv(prior + np.cumsum(outer, axis=0))
    out = np.zeros((T, L))
    for c in range(T):
        n = min(Lmax, T - c)
        p = P[c, :n]
        if not np.any(p > 0.0):
            continue
        xs = Xz[c:c + n]                                                        # (n, L)
        G = Y0 + np.cumsum(xs[:, :, None] * tau[:n, None, :], axis=0)         # (B A^T + sum tau x^T)^T
        if shared_inv is not None:
            Binv = shared_inv[:n]
        else:
            m = observed[c:c + n].astype(float)
            Binv = np.linalg.inv(prior + np.cumsum(outer[:n] * m[:, None, None], axis=0))
        A_hat = np.einsum("nls,nsr->nlr", G, Binv)                              # (n, L, S)
        H = np.cumsum((p[:, None, None] * A_hat)[::-1], axis=0)[::-1]          # sum_{j >= i} P A_hat_j
        out[c:c + n] += np.einsum("ils,is->il", H, tau[:n])
    return out


def _beta_trajectory(X, P, gamma, delta):
    T, L = X.shape
    Lmax = P.shape[1]
    observed = ~np.isnan(X)
    K = np.concatenate([[0.0], np.cumsum(np.where(observed, X, 0.0).sum(axis=1))])
    N = np.concatenate([[0.0], np.cumsum(observed.sum(axis=1))])
    out = np.zeros((T, L))
    for c in range(T):
        n = min(Lmax, T - c)
        p = P[c, :n]
        if not np.any(p > 0.0):
            continue
        k = K[c + 1:c + n + 1] - K[c]
        nn = N[c + 1:c + n + 1] - N[c]
        mean = (gamma + k) / (gamma + delta + nn)                               # (n,)
        H = np.cumsum((p * mean)[::-1])[::-1]
        out[c:c + n] += H[:, None]
    return out
