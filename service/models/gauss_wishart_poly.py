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
    W = V^-1 + U           as L D L^T (packed) and log|W|            (U: residual scatter, rank-one updates)
    chol(B_hat)            B_hat = B + sum tau tau^T                  (S x S; read from a table by segment
                                                                       length while every frame was observed,
                                                                       kept per hypothesis after a missing one)
    Y = B A^T + sum tau x^T                                           (so that A_hat^T = B_hat^-1 Y)
    n                      observed frames (nu_hat = nu + n)
Adding a frame x at features tau: g = B_hat^-1 tau, c = 1 + tau^T g, e = x - Y^T g (the prediction error),
    W' = W + e e^T / c     (recursive least squares; a square-root-free rank-one update of L D L^T)
and the one-step predictive is a multivariate Student-t (dof nu_hat - L + 1, location A_hat tau, shape
c W / (nu_hat - L + 1)), whose log density is
    lgamma((nu_hat+1)/2) - lgamma((nu_hat-L+1)/2) - L/2 log(pi c) - 1/2 log|W| - (nu_hat+1)/2 log(1 + e^T W^-1 e / c)
and by the matrix determinant lemma log|W'| = log|W| + log(1 + e^T W^-1 e / c): the same quadratic form serves
both; the square-root-free rank-one update of L D L^T yields it as a by-product.
Memory per hypothesis: 8 * (L(L+1)/2 + S(S+1)/2 + S*L + 3) bytes (L=30, S=4: 4.8 kB).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit
from scipy.special import gammaln, multigammaln

from ..kernels import lane_jobs as job   # the lane job table's columns (job.SLOT, ...)
from ..kernels.lane_jobs import lane_job_start
from ..kernels.recursion import lag_step, prune, reweight
from .base import ObservationModel, Stats
from .packed import diag_offset, pack_lower, unpack_lower

LOG_PI = math.log(math.pi)
LGAMMA_TABLE_SIZE = 8192   # segments longer than this (68 s at 120 Hz) call lgamma directly
REGULAR_TABLE_SIZE = 2048  # fully observed segments up to this many frames use tabulated gains


SLOT_MULTIPLE = 4        # slots per row rounded up to this, rows starting on 32-byte boundaries (see _slot_rows)


def slot_capacity(capacity: int) -> int:
    return -(-int(capacity) // SLOT_MULTIPLE) * SLOT_MULTIPLE


def _slot_rows(prior: np.ndarray, H: int) -> np.ndarray:
    """The prior repeated over H slots (last axis), in memory that starts on a 64-byte boundary. With H a
    multiple of 4 every row of slots then starts on a 32-byte boundary, so the kernel's 256-bit loads never
    straddle two cache lines (measured: docs/decisions/daemon-threads-and-hot-path.md). The numbers are the same
    bits (tests/service/models/test_gw_kernel_speed_equivalence.py)."""
    shape = prior.shape[:-1] + (H,)
    size = int(np.prod(shape))
    buf = np.empty(size + 8)
    start = (-buf.ctypes.data % 64) // 8
    out = buf[start:start + size].reshape(shape)
    out[...] = prior
    return out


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
        self._W0 = pack_lower(Vinv)   # W = L D L^T with L = I, D = nu * noise_sd^2 (D on the packed diagonal)
        self._logdetW0 = float(np.sum(np.log(np.diag(Vinv))))
        self._B0 = pack_lower(np.linalg.cholesky(self.coef_prec))
        self._Y0 = np.ascontiguousarray(self.coef_prec @ self.prior_mean.T)  # S x L
        self._logdetB0 = float(np.linalg.slogdet(self.coef_prec)[1])
        # lgamma((nu+n+1)/2) - lgamma((nu+n-L+1)/2) by observed count n: two lgamma calls per hypothesis per
        # frame would cost as much as the rest of a small model's update.
        n_obs = np.arange(LGAMMA_TABLE_SIZE)
        self._lgamma_table = gammaln((self.nu + n_obs + 1) / 2) - gammaln((self.nu + n_obs - L + 1) / 2)
        # A hypothesis that has seen every frame of its segment has B_hat = B + sum_{j<n} tau_j tau_j^T, a
        # function of n alone: tabulate the gain g_n = B_hat_n^-1 tau_n, c_n = 1 + tau_n^T g_n, log c_n and the
        # factor of B_hat_n, so such hypotheses skip the S x S work. Hypotheses with a missing frame (or longer
        # than the table) keep their own factor, taken from the table at the moment they leave it.
        self._reg_chol, self._reg_g, self._reg_c, self._reg_logc = regular_tables(
            self._B0, self.S, self.dt, REGULAR_TABLE_SIZE)

    # ---- statistics -----------------------------------------------------------------------------------
    def new_stats(self, capacity: int) -> Stats:
        H = slot_capacity(capacity)
        return {
            "W": _slot_rows(self._W0[:, None], H),
            "logdetW": np.full(H, self._logdetW0),
            "B": _slot_rows(self._B0[:, None], H),
            "Y": _slot_rows(self._Y0[:, :, None], H),
            "n": np.zeros(H),
            "own_B": np.zeros(H),   # 1.0: B holds this hypothesis' own factor; 0.0: it is read from the table
        }

    def reset(self, stats: Stats, slot: int) -> None:
        stats["W"][:, slot] = self._W0
        stats["logdetW"][slot] = self._logdetW0
        stats["B"][:, slot] = self._B0
        stats["Y"][:, :, slot] = self._Y0
        stats["n"][slot] = 0.0
        stats["own_B"][slot] = 0.0

    def step(self, stats: Stats, n: int, frames: np.ndarray, rel: np.ndarray, out: np.ndarray) -> None:
        args = (stats["W"], stats["logdetW"], stats["B"], stats["Y"], stats["n"], stats["own_B"], n)
        tables = (self._lgamma_table, self._reg_chol, self._reg_g, self._reg_c, self._reg_logc)
        if frames.ndim == 2:
            gw_step_per_slot(*args, frames, rel, self.dt, self.nu, *tables, out)
        elif np.isnan(frames[0]):
            out[:n] = 0.0   # a missing frame: no likelihood term; the hypotheses leave the gain table
            gw_leave_table(stats["B"], stats["n"], stats["own_B"], n, self._reg_chol)
        else:
            gw_step_shared(*args, frames, rel, self.dt, self.nu, *tables, out)

    def filter_block(self, stats: Stats, X: np.ndarray, f, Q: np.ndarray, totals: np.ndarray) -> tuple[int, int]:
        """Compiled fast path of OnlineSegmenter for this model (see gw_filter_block); f: its FilterArrays."""
        return gw_filter_block(X, stats["W"], stats["logdetW"], stats["B"], stats["Y"], stats["n"], stats["own_B"],
                               self._W0, self._logdetW0, self._B0, self._Y0, self.dt, self.nu, self._lgamma_table,
                               self._reg_chol, self._reg_g, self._reg_c, self._reg_logc,
                               f.logw, f.runlen, f.rel, f.logpred, f.moves, f.ring, f.n, f.t, f.log_h, f.log_1mh,
                               f.max_keep, f.log_threshold, Q, totals)

    def lane_handle(self, stats: Stats, arrays) -> tuple:
        """One stream's entry for gw_filter_lane: its statistics, this model's tables and the segmenter's
        arrays (arrays: the segmenter's LaneArrays), in the order the kernel reads them."""
        return (stats["W"], stats["logdetW"], stats["B"], stats["Y"], stats["n"], stats["own_B"],
                self._W0, self._logdetW0, self._B0, self._Y0, self.dt, self.nu, self._lgamma_table,
                self._reg_chol, self._reg_g, self._reg_c, self._reg_logc, *arrays)

    @staticmethod
    def lane_kernel(handles, jobs, Xflat, Qflat, totals) -> None:
        gw_filter_lane(handles, jobs, Xflat, Qflat, totals)

    def scatter_matrix(self, stats: Stats, slot: int) -> np.ndarray:
        """W = V^-1 + U of one hypothesis, rebuilt from its L D L^T factors (for tests and diagnostics)."""
        M = unpack_lower(stats["W"][:, slot], self.dims)
        unit = np.tril(M, -1) + np.eye(self.dims)
        return unit @ np.diag(np.diag(M)) @ unit.T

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


# error_model="numpy": no Python-style zero-division checks, which would stop LLVM from vectorising the loops
# over hypotheses. Of fastmath only "contract" (fused multiply-add) is allowed: no reassociation, and NaN
# tests (missing frames) keep working.
@njit(cache=True, error_model="numpy", fastmath={"contract"})
def gw_core(W, logdetW, Bc, Y, nobs, own_B, n, xs, w, rel, dt, nu, lgamma_table, reg_chol, reg_g, reg_c,
            reg_logc, out):
    """Score and absorb one frame into hypotheses 0..n-1 (see the module docstring for the maths).

    xs[:, h] is slot h's frame, or xs has one column: the same frame for every slot (the online case, which
    then reads one number per channel instead of an L x n copy). w[h] is 1.0 if slot h's frame is observed,
    0.0 if missing (then its frame must be 0). Every loop nest over all hypotheses runs with the slot
    innermost (unit stride) and without branches, so it vectorises. A missing frame enters with weight 0:
    zero prediction error leaves W exactly unchanged. The S x S work is done only for hypotheses outside the
    gain table (see GaussWishartPoly.__init__).

    Each hypothesis goes through exactly the same floating-point operations in the same order as the plain
    column-by-column loops (tests/service/models/test_gw_kernel_speed_equivalence.py holds the two to the same
    bits); only the order in which the hypotheses' (independent) work is interleaved was chosen for speed.
    """
    S = Y.shape[0]
    L = Y.shape[1]
    n_reg = reg_g.shape[0]
    tau = np.empty((S, n))
    g = np.empty((S, n))
    c = np.empty(n)
    logc = np.empty(n)
    v = np.empty((L, n))
    a0 = np.empty(n)
    a_run = np.empty(n)
    pivot0 = np.empty(n)
    beta0 = np.empty(n)
    pivot1 = np.empty(n)
    beta1 = np.empty(n)
    own = np.empty(n, dtype=np.int64)
    n_own = 0

    for h in range(n):
        tau[0, h] = 1.0
    for s in range(1, S):
        for h in range(n):
            tau[s, h] = tau[s - 1, h] * (rel[h] * dt)
    for h in range(n):
        j = rel[h] if rel[h] < n_reg else n_reg - 1
        for s in range(S):
            g[s, h] = reg_g[j, s]
        c[h] = reg_c[j]
        logc[h] = reg_logc[j]
        if own_B[h] != 0.0 or rel[h] >= n_reg:
            own[n_own] = h
            n_own += 1
    # Hypotheses with their own factor: g = B_hat^-1 tau by a forward and a back solve with it.
    for a in range(n_own):
        h = own[a]
        if own_B[h] == 0.0:   # leaving the table now (the segment has grown past it)
            for p in range(Bc.shape[0]):
                Bc[p, h] = reg_chol[int(nobs[h]), p]
            own_B[h] = 1.0
        for s in range(S):
            g[s, h] = tau[s, h]
        for k in range(S):
            dk = diag_offset(k, S)
            g[k, h] /= Bc[dk, h]
            for i in range(k + 1, S):
                g[i, h] -= Bc[dk + i - k, h] * g[k, h]
        for k in range(S - 1, -1, -1):
            dk = diag_offset(k, S)
            for i in range(k + 1, S):
                g[k, h] -= Bc[dk + i - k, h] * g[i, h]
            g[k, h] /= Bc[dk, h]
        acc = 1.0
        for s in range(S):
            acc += tau[s, h] * g[s, h]
        c[h] = acc
        logc[h] = math.log(acc)
    for h in range(n):
        a0[h] = w[h] / c[h]          # 0 for a missing frame: the update below then changes nothing
        a_run[h] = a0[h]
    # v = (x - Y^T g) * w: the prediction error (0 if missing);
    # Y += tau x^T in the same pass (after its old value has been used).
    shared = xs.shape[1] == 1
    for l in range(L):
        if shared:
            x = xs[l, 0]
            for h in range(n):
                v[l, h] = x
            for s in range(S):
                for h in range(n):
                    y_old = Y[s, l, h]
                    v[l, h] -= y_old * g[s, h]
                    Y[s, l, h] = y_old + tau[s, h] * x
        else:
            for h in range(n):
                v[l, h] = xs[l, h]
            for s in range(S):
                for h in range(n):
                    y_old = Y[s, l, h]
                    v[l, h] -= y_old * g[s, h]
                    Y[s, l, h] = y_old + tau[s, h] * xs[l, h]
        for h in range(n):
            v[l, h] *= w[h]
    # W = L D L^T (unit lower L, diagonal D, packed with D on the diagonal) gets the rank-one update
    # W' = W + a z z^T, z = x - Y^T g, a = 1/c, by Gill, Golub, Murray & Saunders (1974), method C: no square
    # roots, one division per column. It also yields the quadratic form: a_final = a * prod_k d_k / d_k', so
    # |W'|/|W| = a / a_final = 1 + e^T W^-1 e / c (the matrix determinant lemma): no separate solve.
    # Per column k: d_k' = d_k + a p^2 (p = z_k), beta = p a / d_k', a *= d_k / d_k', and every row i > k
    # takes z_i -= p L_ik, L_ik += beta z_i. The update is bound by memory traffic (W is 0.95 MB at L=30,
    # n=256), so columns go in pairs: one pass over h does both pivots of the pair and row k+1 under column
    # k, then each row below the pair takes both columns' updates in one pass (z_i stays in a register in
    # between), which halves the passes over v. The pivots are copied to arrays of their own so that a row
    # loop never reads one row of v while writing another (rows LLVM cannot prove distinct).
    # Measured at L=30, n=257 and kept out: blocks of 4 columns or 2 x 2 (no faster), hypotheses in chunks
    # that keep v in L1 (slower: short loops, worse prefetch), 512-bit vectors (slower).
    k = 0
    while k + 1 < L:
        d0 = diag_offset(k, L)
        d1 = diag_offset(k + 1, L)
        for h in range(n):
            a = a_run[h]
            p = v[k, h]
            d_old = W[d0, h]
            d_new = d_old + a * p * p
            rd = 1.0 / d_new
            b = p * a * rd
            a = a * d_old * rd
            W[d0, h] = d_new
            z = v[k + 1, h] - p * W[d0 + 1, h]     # row k+1 under column k: the pivot of column k+1
            W[d0 + 1, h] += b * z
            pivot0[h] = p
            beta0[h] = b
            d_old = W[d1, h]
            d_new = d_old + a * z * z
            rd = 1.0 / d_new
            beta1[h] = z * a * rd
            a_run[h] = a * d_old * rd
            W[d1, h] = d_new
            pivot1[h] = z
        for i in range(k + 2, L):
            r0 = d0 + i - k
            r1 = d1 + i - k - 1
            for h in range(n):
                z = v[i, h] - pivot0[h] * W[r0, h]
                W[r0, h] += beta0[h] * z
                z = z - pivot1[h] * W[r1, h]
                W[r1, h] += beta1[h] * z
                v[i, h] = z
        k += 2
    if k < L:   # odd L: the last column alone (no rows below it)
        dk = diag_offset(k, L)
        for h in range(n):
            d_old = W[dk, h]
            p = v[k, h]
            d_new = d_old + a_run[h] * p * p
            rd = 1.0 / d_new
            a_run[h] = a_run[h] * d_old * rd
            W[dk, h] = d_new
    n_table = lgamma_table.shape[0]
    half_l = 0.5 * L
    for h in range(n):
        k_obs = int(nobs[h])
        nh = nu + nobs[h]
        if k_obs < n_table:
            gam = lgamma_table[k_obs]
        else:
            gam = math.lgamma(0.5 * (nh + 1.0)) - math.lgamma(0.5 * (nh - L + 1.0))
        miss = 1.0 - w[h]
        grow = math.log((a0[h] + miss) / (a_run[h] + miss))   # log1p(e^T W^-1 e / c); 0 for a missing frame
        lp = gam - half_l * (LOG_PI + logc[h]) - 0.5 * logdetW[h] - 0.5 * (nh + 1.0) * grow
        out[h] = lp * w[h]
        logdetW[h] += grow
        nobs[h] += w[h]
    # B_hat += tau tau^T (a rank-one update of the factor) only for hypotheses with their own factor.
    # A hypothesis in the table that misses a frame takes its factor from the table.
    for h in range(n):
        if w[h] == 0.0 and own_B[h] == 0.0:
            for p in range(Bc.shape[0]):
                Bc[p, h] = reg_chol[int(nobs[h]), p]
            own_B[h] = 1.0
    for a in range(n_own):
        h = own[a]
        if w[h] == 0.0:
            continue
        _chol_rank_one(Bc, h, tau[:, h])


@njit(cache=True, error_model="numpy")
def _chol_rank_one(F, h, x):
    """F[:, h] (packed lower factor of M) becomes the factor of M + x x^T; x is consumed."""
    S = x.shape[0]
    for k in range(S):
        dk = diag_offset(k, S)
        lkk = F[dk, h]
        r = math.sqrt(lkk * lkk + x[k] * x[k])
        c_ = r / lkk
        s_ = x[k] / lkk
        F[dk, h] = r
        for i in range(k + 1, S):
            new = (F[dk + i - k, h] + s_ * x[i]) / c_
            F[dk + i - k, h] = new
            x[i] = c_ * x[i] - s_ * new


def regular_tables(B0, S, dt, size):
    """Factor of B_hat_n (n = 0..size), gain g_n, c_n and log c_n for fully observed segments (batched)."""
    B = unpack_lower(B0, S)
    B = B @ B.T
    tau = (np.arange(size + 1)[:, None] * dt) ** np.arange(S)[None, :]          # (size+1) x S
    outer = tau[:, :, None] * tau[:, None, :]
    B_hat = B + np.concatenate([np.zeros((1, S, S)), np.cumsum(outer[:-1], axis=0)])   # B_hat_n, n = 0..size
    chol = np.linalg.cholesky(B_hat)
    z = np.linalg.solve(chol[:-1], tau[:-1, :, None])
    g = np.linalg.solve(np.swapaxes(chol[:-1], 1, 2), z)[:, :, 0]
    c = 1.0 + np.einsum("ns,ns->n", tau[:-1], g)
    rows, cols = np.tril_indices(S)
    order = np.lexsort((rows, cols))                       # column-major packing, as in packed.py
    packed = chol[:, rows[order], cols[order]]
    return np.ascontiguousarray(packed), np.ascontiguousarray(g), c, np.log(c)


@njit(cache=True)
def gw_leave_table(Bc, nobs, own_B, n, reg_chol):
    """A frame every hypothesis misses: those reading the gain table take their own factor from it."""
    for h in range(n):
        if own_B[h] == 0.0:
            for p in range(Bc.shape[0]):
                Bc[p, h] = reg_chol[int(nobs[h]), p]
            own_B[h] = 1.0


@njit(cache=True)
def gw_step_shared(W, logdetW, Bc, Y, nobs, own_B, n, x, rel, dt, nu, lgamma_table, reg_chol, reg_g, reg_c,
                   reg_logc, out):
    """The online case: the same observed frame x (L,) for slots 0..n-1 (gw_core reads its one column)."""
    L = x.shape[0]
    xs = np.empty((L, 1))
    for l in range(L):
        xs[l, 0] = x[l]
    gw_core(W, logdetW, Bc, Y, nobs, own_B, n, xs, np.ones(n), rel, dt, nu, lgamma_table, reg_chol, reg_g, reg_c,
            reg_logc, out)


@njit(cache=True)
def gw_step_per_slot(W, logdetW, Bc, Y, nobs, own_B, n, frames, rel, dt, nu, lgamma_table, reg_chol, reg_g,
                     reg_c, reg_logc, out):
    """Segment tables: slot h gets frames[h]; rows with NaN are missing."""
    L = frames.shape[1]
    xs = np.zeros((L, n))
    w = np.zeros(n)
    for h in range(n):
        if not math.isnan(frames[h, 0]):
            w[h] = 1.0
            for l in range(L):
                xs[l, h] = frames[h, l]
    gw_core(W, logdetW, Bc, Y, nobs, own_B, n, xs, w, rel, dt, nu, lgamma_table, reg_chol, reg_g, reg_c, reg_logc,
            out)


@njit(cache=True, nogil=True)
def gw_filter_block(X, W, logdetW, Bc, Y, nobs, own_B, W0, logdetW0, B0, Y0, dt, nu, lgamma_table,
                    reg_chol, reg_g, reg_c, reg_logc,
                    logw, runlen, rel, logpred, moves, ring, n, t0, log_h, log_1mh, max_keep, log_threshold,
                    Q, totals):
    """The whole online filter step for a block of frames, compiled in one piece (no Python per frame).

    Mirrors OnlineSegmenter._advance exactly (the tests hold the two paths to the same numbers). Stops early
    when the slots are full (unbounded mode) so that Python can grow them; returns (n, frames done).
    totals[0] += log evidence, totals[1] += pruned mass, totals[2] += missing frames.
    """
    capacity = logw.shape[0]
    T = X.shape[0]
    for i in range(T):
        if n + 1 > capacity:
            return n, i
        x = X[i]
        for p in range(W0.shape[0]):
            W[p, n] = W0[p]
        logdetW[n] = logdetW0
        for p in range(B0.shape[0]):
            Bc[p, n] = B0[p]
        for s_ in range(Y0.shape[0]):
            for l in range(Y0.shape[1]):
                Y[s_, l, n] = Y0[s_, l]
        nobs[n] = 0.0
        own_B[n] = 0.0
        for j in range(n):
            rel[j] = runlen[j] + 1
        rel[n] = 0
        missing = math.isnan(x[0])
        if missing:
            for j in range(n + 1):
                logpred[j] = 0.0
            gw_leave_table(Bc, nobs, own_B, n + 1, reg_chol)
        else:
            gw_step_shared(W, logdetW, Bc, Y, nobs, own_B, n + 1, x, rel, dt, nu, lgamma_table, reg_chol, reg_g,
                           reg_c, reg_logc, logpred)
        totals[0] += reweight(logw, runlen, n, logpred, log_h, log_1mh)
        n += 1
        if n > max_keep or log_threshold > -math.inf:
            n, n_moves, dropped = prune(logw, runlen, n, max_keep, log_threshold, moves)
            for k in range(n_moves):
                src = moves[k, 0]
                dst = moves[k, 1]
                for p in range(W.shape[0]):
                    W[p, dst] = W[p, src]
                logdetW[dst] = logdetW[src]
                for p in range(Bc.shape[0]):
                    Bc[p, dst] = Bc[p, src]
                for s_ in range(Y.shape[0]):
                    for l in range(Y.shape[1]):
                        Y[s_, l, dst] = Y[s_, l, src]
                nobs[dst] = nobs[src]
                own_B[dst] = own_B[src]
            totals[1] += dropped
        lag_step(logw, runlen, n, t0 + i, log_h, ring, Q[i])
        if missing:
            totals[2] += 1.0
    return n, T


@njit(cache=True, nogil=True)
def gw_filter_lane(handles, jobs, Xflat, Qflat, totals):
    """gw_filter_block for many streams' frames in one call, without the GIL (the inputs: kernels/lane_jobs.py).

    Job j runs stream handles[jobs[j, job.SLOT]] (a lane_handle tuple) over its frames in Xflat (rows of L values)
    and writes its q rows (D+1 values) into Qflat.
    """
    for j in range(jobs.shape[0]):
        h = handles[jobs[j, job.SLOT]]
        L = h[9].shape[1]
        width = h[22].shape[1]
        n, t0, go = lane_job_start(j, jobs, totals, L)
        if not go:
            continue
        x0, x1, q0, q1 = jobs[j, job.X0], jobs[j, job.X1], jobs[j, job.Q0], jobs[j, job.Q1]
        X = Xflat[x0:x1].reshape(((x1 - x0) // L, L))
        Q = Qflat[q0:q1].reshape(((q1 - q0) // width, width))
        n, k = gw_filter_block(X, h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8], h[9], h[10], h[11],
                               h[12], h[13], h[14], h[15], h[16], h[17], h[18], h[19], h[20], h[21], h[22],
                               n, t0, h[23], h[24], h[25], h[26], Q, totals[j])
        jobs[j, job.N] = n
        jobs[j, job.DONE] = k
