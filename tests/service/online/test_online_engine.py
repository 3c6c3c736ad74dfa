"""Engine properties: chain rule, no drift, update == run, pruning, bad input, checkpoint restore."""
import numpy as np
import pytest

from actseg.service import BernoulliBeta, GaussWishartPoly, OnlineSegmenter, model_from_dict
from actseg.service.models.gauss_wishart_poly_reference import GaussWishartPolyReference


def synthetic(rng, T, L, seg_len=60, dt=1 / 120):
    """Piecewise-cubic trajectories with noise: a new random cubic every ~seg_len frames."""
    X = np.empty((T, L))
    start = 0
    while start < T:
        n = int(rng.integers(seg_len // 2, seg_len * 3 // 2))
        t = np.arange(n)[:, None] * dt
        coef = rng.normal(0, 1, (4, L)) * np.array([1.0, 2.0, 4.0, 8.0])[:, None]
        X[start:start + n] = (coef[0] + coef[1] * t + coef[2] * t ** 2 + coef[3] * t ** 3)[: T - start]
        start += n
    return X + rng.normal(0, 0.02, X.shape)


@pytest.mark.parametrize("L,K", [(1, 0), (3, 3), (6, 4), (10, 2)])
def test_chain_rule_of_one_step_predictives_equals_closed_form(L, K):
    rng = np.random.default_rng(L + K)
    model = GaussWishartPoly(dims=L, order=K, dt=1 / 60, noise_sd=0.1)
    X = rng.normal(0, 0.3, (40, L)).cumsum(0)
    table = model.segment_loglik_table(X, 40)
    for c, j in [(0, 0), (0, 39), (5, 20), (17, 3), (39, 0)]:
        assert table[c, j] == pytest.approx(model.segment_loglik(X[c:c + j + 1]), rel=1e-11, abs=1e-10)
    assert np.isneginf(table[39, 1])


def test_rolling_statistics_do_not_drift_over_10000_frames():
    L, K, T = 4, 3, 10_000
    rng = np.random.default_rng(2)
    model = GaussWishartPoly(dims=L, order=K, dt=1 / 120, noise_sd=0.05)
    t = np.arange(T) / 120
    X = 0.3 * np.sin(t[:, None] * np.arange(1, L + 1)) + rng.normal(0, 0.05, (T, L))
    stats, out, total = model.new_stats(1), np.zeros(1), 0.0
    for j in range(T):
        model.step(stats, 1, X[j], np.array([j]), out)
        total += out[0]
    # fresh batch computation: ridge regression by least squares, residual scatter, prior term
    F = t[:, None] ** np.arange(K + 1)
    A = np.linalg.lstsq(np.vstack([F, np.eye(K + 1) / np.sqrt(model.coef_var)]),
                        np.vstack([X, np.zeros((K + 1, L))]), rcond=None)[0].T
    R = X - F @ A.T
    W_batch = model.nu * np.diag(model.noise_sd ** 2) + R.T @ R + A @ model.coef_prec @ A.T
    np.testing.assert_allclose(model.scatter_matrix(stats, 0), W_batch, rtol=1e-8)
    assert stats["logdetW"][0] == pytest.approx(np.linalg.slogdet(W_batch)[1], rel=1e-8)
    assert total == pytest.approx(model.segment_loglik(X), rel=1e-8)


def test_compiled_kernel_equals_numpy_reference():
    rng = np.random.default_rng(4)
    X = synthetic(rng, 400, 5)
    X[[50, 51, 300]] = np.nan
    kw = dict(dims=5, order=3, dt=1 / 120, noise_sd=0.05)
    args = dict(hazard=1 / 60, lag=20, max_hypotheses=40, on_nan="missing")
    fast = OnlineSegmenter(GaussWishartPoly(**kw), **args)
    ref = OnlineSegmenter(GaussWishartPolyReference(**kw), **args)
    np.testing.assert_allclose(fast.run(X), ref.run(X), atol=1e-9)
    assert fast.log_evidence == pytest.approx(ref.log_evidence, rel=1e-10)


def test_update_and_run_give_identical_numbers():
    rng = np.random.default_rng(6)
    X = synthetic(rng, 300, 3)
    model = GaussWishartPoly(dims=3, order=3)
    a = OnlineSegmenter(model, lag=30, max_hypotheses=64)
    b = OnlineSegmenter(model, lag=30, max_hypotheses=64)
    Q = a.run(X)
    for t in range(X.shape[0]):
        u = b.update(X[t])
        np.testing.assert_array_equal(u.lag_probs, Q[t])
    assert a.log_evidence == b.log_evidence


def test_unbounded_equals_exact_and_pruning_error_is_small_on_a_stated_case():
    """900 frames (7.5 s at 120 Hz) of piecewise cubics, L = 3: exact vs top-R pruning."""
    rng = np.random.default_rng(7)
    X = synthetic(rng, 900, 3)
    model = GaussWishartPoly(dims=3, order=3, noise_sd=0.05)
    exact = OnlineSegmenter(model, hazard=1 / 120, lag=30, max_hypotheses=None)
    Q_exact = exact.run(X)
    assert exact.pruned_mass == 0.0 and exact.n == 900
    huge = OnlineSegmenter(model, hazard=1 / 120, lag=30, max_hypotheses=10_000)
    np.testing.assert_array_equal(huge.run(X), Q_exact)
    errors = {}
    for R in (16, 32, 64, 256):
        seg = OnlineSegmenter(model, hazard=1 / 120, lag=30, max_hypotheses=R)
        errors[R] = np.abs(seg.run(X) - Q_exact).max()
        assert seg.n <= R
    # Measured max |q - q_exact| over all frames and lags: R=16: 0.080, R=32: 0.013, R=64: 1.1e-11,
    # R=256: 9e-16 (exact here to rounding; the error falls off a cliff once R covers
    # the plausible run lengths, ~1 s at 120 Hz).
    assert errors[256] < 1e-12
    assert errors[64] < 1e-9
    assert 1e-3 < errors[32] < 0.03
    assert 0.03 < errors[16] < 0.15


def test_threshold_pruning_keeps_mass_accounted():
    rng = np.random.default_rng(8)
    X = synthetic(rng, 400, 2)
    seg = OnlineSegmenter(GaussWishartPoly(dims=2), lag=10, max_hypotheses=None, prune_threshold=1e-10)
    Q = seg.run(X)
    exact = OnlineSegmenter(GaussWishartPoly(dims=2), lag=10, max_hypotheses=None).run(X)
    assert seg.n < 200
    assert 0 < seg.pruned_mass < 1e-6
    assert np.abs(Q - exact).max() < 1e-6


@pytest.mark.parametrize("bad,message", [
    (np.zeros(4), "shape"), (np.array([0.0, np.nan, 0.0]), "NaN"), (np.array([0.0, 0.0, np.inf]), "inf"),
    (["a", "b", "c"], "numeric"), (np.zeros((1, 3)), "shape"),
])
def test_bad_frame_is_a_clear_error_and_leaves_state_unchanged(bad, message):
    rng = np.random.default_rng(10)
    X = synthetic(rng, 50, 3)
    model = GaussWishartPoly(dims=3)
    a = OnlineSegmenter(model, lag=5, max_hypotheses=16)
    b = OnlineSegmenter(model, lag=5, max_hypotheses=16)
    a.run(X[:30])
    b.run(X[:30])
    with pytest.raises(ValueError, match=message):
        a.update(bad)
    np.testing.assert_array_equal(a.run(X[30:]), b.run(X[30:]))
    assert a.frames_seen == 50


def test_block_with_a_bad_frame_is_rejected_whole():
    X = np.zeros((10, 2))
    X[7, 1] = np.inf
    seg = OnlineSegmenter(GaussWishartPoly(dims=2), lag=3)
    with pytest.raises(ValueError, match="frame 7 channel 1 is inf"):
        seg.run(X)
    assert seg.frames_seen == 0


def test_checkpoint_state_restores_exactly():
    rng = np.random.default_rng(11)
    X = synthetic(rng, 400, 4)
    model = GaussWishartPoly(dims=4, order=3)
    whole = OnlineSegmenter(model, lag=30, max_hypotheses=32)
    Q = whole.run(X)
    first = OnlineSegmenter(model, lag=30, max_hypotheses=32)
    first.run(X[:123])
    restored = OnlineSegmenter.from_state(model_from_dict(model.to_dict()), first.get_state())
    np.testing.assert_array_equal(restored.run(X[123:]), Q[123:])
    assert restored.log_evidence == whole.log_evidence


def test_model_settings_round_trip():
    m = GaussWishartPoly(dims=2, order=4, dt=0.01, coef_var=50.0, nu=7.0, noise_sd=[0.1, 0.2])
    again = model_from_dict(m.to_dict())
    assert again.to_dict() == m.to_dict()
    assert model_from_dict(BernoulliBeta(dims=3, gamma=2.0).to_dict()).gamma == 2.0
    with pytest.raises(ValueError, match="unknown model"):
        model_from_dict({"model": "nope"})


def test_compiled_filter_block_equals_generic_path():
    """The model's compiled whole-frame kernel and the generic Python orchestration agree to the bit."""
    rng = np.random.default_rng(12)
    X = synthetic(rng, 500, 4)
    X[[10, 200, 201]] = np.nan
    for max_h, thr in [(32, None), (None, None), (64, 1e-8)]:
        a = OnlineSegmenter(GaussWishartPoly(dims=4), lag=25, max_hypotheses=max_h, prune_threshold=thr,
                            on_nan="missing")
        b = OnlineSegmenter(GaussWishartPoly(dims=4), lag=25, max_hypotheses=max_h, prune_threshold=thr,
                            on_nan="missing")
        b.use_compiled = False
        np.testing.assert_array_equal(a.run(X), b.run(X))
        assert a.log_evidence == pytest.approx(b.log_evidence, rel=1e-13)
        assert (a.n, a.missing_frames, a.frames_seen) == (b.n, b.missing_frames, b.frames_seen) == (a.n, 3, 500)
