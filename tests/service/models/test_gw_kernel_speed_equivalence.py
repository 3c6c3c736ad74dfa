"""gw_core, the daemon's hot loop, against the kernel it replaced: the same bits, not merely close numbers.

The speed-ups in gw_core (the online frame read as one column instead of an L x n copy; the rank-one update
of W's L D L^T factor taken two columns per pass) reorder work across hypotheses, never the operations of one
hypothesis. So Q, the log evidence and every array of the filter state must come out bit for bit as from the
plain column-by-column kernel, which is kept below verbatim as the reference (run through the Python
per-frame path of OnlineSegmenter, so the compiled block path is checked against it at the same time).
"""
import math

import numpy as np
import pytest
from numba import njit

from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.models.gauss_wishart_poly import LOG_PI, _chol_rank_one, gw_leave_table
from actseg.service.models.packed import diag_offset


# ---- the reference: gw_core and its two callers as they were before the speed-ups -------------------------
@njit(cache=True, error_model="numpy", fastmath={"contract"})
def _reference_core(W, logdetW, Bc, Y, nobs, own_B, n, xs, w, rel, dt, nu, lgamma_table, reg_chol, reg_g,
                    reg_c, reg_logc, out):
    """gw_core as of commit a2db88a (before the column pairs), verbatim below this line."""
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
    beta = np.empty(n)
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
    for l in range(L):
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
    # Rows go in pairs so that a column's p and beta are loaded once for two rows.
    for k in range(L):
        dk = diag_offset(k, L)
        for h in range(n):
            d_old = W[dk, h]
            p = v[k, h]
            d_new = d_old + a_run[h] * p * p
            rd = 1.0 / d_new
            beta[h] = p * a_run[h] * rd
            a_run[h] = a_run[h] * d_old * rd
            W[dk, h] = d_new
        i = k + 1
        while i + 1 < L:
            a = dk + i - k
            for h in range(n):
                p = v[k, h]
                b = beta[h]
                z0 = v[i, h] - p * W[a, h]
                z1 = v[i + 1, h] - p * W[a + 1, h]
                v[i, h] = z0
                v[i + 1, h] = z1
                W[a, h] += b * z0
                W[a + 1, h] += b * z1
            i += 2
        if i < L:
            a = dk + i - k
            for h in range(n):
                z0 = v[i, h] - v[k, h] * W[a, h]
                v[i, h] = z0
                W[a, h] += beta[h] * z0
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


@njit(cache=True)
def _reference_step_shared(W, logdetW, Bc, Y, nobs, own_B, n, x, rel, dt, nu, lgamma_table, reg_chol, reg_g,
                           reg_c, reg_logc, out):
    """The online case: the same observed frame x (L,) for slots 0..n-1."""
    L = x.shape[0]
    xs = np.empty((L, n))
    for l in range(L):
        xl = x[l]
        for h in range(n):
            xs[l, h] = xl
    _reference_core(W, logdetW, Bc, Y, nobs, own_B, n, xs, np.ones(n), rel, dt, nu, lgamma_table, reg_chol, reg_g,
                    reg_c, reg_logc, out)


@njit(cache=True)
def _reference_step_per_slot(W, logdetW, Bc, Y, nobs, own_B, n, frames, rel, dt, nu, lgamma_table, reg_chol,
                             reg_g, reg_c, reg_logc, out):
    """Segment tables: slot h gets frames[h]; rows with NaN are missing."""
    L = frames.shape[1]
    xs = np.zeros((L, n))
    w = np.zeros(n)
    for h in range(n):
        if not math.isnan(frames[h, 0]):
            w[h] = 1.0
            for l in range(L):
                xs[l, h] = frames[h, l]
    _reference_core(W, logdetW, Bc, Y, nobs, own_B, n, xs, w, rel, dt, nu, lgamma_table, reg_chol, reg_g, reg_c,
                    reg_logc, out)


class ReferenceGaussWishartPoly(GaussWishartPoly):
    """The same model stepping with the reference kernel; no compiled filter block, so OnlineSegmenter takes
    its Python per-frame path (model.step) for it."""
    filter_block = None

    def step(self, stats, n, frames, rel, out):
        args = (stats["W"], stats["logdetW"], stats["B"], stats["Y"], stats["n"], stats["own_B"], n)
        tables = (self._lgamma_table, self._reg_chol, self._reg_g, self._reg_c, self._reg_logc)
        if frames.ndim == 2:
            _reference_step_per_slot(*args, frames, rel, self.dt, self.nu, *tables, out)
        elif np.isnan(frames[0]):
            out[:n] = 0.0
            gw_leave_table(stats["B"], stats["n"], stats["own_B"], n, self._reg_chol)
        else:
            _reference_step_shared(*args, frames, rel, self.dt, self.nu, *tables, out)


def assert_same_bits(a, b):
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape and a.dtype == b.dtype
    if a.dtype.kind == "f":
        np.testing.assert_array_equal(a.view(np.uint64), b.view(np.uint64))   # -0.0 != 0.0, NaN == same NaN
    else:
        np.testing.assert_array_equal(a, b)


def assert_same_state(fast: OnlineSegmenter, ref: OnlineSegmenter):
    a, b = fast.get_state(), ref.get_state()
    assert a.keys() == b.keys()
    for key in a:
        if isinstance(a[key], np.ndarray):
            assert_same_bits(a[key], b[key])
        elif isinstance(a[key], float):
            assert a[key].hex() == b[key].hex(), key
        else:
            assert a[key] == b[key], key


def piecewise_cubics(rng, T, L, seg_len, dt=1 / 120, noise=0.02):
    X = np.empty((T, L))
    start = 0
    while start < T:
        n = int(rng.integers(seg_len // 2, seg_len * 3 // 2))
        t = np.arange(n)[:, None] * dt
        coef = rng.normal(0, 1, (4, L)) * np.array([0.5, 1.0, 2.0, 2.0])[:, None]
        X[start:start + n] = (coef[0] + coef[1] * t + coef[2] * t ** 2 + coef[3] * t ** 3)[: T - start]
        start += n
    return X + rng.normal(0, noise, X.shape)


def run_both(model_kw, X, blocks, **seg_kw):
    """The new kernel through the compiled block path (in blocks of the given sizes) and the reference through
    the Python per-frame path; returns both segmenters after asserting that Q matched frame for frame."""
    fast = OnlineSegmenter(GaussWishartPoly(**model_kw), **seg_kw)
    ref = OnlineSegmenter(ReferenceGaussWishartPoly(**model_kw), **seg_kw)
    edges = np.cumsum([0] + list(blocks))
    assert edges[-1] == X.shape[0]
    Q_fast = np.concatenate([fast.run(X[a:b]) for a, b in zip(edges[:-1], edges[1:])])
    Q_ref = ref.run(X)
    assert_same_bits(Q_fast, Q_ref)
    return fast, ref


@pytest.mark.parametrize("threshold", [None, 1e-12])     # None: a full set of 48; 1e-12: n varies frame to frame
@pytest.mark.parametrize("L,K", [(1, 0), (2, 1), (3, 3), (7, 4), (30, 3)])   # odd L: a last column alone
def test_online_filter_is_bitwise_the_reference_with_pruning_and_missing_frames(L, K, threshold):
    rng = np.random.default_rng(100 + L * 10 + K)
    T = 400
    X = piecewise_cubics(rng, T, L, seg_len=70)
    X[[37, 38, 39, 150, 151, 152, 153, 154, 290]] = np.nan     # missing runs: hypotheses leave the gain table
    fast, ref = run_both(dict(dims=L, order=K, dt=1 / 120, noise_sd=0.05), X, [1, 2, 61, 200, 136],
                         hazard=1 / 100, lag=25, max_hypotheses=48, prune_threshold=threshold, on_nan="missing")
    assert_same_state(fast, ref)
    assert fast.missing_frames == 9 and fast.pruned_mass > 0
    assert fast.n == 48 if threshold is None else fast.n < 48
    # the state carries on identically: a frame more by update() (compiled) against the reference path
    x = X[5] + 0.01
    assert_same_bits(fast.update(x).lag_probs, ref.update(x).lag_probs)
    assert_same_state(fast, ref)


def test_hot_path_size_is_bitwise_the_reference():
    """The daemon's configuration (L=30, order 3, 256 hypotheses) once the hypothesis set is full."""
    rng = np.random.default_rng(7)
    X = piecewise_cubics(rng, 420, 30, seg_len=120)
    X[[300, 301]] = np.nan
    fast, ref = run_both(dict(dims=30, order=3, dt=1 / 120), X, [300, 1, 119], hazard=1 / 120, lag=30,
                         max_hypotheses=256, on_nan="missing")
    assert fast.n == 256
    assert_same_state(fast, ref)


def test_segments_longer_than_both_tables_are_bitwise_the_reference():
    """One ~75 s segment: run lengths past REGULAR_TABLE_SIZE (own factor of B_hat, rank-one Cholesky updates)
    and observed counts past LGAMMA_TABLE_SIZE (lgamma called directly)."""
    rng = np.random.default_rng(11)
    T, L = 9000, 3
    t = np.arange(T)[:, None] / 120
    X = 0.2 + 0.01 * t - 0.0002 * t ** 2 + rng.normal(0, 0.02, (T, L))
    X[[4000, 4001, 6500]] = np.nan
    fast, ref = run_both(dict(dims=L, order=2, dt=1 / 120, noise_sd=0.05), X, [2500, 4000, 2500],
                         hazard=1 / 20000, lag=10, max_hypotheses=12, on_nan="missing")
    assert_same_state(fast, ref)
    state = fast.get_state()
    assert state["runlen"].max() == T - 1                # the whole-recording segment is still there
    assert state["stats.n"].max() > 8192 and state["stats.own_B"].sum() > 0


def test_segment_table_per_slot_frames_is_bitwise_the_reference():
    """segment_loglik_table feeds every slot its own frame (gw_step_per_slot), with missing ones."""
    rng = np.random.default_rng(3)
    X = piecewise_cubics(rng, 150, 5, seg_len=40)
    X[[10, 11, 90]] = np.nan
    kw = dict(dims=5, order=3, dt=1 / 120, noise_sd=0.05)
    assert_same_bits(GaussWishartPoly(**kw).segment_loglik_table(X, 80),
                     ReferenceGaussWishartPoly(**kw).segment_loglik_table(X, 80))
