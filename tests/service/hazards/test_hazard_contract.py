"""The contract every registered hazard (actseg.service.hazards.HAZARDS) keeps, checked the same way for each: its
hazard is a probability, its log tables are the logs of the hazard and its complement, runs past the table use
the last entry, the segment-length distribution it implies sums to 1 and is the one its example states in closed
form, its settings rebuild it, and the online filter and the offline smoother with it equal enumeration.

A new hazard is one file plus one line in HAZARDS; it needs an entry in EXAMPLES below, and the suite fails until
it has one."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest
from scipy.stats import nbinom

from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.hazards import HAZARDS, ConstantHazard, Hazard, NegativeBinomialHazard, hazard_from_dict
from actseg.service.offline import RenewalSmoother
from tests.reference.brute_force import filtering_posterior, segmentations, renewal_log_prior, segment_starts


@dataclass(frozen=True)
class Example:
    build: Callable[[], Hazard]
    pmf: Callable[[np.ndarray], np.ndarray]   # closed form P(a segment has n frames), n = 1, 2, ...
    mean: float                               # its mean length in frames
    min_frames: int = 1                       # shorter segments are impossible


def _negative_binomial_pmf(n, mean=12.0, shape=3.0, min_frames=4):
    p = shape / (shape + mean - min_frames)
    return nbinom.pmf(n - min_frames, shape, p)


EXAMPLES = {
    "constant": Example(lambda: ConstantHazard(0.1), lambda n: 0.1 * 0.9 ** (n - 1.0), mean=10.0),
    "negative_binomial": Example(lambda: NegativeBinomialHazard(mean_frames=12.0, shape=3.0, min_frames=4),
                                 _negative_binomial_pmf, mean=12.0, min_frames=4),
}


@pytest.fixture(params=sorted(HAZARDS))
def case(request):
    name = request.param
    if name not in EXAMPLES:
        pytest.fail(f"registered hazard {name!r} has no example configuration in {__name__}.EXAMPLES")
    example = EXAMPLES[name]
    hazard = example.build()
    assert type(hazard) is HAZARDS[name] and hazard.name == name
    return hazard, example


def length_distribution(hazard: Hazard, tail: float = 1e-13):
    """(pmf, survival) by length n = 1..N from the hazard alone: P(N = n) = H[n-1] * P(N > n-1), stopping once
    P(N > n) < tail."""
    pmf, surv = [], [1.0]
    r = 0
    while surv[-1] >= tail:
        h = float(hazard.hazard(np.array([r]))[0])
        pmf.append(h * surv[-1])
        surv.append(surv[-1] * (1.0 - h))
        r += 1
        assert r < 10**6, "the segment lengths have no finite tail"
    return np.array(pmf), np.array(surv[1:])


def test_every_registered_hazard_has_an_example():
    assert sorted(EXAMPLES) == sorted(HAZARDS)


def test_the_hazard_is_a_probability_and_zero_only_below_the_minimum(case):
    hazard, example = case
    r = np.arange(hazard.table_size + 100)
    h = hazard.hazard(r)
    assert h.shape == r.shape and np.isfinite(h).all()
    assert np.all(h[: example.min_frames - 1] == 0.0)
    assert np.all((h[example.min_frames - 1:] > 0.0) & (h[example.min_frames - 1:] < 1.0))


def test_runs_past_the_table_use_its_last_entry(case):
    hazard, _ = case
    n = hazard.table_size
    assert n >= 1
    last = hazard.hazard(np.array([n - 1]))[0]
    assert np.all(hazard.hazard(np.arange(n, n + 1000)) == last)
    assert hazard.is_constant == (n == 1)
    if hazard.is_constant:
        assert np.all(hazard.hazard(np.arange(1000)) == last)


def test_log_tables_are_the_logs_of_the_hazard_and_of_its_complement(case):
    hazard, _ = case
    log_h, log_1mh = hazard.log_tables()
    h = hazard.hazard(np.arange(hazard.table_size))
    assert log_h.shape == log_1mh.shape == (hazard.table_size,)
    with np.errstate(divide="ignore"):
        assert np.array_equal(log_h, np.log(h))
    assert np.allclose(log_1mh, np.log1p(-h), rtol=1e-15, atol=0)
    assert np.allclose(np.exp(log_h) + np.exp(log_1mh), 1.0, rtol=0, atol=1e-15)


def test_the_lengths_sum_to_one_and_follow_the_closed_form(case):
    hazard, example = case
    pmf, surv = length_distribution(hazard)
    n = np.arange(1, len(pmf) + 1)
    assert abs(pmf.sum() + surv[-1] - 1.0) < 1e-12                # what ends by n plus what runs past n
    assert np.all(np.diff(surv) <= 0) and surv[-1] < 1e-13
    np.testing.assert_allclose(pmf, example.pmf(n), rtol=1e-9, atol=1e-15)
    assert abs(float((n * pmf).sum()) - example.mean) < 1e-9 * example.mean
    # log survival from the log tables equals the survival the hazard implies
    log_h, log_1mh = hazard.log_tables()
    idx = np.minimum(np.arange(len(surv)), hazard.table_size - 1)
    np.testing.assert_allclose(np.cumsum(log_1mh[idx]), np.log(surv), rtol=1e-9, atol=1e-12)


def test_settings_rebuild_the_same_hazard(case):
    hazard, _ = case
    settings = json.loads(json.dumps(hazard.to_dict()))
    assert settings["hazard"] == hazard.name
    rebuilt = hazard_from_dict(settings)
    assert type(rebuilt) is type(hazard) and rebuilt.to_dict() == hazard.to_dict()
    r = np.arange(hazard.table_size + 10)
    assert np.array_equal(rebuilt.hazard(r), hazard.hazard(r))


def _frames(T=9, dims=2, seed=0):
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(0.0, 0.2, (T, dims)), axis=0) * 0.3
    X[T // 2:] += 1.0
    return X


def test_online_filter_with_the_hazard_equals_enumeration(case):
    hazard, _ = case
    model = GaussWishartPoly(dims=2, order=1, dt=0.05, noise_sd=0.2, coef_var=10.0)
    X, lag = _frames(), 4
    reference = filtering_posterior(model, X, lambda r: float(hazard.hazard(np.array([r]))[0]), lag)
    seg = OnlineSegmenter(model, hazard=hazard, lag=lag, max_hypotheses=None)
    for t, (run, q, log_z) in enumerate(reference):
        u = seg.update(X[t])
        got = np.zeros(t + 1)
        got[: u.run_length_probs.shape[0]] = u.run_length_probs
        np.testing.assert_allclose(got, run, atol=1e-9, rtol=0)
        np.testing.assert_allclose(u.lag_probs, q, atol=1e-9, rtol=0)
        assert abs(u.log_evidence - log_z) < 1e-9 * max(1.0, abs(log_z))


def test_offline_smoother_with_the_hazard_equals_enumeration(case):
    hazard, _ = case
    model = GaussWishartPoly(dims=2, order=1, dt=0.05, noise_sd=0.2, coef_var=10.0)
    X = _frames(T=8, seed=1)
    T = len(X)
    h = lambda r: float(hazard.hazard(np.array([r]))[0])      # noqa: E731
    logs, bsets = [], []
    for b in segmentations(T):
        logs.append(renewal_log_prior(b, T, h) + sum(model.segment_loglik(X[s:e]) for s, e in segment_starts(b, T)))
        bsets.append(b)
    logs = np.array(logs)
    log_z = float(np.logaddexp.reduce(logs))
    w = np.exp(logs - log_z)
    boundary = np.zeros(T)
    for wi, b in zip(w, bsets):
        boundary[list(b)] += wi
    fit = RenewalSmoother(model, hazard=hazard).fit(X)
    assert math.isclose(fit.log_evidence, log_z, rel_tol=1e-9, abs_tol=1e-9)
    np.testing.assert_allclose(fit.boundary_prob, boundary, atol=1e-9, rtol=0)
