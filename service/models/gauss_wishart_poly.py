"""Endres et al. (2011): joint angles of a segment are Gaussian around a polynomial in time, full covariance,
conjugate Gauss-Wishart prior; the segment's marginal likelihood is closed-form.

One segment, frame x in R^L at relative time t (seconds since the segment's first frame), features
tau = (1, t, ..., t^(S-1)), S = order + 1:

    x | a, P ~ N(a tau, P^-1)            a: L x S coefficients (one row per joint angle)
    a | P    ~ density ∝ exp(-1/2 tr[(a - A) B (a - A)^T P])        (coefficient covariance B^-1 ⊗ P^-1)
    P        ~ Wishart(nu, V),  E[P] = nu V

Defaults (units in brackets):
    order     3            polynomial order K, S = K + 1 terms (the paper: 3-4 agree best with observers)
    dt        1/120 [s]    frame interval; relative time t = (frame - segment start) * dt, in seconds
    coef_var  160          prior variance of every coefficient relative to the noise: B = I / coef_var, A = 0
                           (units: [data units / s^s]^2 per noise variance for the t^s coefficient)
    nu        L + 2        Wishart degrees of freedom (the smallest integer with a finite E[P^-1])
    noise_sd  0.05 [data units, radians for angles]  V = I / (nu * noise_sd^2), so that E[P] = I / noise_sd^2;
                           a scalar or one value per channel

Rolling statistics per hypothesis (all O(L^2) per frame, never a refit):
    W = V^-1 + U           its Cholesky factor (packed) and log|W|   (U: residual scatter, rank-one updates)
    chol(B_hat)            B_hat = B + sum tau tau^T                  (S x S; per hypothesis, so missing frames
                                                                       keep exact relative times)
    Y = B A^T + sum tau x^T                                           (so that A_hat^T = B_hat^-1 Y)
    n                      observed frames (nu_hat = nu + n)
Adding a frame x at features tau: g = B_hat^-1 tau, c = 1 + tau^T g, e = x - Y^T g (the prediction error),
    W' = W + e e^T / c     (recursive least squares; a rank-one Cholesky update)
and the one-step predictive is a multivariate Student-t (dof nu_hat - L + 1, location A_hat tau, shape
c W / (nu_hat - L + 1)), whose log density is
    lgamma((nu_hat+1)/2) - lgamma((nu_hat-L+1)/2) - L/2 log(pi c) - 1/2 log|W| - (nu_hat+1)/2 log(1 + e^T W^-1 e / c)
and by the matrix determinant lemma log|W'| = log|W| + log(1 + e^T W^-1 e / c): the same quadratic form serves
both. The forward solve for e^T W^-1 e and the Cholesky update walk the factor once, together.
Memory per hypothesis: 8 * (L(L+1)/2 + S(S+1)/2 + S*L + 2) bytes (L=30, S=4: 4.8 kB).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from scipy.special import multigammaln

from .base import ObservationModel, Stats
from .packed import diag_offset, pack_lower, packed_size

LOG_PI = math.log(math.pi)


class GaussWishartPoly(ObservationModel):
    name = "gauss_wishart_poly"

    def __init__(self, dims: int, order: int = 3, dt: float = 1 / 120, coef_var: float = 160.0,
                 nu: float | None = None, noise_sd: float | np.ndarray = 0.05,
                 prior_mean: np.ndarray | None = None, coef_prec: np.ndarray | None = None):
        if int(dims) < 1:
            raise ValueError(f"dims must be >= 1, got {dims}")
        if int(order) < 0 or int(order) > 8:
            raise ValueError(f"order must be in 0..8, got {order}")
        if not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {dt}")
        if not (coef_var > 0 and math.isfinite(coef_var)):
            raise ValueError(f"coef_var must be positive, got {coef_var}")
        self.dims = L = int(dims)
        self.order = int(order)
        self.S = S = self.order + 1
        self.dt = float(dt)
        self.coef_var = float(coef_var)
        self.nu = float(L + 2 if nu is None else nu)
        if self.nu <= L - 1:
            raise ValueError(f"nu must exceed dims - 1 = {L - 1}, got {self.nu}")
        sd = np.broadcast_to(np.asarray(noise_sd, dtype=np.float64), (L,)).copy()
        if not (np.all(sd > 0) and np.all(np.isfinite(sd))):
            raise ValueError("noise_sd must be positive and finite")
        self.noise_sd = sd
        self.prior_mean = np.zeros((L, S)) if prior_mean is None else np.asarray(prior_mean, float).reshape(L, S)
        self.coef_prec = (np.eye(S) / self.coef_var if coef_prec is None
                          else np.asarray(coef_prec, float).reshape(S, S))
        # Prior statistics of an empty segment, packed once; `reset` copies them into a slot.
        Vinv = self.nu * np.diag(sd ** 2)
        self._W0 = pack_lower(np.linalg.cholesky(Vinv))
        self._logdetW0 = float(np.sum(np.log(np.diag(Vinv))))
        self._B0 = pack_lower(np.linalg.cholesky(self.coef_prec))
        self._Y0 = self.coef_prec @ self.prior_mean.T  # S x L
        self._logdetB0 = float(np.linalg.slogdet(self.coef_prec)[1])

    # ---- statistics -----------------------------------------------------------------------------------
    def new_stats(self, capacity: int) -> Stats:
        H = int(capacity)
        return {
            "W": np.repeat(self._W0[:, None], H, axis=1),
            "logdetW": np.full(H, self._logdetW0),
            "B": np.repeat(self._B0[:, None], H, axis=1),
            "Y": np.repeat(self._Y0[:, :, None], H, axis=2),
            "n": np.zeros(H),
        }

    def reset(self, stats: Stats, slot: int) -> None:
        stats["W"][:, slot] = self._W0
        stats["logdetW"][slot] = self._logdetW0
        stats["B"][:, slot] = self._B0
        stats["Y"][:, :, slot] = self._Y0
        stats["n"][slot] = 0.0

    def step(self, stats: Stats, n: int, frames: np.ndarray, rel: np.ndarray, out: np.ndarray) -> None:
        per_slot = frames.ndim == 2
        f2 = frames if per_slot else frames[None, :]
        gw_step(stats["W"], stats["logdetW"], stats["B"], stats["Y"], stats["n"], n, f2, per_slot,
                rel, self.dt, self.nu, out)

    # ---- closed form (the reference every recursion is tested against) --------------------------------
    def segment_loglik(self, X: np.ndarray) -> float:
        X = np.asarray(X, dtype=np.float64)
        L, S = self.dims, self.S
        observed = ~np.isnan(X).any(axis=1)
        times = np.arange(X.shape[0])[observed] * self.dt
        X = X[observed]
        N = X.shape[0]
        F = times[:, None] ** np.arange(S)[None, :]
        B = self.coef_prec
        B_hat = B + F.T @ F
        A_hat = np.linalg.solve(B_hat, B @ self.prior_mean.T + F.T @ X).T  # L x S
        R = X - F @ A_hat.T
        D = A_hat - self.prior_mean
        U = R.T @ R + D @ B @ D.T
        W = self.nu * np.diag(self.noise_sd ** 2) + U
        nu_hat = self.nu + N
        logdet_W = np.linalg.slogdet(W)[1]
        log_zw_post = nu_hat * L / 2 * math.log(2) - nu_hat / 2 * logdet_W + multigammaln(nu_hat / 2, L)
        log_zw_prior = (self.nu * L / 2 * math.log(2) + self.nu / 2 * (-self._logdetW0)
                        + multigammaln(self.nu / 2, L))
        return float(L / 2 * (self._logdetB0 - np.linalg.slogdet(B_hat)[1]) - L * N / 2 * math.log(2 * math.pi)
                     + log_zw_post - log_zw_prior)

    def _settings(self) -> dict[str, Any]:
        sd = self.noise_sd
        return {"dims": self.dims, "order": self.order, "dt": self.dt, "coef_var": self.coef_var, "nu": self.nu,
                "noise_sd": float(sd[0]) if np.all(sd == sd[0]) else sd.tolist()}


@njit(cache=True)
def gw_step(W, logdetW, Bc, Y, nobs, n, frames, per_slot, rel, dt, nu, out):
    """Score and absorb one frame into hypotheses 0..n-1 (see the module docstring for the maths).

    Every loop nest runs over hypotheses innermost (unit stride in the slot axis), so it vectorises.
    """
    S = Y.shape[0]
    L = Y.shape[1]
    tau = np.empty((S, n))
    g = np.empty((S, n))
    c = np.empty(n)
    e = np.empty((L, n))
    v = np.empty((L, n))
    quad = np.zeros(n)
    yk = np.empty(n)
    ck = np.empty(n)
    ck_inv = np.empty(n)
    sk = np.empty(n)
    observed = np.empty(n, dtype=np.bool_)

    for h in range(n):
        t = rel[h] * dt
        p = 1.0
        for s in range(S):
            tau[s, h] = p
            g[s, h] = p
            p *= t
        row = h if per_slot else 0
        observed[h] = not math.isnan(frames[row, 0])
    # g = B_hat^-1 tau: forward solve with the packed factor, then the back solve with its transpose.
    for k in range(S):
        dk = diag_offset(k, S)
        for h in range(n):
            g[k, h] /= Bc[dk, h]
        for i in range(k + 1, S):
            for h in range(n):
                g[i, h] -= Bc[dk + i - k, h] * g[k, h]
    for k in range(S - 1, -1, -1):
        dk = diag_offset(k, S)
        for i in range(k + 1, S):
            for h in range(n):
                g[k, h] -= Bc[dk + i - k, h] * g[i, h]
        for h in range(n):
            g[k, h] /= Bc[dk, h]
    for h in range(n):
        acc = 1.0
        for s in range(S):
            acc += tau[s, h] * g[s, h]
        c[h] = acc
    # Prediction error e = x - Y^T g; missing frames get e = 0, which leaves W exactly unchanged.
    for l in range(L):
        for h in range(n):
            if observed[h]:
                row = h if per_slot else 0
                acc = frames[row, l]
                for s in range(S):
                    acc -= Y[s, l, h] * g[s, h]
                e[l, h] = acc
                v[l, h] = acc / math.sqrt(c[h])
            else:
                e[l, h] = 0.0
                v[l, h] = 0.0
    # One pass over W's factor: forward solve (old column) for e^T W^-1 e, then the rank-one update of it.
    for k in range(L):
        dk = diag_offset(k, L)
        for h in range(n):
            lkk = W[dk, h]
            y = e[k, h] / lkk
            yk[h] = y
            quad[h] += y * y
            vk = v[k, h]
            r = math.sqrt(lkk * lkk + vk * vk)
            ck[h] = r / lkk
            ck_inv[h] = lkk / r
            sk[h] = vk / lkk
            W[dk, h] = r
        for i in range(k + 1, L):
            idx = dk + i - k
            for h in range(n):
                lik = W[idx, h]
                e[i, h] -= lik * yk[h]
                new = (lik + sk[h] * v[i, h]) * ck_inv[h]
                W[idx, h] = new
                v[i, h] = ck[h] * v[i, h] - sk[h] * new
    half_l = 0.5 * L
    for h in range(n):
        if observed[h]:
            nh = nu + nobs[h]
            grow = math.log1p(quad[h] / c[h])
            out[h] = (math.lgamma(0.5 * (nh + 1.0)) - math.lgamma(0.5 * (nh - L + 1.0))
                      - half_l * (LOG_PI + math.log(c[h])) - 0.5 * logdetW[h] - 0.5 * (nh + 1.0) * grow)
            logdetW[h] += grow
            nobs[h] += 1.0
        else:
            out[h] = 0.0
    # B_hat += tau tau^T (rank-one Cholesky update) and Y += tau x^T, for observed frames only.
    for h in range(n):
        if not observed[h]:
            for s in range(S):
                tau[s, h] = 0.0
    for k in range(S):
        dk = diag_offset(k, S)
        for h in range(n):
            lkk = Bc[dk, h]
            vk = tau[k, h]
            r = math.sqrt(lkk * lkk + vk * vk)
            ck[h] = r / lkk
            ck_inv[h] = lkk / r
            sk[h] = vk / lkk
            Bc[dk, h] = r
        for i in range(k + 1, S):
            idx = dk + i - k
            for h in range(n):
                new = (Bc[idx, h] + sk[h] * tau[i, h]) * ck_inv[h]
                Bc[idx, h] = new
                tau[i, h] = ck[h] * tau[i, h] - sk[h] * new
    # (tau was consumed by the update above: rebuild the features from rel)
    for h in range(n):
        if observed[h]:
            row = h if per_slot else 0
            t = rel[h] * dt
            p = 1.0
            for s in range(S):
                for l in range(L):
                    Y[s, l, h] += p * frames[row, l]
                p *= t
