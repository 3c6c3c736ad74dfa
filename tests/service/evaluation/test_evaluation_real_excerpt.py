"""The evaluation on real motion capture: 10 s of CMU 14_14 arms at 30 Hz against its committed action labels."""

import numpy as np
import pytest

from actseg.service import GaussWishartPoly
from actseg.service.evaluation import (PosteriorBoundaries, expected_scores, poisson_at_fp, read_label_file,
                                       score_point_sets)
from actseg.service.offline import BayesianBinning
from tests.helpers import DATA



@pytest.fixture(scope="module")
def excerpt():
    d = np.load(DATA / "evaluation" / "14_14_arms_30hz.npz")
    X, dt = d["X"].astype(float), float(d["dt"])
    human = read_label_file(DATA / "labels" / "14_14.txt").boundary_times
    return X, dt, human[human < X.shape[0] * dt]


@pytest.mark.parametrize("order, hit_rate, fp_per_s, map_hit, map_fp", [
    (0, 0.940, 1.154, 1.0, 1.1),      # order 0 over-segments but finds both action changes
    (3, 0.500, 0.988, 0.5, 1.0),      # order 3 explains the 3.8 s change with a smooth segment
])
def test_binning_vs_action_labels(excerpt, order, hit_rate, fp_per_s, map_hit, map_fp):
    X, dt, human = excerpt
    assert human.tolist() == pytest.approx([3.8, 8.7])
    T = X.shape[0]
    res = BayesianBinning(GaussWishartPoly(dims=8, order=order, dt=dt), max_boundaries=60).fit(X)
    assert res.posterior_M[-1] < 1e-6                           # M_max = 60 does not bind
    e = expected_scores(PosteriorBoundaries(res, dt), human, T * dt, rng=0, max_samples=100_000)
    assert e.converged and e.hit_rate_se <= 1e-3 and e.fp_per_s_se <= 1e-3
    assert e.hit_rate == pytest.approx(hit_rate, abs=0.01)
    assert e.fp_per_s == pytest.approx(fp_per_s, abs=0.01)
    m = score_point_sets(np.asarray(res.map_boundaries) * dt, human, T * dt)
    assert (m.hit_rate, m.fp_per_s) == (pytest.approx(map_hit), pytest.approx(map_fp))
    # better than a Poisson process making as many false positives
    _, chance = poisson_at_fp(e.fp_per_s, human, T, dt)
    assert e.hit_rate - chance > 0.05
