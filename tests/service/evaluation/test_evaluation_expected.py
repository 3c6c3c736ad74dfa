"""Expected scores by sampling posteriors, and the human segmentation density from key presses."""
import numpy as np
import pytest

from actseg.service import BernoulliBeta, GaussWishartPoly
from actseg.service.evaluation import (HumanSegmentation, PosteriorBoundaries, SampleList, expected_scores,
                                       score_point_sets, simulate_keypresses)
from actseg.service.offline import BayesianBinning


class _CoinSampler:
    """Each of the given human times is found (exactly) with prob. p_hit; one false positive w.p. p_fp."""

    def __init__(self, human, p_hit, fp_time, p_fp):
        self.human, self.p_hit, self.fp_time, self.p_fp = np.asarray(human), p_hit, fp_time, p_fp

    def sample_times(self, n, rng):
        out = []
        for _ in range(n):
            t = self.human[rng.random(self.human.size) < self.p_hit]
            if rng.random() < self.p_fp:
                t = np.append(t, self.fp_time)
            out.append(np.sort(t))
        return out


def test_fixed_point_sets_are_exact():
    e = expected_scores([1.0, 2.1, 5.0], [1.2, 2.0, 3.0], duration=10.0)
    s = score_point_sets([1.0, 2.1, 5.0], [1.2, 2.0, 3.0], duration=10.0)
    assert (e.n_samples, e.hit_rate, e.fp_per_s, e.hit_rate_se, e.fp_per_s_se) == (1, s.hit_rate, s.fp_per_s, 0, 0)
    assert e.converged


def test_sampler_converges_to_known_expectation():
    human = np.arange(1.0, 21.0)          # 20 human boundaries in 25 s
    machine = _CoinSampler(human, p_hit=0.7, fp_time=22.0, p_fp=0.5)
    e = expected_scores(machine, human, duration=25.0, tol=1e-3, max_samples=100_000, rng=3)
    # E[hit rate] = 0.7 (per-sample s.d. sqrt(0.21/20)); E[FP/s] = 0.5 / 25 = 0.02
    assert e.converged and e.hit_rate_se <= 1e-3 and e.fp_per_s_se <= 1e-3
    assert 5000 < e.n_samples < 20000     # (0.1025 / 1e-3)^2 = 10500 samples needed, in batches of 200
    assert e.hit_rate == pytest.approx(0.7, abs=4 * e.hit_rate_se)
    assert e.fp_per_s == pytest.approx(0.02, abs=4 * e.fp_per_s_se)
    assert e.mean_human == 20


def test_sample_cap_is_reported():
    human = np.arange(1.0, 21.0)
    e = expected_scores(_CoinSampler(human, 0.7, 22.0, 0.5), human, 25.0, max_samples=600, rng=0)
    assert not e.converged and e.n_samples == 600 and e.hit_rate_se > 1e-3


def test_sample_list_and_no_human_boundary():
    # machine samples in frames at 10 Hz (frame 0 is no boundary): [1.0 s], [1.0 s, 3.0 s]
    machine = SampleList([[0, 10], [10, 30]], dt=0.1)
    e = expected_scores(machine, SampleList([[1.1], [], [2.0]]), duration=4.0, batch=1)
    # two joint samples (the shorter list caps): ([1],[1.1]) one hit; ([1,3],[]) 2 FP and no hit rate
    assert e.n_samples == 2 and not e.converged
    assert e.hit_rate == 1.0 and e.n_no_human == 1
    assert e.fp_per_s == pytest.approx((0 + 2) / 2 / 4.0)


def _steps(rng, T=150, dt=1 / 30):
    X = np.zeros((T, 2))
    X[50:100] += [0.8, -0.6]
    X[100:] += [-0.5, 0.9]
    return X + rng.normal(0.0, 0.05, X.shape)


def test_binning_posterior_finds_clear_steps():
    rng = np.random.default_rng(0)
    dt = 1 / 30
    X = _steps(rng)
    res = BayesianBinning(GaussWishartPoly(dims=2, order=0, dt=dt, noise_sd=0.05), max_boundaries=10).fit(X)
    machine = PosteriorBoundaries(res, dt)
    e = expected_scores(machine, [50 * dt, 100 * dt], duration=150 * dt, rng=1)
    assert e.converged
    assert e.hit_rate > 0.995 and e.fp_per_s < 0.02
    # the sampler sees the same posterior as the density: E[#boundaries] = sum of boundary_prob
    draws = machine.sample_times(4000, np.random.default_rng(2))
    counts = np.array([d.size for d in draws])
    assert counts.mean() == pytest.approx(res.boundary_prob.sum(), abs=4 * counts.std() / 60 + 1e-9)
    assert all(np.all(d > 0) for d in draws)


# ---- human segmentation density ------------------------------------------------------------------------------

def test_threshold_keeps_one_boundary_per_burst():
    # 2 observer trials, 0.1 s frames; both press in frames 10..13
    events = np.zeros((30, 2))
    events[10:14] = 1
    hs = HumanSegmentation(None, events, dt=0.1, threshold=2.0)
    # segments [0,10) [10,12) [12,14) [14,30): rates 1/22/0.1, 5/6/0.1, 5/6/0.1, 1/34/0.1 events/s
    assert hs.segment_rates([10, 12, 14]) == pytest.approx([1 / 2.2, 50 / 6, 50 / 6, 1 / 3.4])
    assert hs.boundaries_from_segmentation([10, 12, 14]).tolist() == [10]     # onset of the one burst
    assert hs.boundaries_from_segmentation([5, 10, 14]).tolist() == [10]      # background change dropped
    centre = HumanSegmentation(None, events, dt=0.1, threshold=2.0, anchor="centre")
    assert centre.boundaries_from_segmentation([10, 12, 14]).tolist() == [11]  # frames 10..13 -> 11
    assert HumanSegmentation(None, events, 0.1, threshold=None).boundaries_from_segmentation(
        [14, 10, 12]).tolist() == [10, 12, 14]
    # the burst [10, 14) has rate (1 + 8) / (2 + 8) / 0.1 = 9 events/s: kept at 9, dropped above
    assert HumanSegmentation(None, events, 0.1, threshold=9.0).boundaries_from_segmentation([10, 14]).size == 1
    assert HumanSegmentation(None, events, 0.1, threshold=9.5).boundaries_from_segmentation([10, 14]).size == 0
    # a burst right at the start has no boundary (frame 0 always starts a segment)
    early = np.zeros((30, 2))
    early[0:3] = 1
    assert HumanSegmentation(None, early, 0.1).boundaries_from_segmentation([3]).size == 0


def test_density_and_band_are_exact_posterior_moments():
    rng = np.random.default_rng(4)
    dt, T = 0.1, 150
    kp = simulate_keypresses([3.0, 7.0, 11.0], n_trials=6, duration=T * dt, rng=rng)
    hs = HumanSegmentation.fit(kp, dt, T, max_segment_s=None)
    assert hs.result.model.dims == 6 and isinstance(hs.result.model, BernoulliBeta)
    # the rate equals the offline module's predictive trajectory (per trial), in events/s
    assert hs.rate == pytest.approx(hs.result.predictive_trajectory(hs.events)[:, 0] / dt, rel=1e-10)
    # Monte Carlo over sampled segmentations: mean and total variance of the per-frame rate
    n = 3000
    per = np.zeros((n, T))
    var_within = np.zeros((n, T))
    for i, b in enumerate(hs.result.sample(n, np.random.default_rng(5))):
        edges = np.concatenate([[0], b, [T]])
        K = hs._K[edges[1:]] - hs._K[edges[:-1]]
        N = hs._N[edges[1:]] - hs._N[edges[:-1]]
        a, ab = 1 + K, 2 + N
        per[i] = np.repeat(a / ab, np.diff(edges)) / dt
        var_within[i] = np.repeat(a * (ab - a) / (ab ** 2 * (ab + 1)), np.diff(edges)) / dt ** 2
    assert np.max(np.abs(per.mean(axis=0) - hs.rate)) < 4 * np.max(per.std(axis=0)) / np.sqrt(n) + 1e-9
    sd_mc = np.sqrt(var_within.mean(axis=0) + per.var(axis=0))
    # Rare short segments make single frames' Monte Carlo s.d. noisy (worst frame ~5% of the peak with 3000
    # draws, shrinking with more); on average over frames the agreement is far tighter than either term alone.
    err = np.abs(sd_mc - hs.rate_sd)
    assert err.max() < 0.1 * hs.rate_sd.max()
    assert err.mean() < 0.04 * hs.rate_sd.mean()
    assert np.abs(np.sqrt(per.var(axis=0)) - hs.rate_sd).mean() > 5 * err.mean()    # within-segment part matters
    # bursts of presses show up 0.3 s after each true boundary
    peaks = [np.argmax(hs.rate[int(b / dt):int(b / dt) + 10]) * dt + b for b in (3.0, 7.0, 11.0)]
    assert np.allclose(peaks, [3.3, 7.3, 11.3], atol=0.25)


def test_both_sides_posteriors_converge():
    rng = np.random.default_rng(6)
    dt, dur = 1 / 30, 12.0
    T = int(dur / dt)
    truth = np.arange(1.5, 11.0, 1.5)
    hs = HumanSegmentation.fit(simulate_keypresses(truth, 20, dur, rng), dt, T)
    e = expected_scores(hs, hs, duration=dur, rng=7, max_samples=40_000)
    assert e.converged and e.hit_rate_se <= 1e-3 and e.fp_per_s_se <= 1e-3
    # two independent draws of the same posterior agree mostly, but not perfectly
    assert 0.7 < e.hit_rate < 1.0
    assert 4 < e.mean_human <= truth.size + 1
