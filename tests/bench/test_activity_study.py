"""The helpers of bench/activity_study.py on small synthetic inputs (no shared data)."""
from __future__ import annotations

import importlib.util
import math
import sys

import numpy as np
import pytest

from tests.helpers import REPO

STUDY = REPO / "bench" / "activity_study.py"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("_activity_study", STUDY)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod            # dataclasses look their module up here
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop(spec.name, None)


def test_nearest_offsets_are_signed(study):
    off = study.nearest_offsets([1.0, 5.3, 9.0], np.array([1.2, 5.0, 20.0]))
    np.testing.assert_allclose(off, [-0.2, 0.3, -11.0])
    assert np.isnan(study.nearest_offsets([], np.array([1.0]))).all()


def test_score_and_pooled(study):
    a = study.score([1.1, 3.0, 7.0], np.array([1.0, 5.0]), duration=10.0)
    assert (a["hits"], a["false_positives"]) == (1, 2)
    assert a["fp_per_s"] == pytest.approx(0.2) and a["chance"] == pytest.approx(1 - math.exp(-0.1))
    b = study.score([4.9], np.array([5.0, 8.0]), duration=30.0)
    p = study.pooled([a, b])
    assert p["hit_rate"] == pytest.approx(2 / 4) and p["fp_per_s"] == pytest.approx(2 / 40)
    assert p["above_chance"] == pytest.approx(0.5 - (1 - math.exp(-2 / 40 * 0.5)))


def test_speed_features_are_causal(study):
    """A change at frame 50 leaves the smoothed speed of frames before it untouched (a live stream can compute it)."""
    X = np.zeros((100, 2))
    X[50:, 0] = 1.0
    S = study.speed_features(X, 0.1, 0.5)
    assert np.all(S[:50] == 0.0) and S[50, 0] == pytest.approx((1 - math.exp(-0.2)) * 10.0)
    assert np.all(S[:, 1] == 0.0)
    Y = X.copy()
    Y[80:] = 5.0
    np.testing.assert_array_equal(study.speed_features(Y, 0.1, 0.5)[:80], S[:80])


def test_event_sets(study):
    b = np.array([10.0, 20.0])
    mv = np.array([9.2, 9.7, 10.4, 11.5, 19.9, 30.0])
    np.testing.assert_allclose(study.with_spread(b, 0.3), [9.7, 10.0, 10.3, 19.7, 20.0, 20.3])
    np.testing.assert_allclose(study.with_candidates(b, mv, 0.5), [9.7, 10.0, 10.4, 19.9, 20.0])
    np.testing.assert_allclose(study.snapped(b, mv, 0.5), [9.7, 19.9])        # 9.7 is 0.3 away, 10.4 is 0.4
    np.testing.assert_allclose(study.with_flanks(b, mv, 0.75), [9.7, 10.0, 10.4, 19.9, 20.0])
    r = study.with_random(b, 4, 0.5, np.random.default_rng(0))
    assert r.size == 6 and np.all(np.min(np.abs(r[:, None] - b[None, :]), axis=1) <= 0.5)


def test_peaks(study):
    p = np.zeros(100)
    p[30], p[31], p[70] = 0.3, 0.4, 0.15
    np.testing.assert_array_equal(study.peaks(p, 0.5), [31.0])       # 0.7 summed; at the most probable frame
    np.testing.assert_array_equal(study.peaks(p, 0.1), [31.0, 70.0])
