"""The online recursion against brute-force enumeration of every segmentation (T <= 12), to 1e-9."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from actseg.service import BernoulliBeta, GaussWishartPoly, OnlineSegmenter
from tests.reference.brute_force import filtering_posterior


def piecewise(rng, T, L, switch):
    X = rng.normal(0.0, 0.2, (T, L))
    X[switch:] += 1.0
    return X.cumsum(axis=0) * 0.3


def assert_matches_brute_force(model, X, h, lag):
    seg = OnlineSegmenter(model, hazard=h, lag=lag, max_hypotheses=None)
    reference = filtering_posterior(model, X, lambda r: h, lag)
    for t, (run, q, log_z) in enumerate(reference):
        u = seg.update(X[t])
        assert u.frame == t
        got_run = np.zeros(t + 1)
        got_run[: u.run_length_probs.shape[0]] = u.run_length_probs
        np.testing.assert_allclose(got_run, run, atol=1e-9, rtol=0)
        np.testing.assert_allclose(u.lag_probs, q, atol=1e-9, rtol=0)
        assert abs(u.log_evidence - log_z) < 1e-9 * max(1.0, abs(log_z))


@pytest.mark.parametrize("L,K,h,lag,T", [(1, 0, 0.1, 3, 10), (2, 1, 0.3, 5, 11), (3, 3, 0.05, 11, 12),
                                           (4, 2, 0.5, 0, 9), (2, 4, 0.2, 20, 10)])
def test_gauss_wishart_filtering_equals_enumeration(L, K, h, lag, T):
    rng = np.random.default_rng(L * 100 + K)
    model = GaussWishartPoly(dims=L, order=K, dt=0.05, noise_sd=0.2, coef_var=10.0)
    assert_matches_brute_force(model, piecewise(rng, T, L, T // 2), h, lag)


def test_bernoulli_beta_filtering_equals_enumeration():
    rng = np.random.default_rng(5)
    X = (rng.random((11, 3)) < np.r_[np.full(6, 0.1), np.full(5, 0.8)][:, None]).astype(float)
    assert_matches_brute_force(BernoulliBeta(dims=3, gamma=0.7, delta=1.3), X, 0.15, 6)


@settings(max_examples=25, deadline=None)
@given(L=st.integers(1, 3), K=st.integers(0, 3), T=st.integers(1, 9), lag=st.integers(0, 9),
       h=st.floats(0.01, 0.9), sd=st.floats(0.05, 2.0), seed=st.integers(0, 2**31 - 1))
def test_filtering_equals_enumeration_generated(L, K, T, lag, h, sd, seed):
    rng = np.random.default_rng(seed)
    model = GaussWishartPoly(dims=L, order=K, dt=1 / 30, noise_sd=sd)
    assert_matches_brute_force(model, rng.normal(0, 1, (T, L)).cumsum(0), h, lag)


def test_missing_frames_equal_enumeration():
    """A missing frame advances time (the hazard acts on it) and contributes no likelihood term."""
    rng = np.random.default_rng(9)
    X = piecewise(rng, 11, 2, 6)
    X[[2, 7, 8], :] = np.nan
    model = GaussWishartPoly(dims=2, order=2, dt=0.1, noise_sd=0.3)
    seg = OnlineSegmenter(model, hazard=0.2, lag=10, max_hypotheses=None, on_nan="missing")
    reference = filtering_posterior(model, X, lambda r: 0.2, 10)
    for t, (run, q, log_z) in enumerate(reference):
        u = seg.update(X[t])
        assert u.missing == bool(np.isnan(X[t, 0]))
        np.testing.assert_allclose(u.lag_probs, q, atol=1e-9, rtol=0)
        assert abs(u.log_evidence - log_z) < 1e-9 * max(1, abs(log_z))
    assert seg.missing_frames == 3


def test_partially_observed_frame_is_treated_as_missing():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(8, 3))
    Y = X.copy()
    X[4, 1] = np.nan
    Y[4, :] = np.nan
    model = GaussWishartPoly(dims=3, order=1)
    a = OnlineSegmenter(model, lag=5, max_hypotheses=None, on_nan="missing").run(X)
    b = OnlineSegmenter(model, lag=5, max_hypotheses=None, on_nan="missing").run(Y)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("mean,shape,min_frames,lag", [(4.0, 3.0, 2, 11), (3.0, 1.0, 1, 5), (5.0, 8.0, 3, 0)])
def test_duration_dependent_hazard_equals_enumeration(mean, shape, min_frames, lag, compiled):
    """The generalised lag recursion (conditioning on the hazard where the earlier segment ends)."""
    from actseg.service.hazards import NegativeBinomialHazard
    hz = NegativeBinomialHazard(mean_frames=mean, shape=shape, min_frames=min_frames)
    assert hz.table_size > 1
    rng = np.random.default_rng(int(mean * 10 + shape))
    X = piecewise(rng, 12, 2, 5)
    model = GaussWishartPoly(dims=2, order=1, dt=0.1, noise_sd=0.3)
    seg = OnlineSegmenter(model, hazard=hz, lag=lag, max_hypotheses=None)
    seg.use_compiled = compiled
    reference = filtering_posterior(model, X, lambda r: float(hz.hazard(np.array([r]))[0]), lag)
    for t, (run, q, log_z) in enumerate(reference):
        u = seg.update(X[t])
        got_run = np.zeros(t + 1)
        got_run[: u.run_length_probs.shape[0]] = u.run_length_probs
        np.testing.assert_allclose(got_run, run, atol=1e-9, rtol=0)
        np.testing.assert_allclose(u.lag_probs, q, atol=1e-9, rtol=0)
        assert abs(u.log_evidence - log_z) < 1e-9 * max(1.0, abs(log_z))


def test_negative_binomial_hazard_has_the_stated_mean_and_minimum():
    from actseg.service.hazards import NegativeBinomialHazard
    hz = NegativeBinomialHazard(mean_frames=60.0, shape=3.0, min_frames=12)
    r = np.arange(5000)
    h = hz.hazard(r)
    survive = np.concatenate([[1.0], np.cumprod(1 - h)[:-1]])
    pmf = survive * h                      # P(N = r + 1)
    assert np.all(h[:11] == 0) and h[11] > 0
    assert pmf.sum() == pytest.approx(1.0, abs=1e-9)
    assert (pmf * (r + 1)).sum() == pytest.approx(60.0, rel=1e-6)


def test_exp_without_underflow_calls_is_math_exp_exactly():
    """recursion._exp skips glibc's slow underflow path below -746; it must give math.exp's value everywhere."""
    import math
    from actseg.service.kernels.recursion import _exp
    xs = [0.0, -1.0, 1.5, 700.0, -700.0, -708.39, -708.4, -740.0, -745.0, -745.13, -745.1332, -745.14, -745.2,
          -745.99, -746.0, -746.01, -800.0, -1e5, -math.inf]
    xs += list(np.linspace(-760.0, -730.0, 3001))
    for x in xs:
        assert _exp(x) == math.exp(x), x
    assert math.isnan(_exp(math.nan))         # a NaN must still show, not turn into 0
    assert _exp(-745.0) > 0.0 and _exp(-746.0) == 0.0
