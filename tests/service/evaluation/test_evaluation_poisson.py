"""The Poisson line of no discrimination: exact frame-grid DP against hand values, enumeration and Monte Carlo."""
import itertools
import math

import numpy as np
import pytest

from actseg.service.evaluation import match_boundaries, poisson_at_fp, poisson_expected_hits, poisson_line
from actseg.service.evaluation.poisson import simulate_poisson_hits

DT = 1 / 120


def test_disjoint_windows_hand_values():
    # 3 s at 120 Hz, humans at 1 s and 2 s: frames 90..150 and 210..270 (61 each) are within 0.25 s
    T, human = 360, [1.0, 2.0]
    q = 1 / 120  # rate 1/s
    assert poisson_expected_hits([1.0], human, T, DT)[0] == pytest.approx(2 * (1 - (1 - q) ** 61), rel=1e-12)
    line = poisson_line(human, T, DT, rates=[0.0, 1.0])
    assert line.hit_rate.tolist() == pytest.approx([0.0, 0.39978252427775876], rel=1e-12)
    assert line.fp_per_s.tolist() == pytest.approx([0.0, (359 / 120 - 0.7995650485555175) / 3], rel=1e-12)
    assert line.fp_per_s[1] == pytest.approx(0.730700539370383, rel=1e-12)


def test_window_clipped_at_recording_start():
    # a human boundary at 0.1 s: candidate frames 1..42 (frame 0 is never a boundary)
    got = poisson_expected_hits([1.0], [0.1], 360, DT)[0]
    assert got == pytest.approx(1 - (119 / 120) ** 42, rel=1e-12)
    assert got == pytest.approx(0.29634456823880106, rel=1e-12)


def test_boundary_on_every_frame():
    # q = 1: all T-1 frames are boundaries; every separated human boundary is hit
    line = poisson_line([1.0, 2.0], 360, DT, rates=[120.0])
    assert line.hit_rate[0] == 1.0
    assert line.fp_per_s[0] == pytest.approx((359 - 2) / 3)


def test_continuous_limit():
    # dt -> 0: hit probability of an isolated human boundary -> 1 - exp(-lambda * 2w)
    dt = 1e-4
    got = poisson_expected_hits([2.0], [1.0, 2.0], 30000, dt)[0]
    # the grid window holds 2w/dt + 1 frames: an O(lambda dt) = 2e-4 excess per boundary
    assert got == pytest.approx(2 * (1 - math.exp(-1.0)), abs=5e-4)


def test_overlapping_windows_equal_enumeration():
    # 10 Hz grid, w = 0.25 s: clustered human boundaries whose windows overlap; enumerate all 2^11 machine sets
    dt, T, w = 0.1, 12, 0.25
    human = np.array([0.3, 0.5, 0.6, 0.9])
    for q in (0.15, 0.5):
        exact = 0.0
        for bits in itertools.product((0, 1), repeat=T - 1):
            frames = np.flatnonzero(bits) + 1
            k = frames.size
            exact += q ** k * (1 - q) ** (T - 1 - k) * match_boundaries(frames * dt, human, w).hits
        assert poisson_expected_hits([q / dt], human, T, dt, w)[0] == pytest.approx(exact, rel=1e-12)


def test_overlapping_windows_agree_with_monte_carlo():
    human = np.array([0.5, 0.8, 1.0, 2.0, 2.2, 3.5])
    rng = np.random.default_rng(0)
    for rate in (0.5, 3.0):
        exact = poisson_expected_hits([rate], human, 480, DT)[0]
        sims = simulate_poisson_hits(rate, human, 480, DT, 0.25, 20000, rng)
        assert abs(sims.mean() - exact) < 4 * sims.std() / math.sqrt(sims.size)


def test_line_is_monotone_and_inverse_by_fp():
    human = np.array([1.0, 1.3, 4.0, 7.5, 9.0])
    T = 1200
    line = poisson_line(human, T, DT, rates=np.linspace(0, 6, 25))
    assert np.all(np.diff(line.hit_rate) > 0)
    assert np.all(np.diff(line.fp_per_s) > 0)
    rate, hr = poisson_at_fp(line.fp_per_s[10], human, T, DT)
    assert rate == pytest.approx(line.rates[10], rel=1e-4)
    assert hr == pytest.approx(line.hit_rate[10], rel=1e-4)


def test_averaged_over_human_samples():
    samples = [np.array([1.0, 2.0]), np.array([1.0]), np.array([], dtype=float)]
    line = poisson_line(samples, 360, DT, rates=[1.0])
    p = 1 - (119 / 120) ** 61
    assert line.hit_rate[0] == pytest.approx(p)           # the empty sample has no hit rate
    assert line.fp_per_s[0] == pytest.approx(((359 / 120 - 2 * p) + (359 / 120 - p) + 359 / 120) / 9)
    assert line.n_human_samples == 3
