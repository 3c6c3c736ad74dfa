"""Offline segmentation with the engine's real observation models.

Brute force uses each model's closed-form ``segment_loglik`` on every segment of every segmentation; the
offline code only ever sees ``segment_loglik_table`` (the rank-one recursion), so agreement checks both the
recursion-to-table path and the sum-product. The online engine with lag D >= T and no pruning must give the
renewal smoother's boundary marginals exactly.
"""
from __future__ import annotations

import numpy as np
import pytest

from actseg.service import BernoulliBeta, GaussWishartPoly, OnlineSegmenter
from actseg.service.offline import BayesianBinning, RenewalSmoother
from tests.reference.offline_bruteforce import (binning_prior, boundary_marginals, enumerate_posterior, evidence_by_count,
                                renewal_prior, segment_marginals)


def piecewise_poly(rng, T, L, starts, dt, noise=0.05):
    """Piecewise cubic joint-angle-like traces, a fresh random polynomial from each start."""
    X = np.empty((T, L))
    edges = [0, *starts, T]
    for a, b in zip(edges[:-1], edges[1:]):
        t = np.arange(b - a)[:, None] * dt
        coef = rng.normal(0, 1.0, (4, L)) * np.array([1.0, 2.0, 4.0, 8.0])[:, None]
        X[a:b] = coef[0] + t * coef[1] + t ** 2 * coef[2] + t ** 3 * coef[3]
    return X + rng.normal(0, noise, X.shape)


def model_seg_loglik(model, X):
    """The closed form on frames c..e, memoised (2^(T-1) segmentations share T(T+1)/2 segments)."""
    memo = {}

    def f(c, e):
        if (c, e) not in memo:
            memo[c, e] = model.segment_loglik(X[c:e + 1])
        return memo[c, e]
    return f


def gw(L=2, order=2, dt=0.05):
    return GaussWishartPoly(dims=L, order=order, dt=dt, noise_sd=0.1, coef_var=50.0)


def cases():
    rng = np.random.default_rng(4)
    X1 = piecewise_poly(rng, 11, 2, [5], 0.05, noise=0.1)
    X2 = piecewise_poly(rng, 10, 3, [3, 7], 0.05, noise=0.1)
    X2[[4, 8]] = np.nan                                            # missing frames keep their time
    B = (rng.random((12, 3)) < np.r_[np.full(5, 0.1), np.full(7, 0.7)][:, None]).astype(float)
    return [
        ("gw-order2", gw(2, 2), X1, 11, None),
        ("gw-order0-banded", gw(2, 0), X1, 6, 4),
        ("gw-missing", gw(3, 1), X2, 9, 6),
        ("bernoulli", BernoulliBeta(dims=3, gamma=0.7, delta=1.3), B, 11, None),
        ("bernoulli-banded", BernoulliBeta(dims=3), B, 5, 7),
    ]


@pytest.mark.parametrize("name,model,X,M_max,Lmax", cases(), ids=[c[0] for c in cases()])
def test_binning_with_real_models_equals_enumeration(name, model, X, M_max, Lmax):
    T = X.shape[0]
    f = model_seg_loglik(model, X)
    if Lmax is not None:
        f_full = f
        f = lambda c, e: f_full(c, e) if e - c + 1 <= Lmax else -np.inf  # noqa: E731
    segs, logpost, Z = enumerate_posterior(T, f, binning_prior(T, M_max))
    res = BayesianBinning(model, max_boundaries=M_max, max_segment_len=Lmax).fit(X)
    assert res.T == T
    assert res.log_evidence == pytest.approx(Z, abs=1e-9 * max(1, abs(Z)))
    np.testing.assert_allclose(res.boundary_prob, boundary_marginals(T, segs, logpost), atol=1e-9, rtol=0)
    log_ev_M, best = evidence_by_count(T, M_max, segs, f)
    fin = np.isfinite(log_ev_M)
    np.testing.assert_allclose(res.log_evidence_M[fin], log_ev_M[fin], atol=1e-9 * max(1, abs(Z)), rtol=0)
    assert tuple(res.map_boundaries) == best[res.map_M]
    # the fitted trajectory: sum over segmentations of P(seg) * each segment's posterior-mean fit
    if isinstance(model, GaussWishartPoly):
        expected = np.zeros_like(X)
        for b, lp in zip(segs, logpost):
            edges = [0, *b, T]
            for s, e in zip(edges[:-1], edges[1:]):
                expected[s:e] += np.exp(lp) * posterior_mean_fit(model, X[s:e])
        np.testing.assert_allclose(res.predictive_trajectory(X), expected, atol=1e-9, rtol=1e-9)


def posterior_mean_fit(model, Xs):
    """A_hat tau(t) for every frame of one segment, by a direct ridge solve (missing rows skipped)."""
    n = Xs.shape[0]
    F = (np.arange(n) * model.dt)[:, None] ** np.arange(model.order + 1)[None, :]
    obs = ~np.isnan(Xs).any(axis=1)
    B = model.coef_prec
    A_hat = np.linalg.solve(B + F[obs].T @ F[obs], B @ model.prior_mean.T + F[obs].T @ Xs[obs]).T
    return F @ A_hat.T


def test_bernoulli_trajectory_is_the_posterior_event_rate():
    rng = np.random.default_rng(8)
    T = 10
    X = (rng.random((T, 4)) < np.r_[np.full(4, 0.1), np.full(6, 0.8)][:, None]).astype(float)
    model = BernoulliBeta(dims=4, gamma=1.0, delta=2.0)
    segs, logpost, _ = enumerate_posterior(T, model_seg_loglik(model, X), binning_prior(T, T - 1))
    expected = np.zeros(T)
    for b, lp in zip(segs, logpost):
        edges = [0, *b, T]
        for s, e in zip(edges[:-1], edges[1:]):
            expected[s:e] += np.exp(lp) * (1.0 + X[s:e].sum()) / (3.0 + X[s:e].size)
    traj = BayesianBinning(model, max_boundaries=T - 1).fit(X).predictive_trajectory(X)
    np.testing.assert_allclose(traj, np.repeat(expected[:, None], 4, axis=1), atol=1e-12)


@pytest.mark.parametrize("name,model,X,_M,Lmax", cases(), ids=[c[0] for c in cases()])
@pytest.mark.parametrize("h", [0.1, 0.6])
def test_renewal_with_real_models_equals_enumeration(name, model, X, _M, Lmax, h):
    T = X.shape[0]
    f = model_seg_loglik(model, X)
    if Lmax is not None:
        f_full = f
        f = lambda c, e: f_full(c, e) if e - c + 1 <= Lmax else -np.inf  # noqa: E731
    segs, logpost, Z = enumerate_posterior(T, f, renewal_prior(T, h))
    res = RenewalSmoother(model, hazard=h, max_segment_len=Lmax).fit(X)
    assert res.log_evidence == pytest.approx(Z, abs=1e-9 * max(1, abs(Z)))
    np.testing.assert_allclose(res.boundary_prob, boundary_marginals(T, segs, logpost), atol=1e-9, rtol=0)
    np.testing.assert_allclose(np.exp(res.segment_logpost()), segment_marginals(T, res.max_segment_len, segs,
                                                                                logpost), atol=1e-9, rtol=0)
    assert tuple(res.map_boundaries) == segs[int(np.argmax(logpost))]


@pytest.mark.parametrize("h,missing", [(1 / 30, False), (0.2, False), (1 / 30, True)])
def test_online_lag_at_least_T_equals_the_renewal_smoother(h, missing):
    """q_{T-1}(T-1-b) of the exact online filter is P(b starts a segment | all data) = the smoother's marginal."""
    rng = np.random.default_rng(21)
    T, L = 160, 3
    model = GaussWishartPoly(dims=L, order=3, dt=1 / 120, noise_sd=0.05)
    X = piecewise_poly(rng, T, L, [40, 75, 120], 1 / 120, noise=0.05)
    if missing:
        X[[10, 11, 76, 130]] = np.nan
    D = T + 5
    seg = OnlineSegmenter(model, hazard=h, lag=D, max_hypotheses=None, on_nan="missing")
    Q = seg.run(X)
    online = np.array([Q[T - 1, T - 1 - b] for b in range(T)])
    online[0] = 0.0                                     # frame 0 always starts a segment; not a boundary
    res = RenewalSmoother(model, hazard=h).fit(X)
    np.testing.assert_allclose(res.boundary_prob, online, atol=1e-9, rtol=0)
    assert res.log_evidence == pytest.approx(seg.log_evidence, rel=1e-10)
    assert Q[T - 1, T - 1] == pytest.approx(1.0, abs=1e-12)
    # and the data's real boundaries are where the posterior puts its mass
    assert all(res.boundary_prob[b - 2:b + 3].sum() > 0.9 for b in (40, 75, 120))


def test_binning_finds_the_boundaries_of_a_piecewise_cubic():
    rng = np.random.default_rng(2)
    T, L, dt = 720, 4, 1 / 120
    truth = [100, 230, 310, 450, 600]
    model = GaussWishartPoly(dims=L, order=3, dt=dt, noise_sd=0.05)
    X = piecewise_poly(rng, T, L, truth, dt, noise=0.05)
    res = BayesianBinning(model, max_boundaries=30, max_segment_len=240).fit(X)
    assert res.map_M == len(truth)
    assert np.abs(np.array(res.map_boundaries) - truth).max() <= 2
    assert res.posterior_M[len(truth)] > 0.5
    for b in truth:
        assert res.boundary_prob[b - 3:b + 4].sum() > 0.9
    assert res.boundary_prob.sum() == pytest.approx(res.expected_boundaries, rel=1e-9)
    samples = res.sample(200, np.random.default_rng(0))
    assert np.mean([len(s) for s in samples]) == pytest.approx(res.expected_boundaries, abs=0.3)
    traj = res.predictive_trajectory(X)
    clean = np.abs(traj - X)
    assert np.median(clean) < 0.06                      # the fit follows the data within the noise
