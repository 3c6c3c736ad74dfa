"""The offline recursions on random segment-likelihood tables against brute-force enumeration of every
segmentation (T <= 12), to 1e-9. No observation model involved: this pins the sum-product itself."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import logsumexp

from actseg.service.hazards import Hazard
from actseg.service.offline import fit_renewal_table, fit_table
from tests.reference.offline_bruteforce import (binning_prior, boundary_marginals, enumerate_posterior, evidence_by_count,
                                renewal_prior, segment_marginals, table_seg_loglik)


def random_table(rng, T, Lmax, scale=3.0, holes=0.0):
    """A table shaped like a model's: [c, j] finite for c+j < T, -inf past the end; optional interior -inf."""
    S = rng.normal(0.0, scale, size=(T, Lmax)) - 0.7 * np.arange(Lmax)[None, :]
    if holes:
        S[rng.random(S.shape) < holes] = -np.inf
        S[:, 0] = rng.normal(0.0, scale, size=T)            # keep every frame a feasible 1-frame segment
    S[np.arange(T)[:, None] + np.arange(Lmax)[None, :] >= T] = -np.inf
    return S


CASES = [  # (T, Lmax, M_max, holes)
    (1, 1, 3, 0.0),
    (2, 2, 1, 0.0),
    (7, 7, 6, 0.0),
    (9, 9, 3, 0.0),
    (11, 4, 10, 0.0),
    (12, 12, 11, 0.0),
    (12, 5, 4, 0.0),
    (12, 3, 20, 0.0),
    (10, 6, 9, 0.3),
]


@pytest.mark.parametrize("T,Lmax,M_max,holes", CASES)
def test_binning_matches_enumeration(T, Lmax, M_max, holes):
    rng = np.random.default_rng(1000 * T + 10 * Lmax + M_max)
    S = random_table(rng, T, Lmax, holes=holes)
    f = table_seg_loglik(S)
    segs, logpost, Z = enumerate_posterior(T, f, binning_prior(T, M_max))
    res = fit_table(S, M_max)

    assert res.log_evidence == pytest.approx(Z, abs=1e-9)
    np.testing.assert_allclose(res.boundary_prob, boundary_marginals(T, segs, logpost), atol=1e-9, rtol=0)
    assert res.boundary_prob[0] == 0.0

    log_ev_M, best = evidence_by_count(T, M_max, segs, f)
    finite = np.isfinite(log_ev_M)
    assert np.array_equal(finite, np.isfinite(res.log_evidence_M))
    np.testing.assert_allclose(res.log_evidence_M[finite], log_ev_M[finite], atol=1e-9, rtol=0)
    assert res.posterior_M.shape == (M_max + 1,)
    post_M = np.exp(log_ev_M - logsumexp(log_ev_M[finite]))
    np.testing.assert_allclose(res.posterior_M, post_M, atol=1e-9, rtol=0)
    assert res.map_M == int(np.argmax(post_M))
    assert tuple(res.map_boundaries) == best[res.map_M]

    np.testing.assert_allclose(np.exp(res.segment_logpost()), segment_marginals(T, Lmax, segs, logpost),
                               atol=1e-9, rtol=0)


@pytest.mark.parametrize("T,Lmax,_M,holes", CASES)
@pytest.mark.parametrize("h", [0.05, 0.5, 0.9])
def test_renewal_matches_enumeration(T, Lmax, _M, holes, h):
    rng = np.random.default_rng(7 * T + Lmax)
    S = random_table(rng, T, Lmax, holes=holes)
    f = table_seg_loglik(S)
    segs, logpost, Z = enumerate_posterior(T, f, renewal_prior(T, h))
    res = fit_renewal_table(S, h)

    assert res.log_evidence == pytest.approx(Z, abs=1e-9)
    assert res.backward[0] == pytest.approx(Z, abs=1e-9)          # forward and backward agree
    np.testing.assert_allclose(res.boundary_prob, boundary_marginals(T, segs, logpost), atol=1e-9, rtol=0)
    assert tuple(res.map_boundaries) == segs[int(np.argmax(logpost))]
    np.testing.assert_allclose(np.exp(res.segment_logpost()), segment_marginals(T, Lmax, segs, logpost),
                               atol=1e-9, rtol=0)


def test_binning_and_renewal_agree_when_the_count_prior_matches():
    """The renewal prior is Binomial(T-1, h) on M with uniform placements; re-weighting binning's per-count
    evidences by that prior must reproduce the renewal evidence exactly."""
    from scipy.stats import binom

    rng = np.random.default_rng(3)
    T, h = 40, 0.1
    S = random_table(rng, T, 12)
    bb = fit_table(S, T - 1)
    rn = fit_renewal_table(S, h)
    log_prior_M = binom.logpmf(np.arange(T), T - 1, h)
    assert logsumexp(bb.log_evidence_M + log_prior_M) == pytest.approx(rn.log_evidence, abs=1e-9)


def sample_frequencies(samples, T):
    counts = {}
    for s in samples:
        key = tuple(int(b) for b in s)
        counts[key] = counts.get(key, 0) + 1
    return counts


@pytest.mark.parametrize("kind", ["binning", "renewal"])
def test_samples_follow_the_exact_posterior(kind):
    """Frequencies of whole segmentations within 5 standard errors of the enumerated posterior."""
    rng = np.random.default_rng(11)
    T, Lmax, n = 7, 4, 40_000
    S = random_table(rng, T, Lmax, scale=1.0)
    f = table_seg_loglik(S)
    if kind == "binning":
        res, prior = fit_table(S, 4), binning_prior(T, 4)
    else:
        res, prior = fit_renewal_table(S, 0.3), renewal_prior(T, 0.3)
    segs, logpost, _ = enumerate_posterior(T, f, prior)
    samples = res.sample(n, np.random.default_rng(5))
    assert len(samples) == n
    for s in samples:
        assert np.all(np.diff(s) > 0) and (len(s) == 0 or (s[0] >= 1 and s[-1] <= T - 1))
        assert np.all(np.diff(np.concatenate([[0], s, [T]])) <= Lmax)
    freq = sample_frequencies(samples, T)
    assert set(freq) <= {b for b, lp in zip(segs, logpost) if np.isfinite(lp)}
    for b, lp in zip(segs, logpost):
        p = np.exp(lp)
        se = np.sqrt(p * (1 - p) / n) + 1e-12
        assert abs(freq.get(b, 0) / n - p) <= 5 * se + 1e-4, (b, freq.get(b, 0) / n, p)


def test_sampling_is_reproducible_with_a_seeded_generator():
    rng = np.random.default_rng(0)
    S = random_table(rng, 30, 8)
    for res in (fit_table(S, 10), fit_renewal_table(S, 0.2)):
        a = res.sample(50, np.random.default_rng(42))
        b = res.sample(50, np.random.default_rng(42))
        assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_large_counts_do_not_underflow():
    """Per-count evidences span hundreds of nats at realistic sizes; every feasible count must stay finite."""
    rng = np.random.default_rng(2)
    T, Lmax, M_max = 600, 30, 80
    S = random_table(rng, T, Lmax, scale=10.0)
    res = fit_table(S, M_max)
    feasible = np.arange(M_max + 1) >= int(np.ceil(T / Lmax)) - 1
    assert np.all(np.isfinite(res.log_evidence_M[feasible]))
    assert np.all(np.isneginf(res.log_evidence_M[~feasible]))
    assert res.posterior_M.sum() == pytest.approx(1.0, abs=1e-12)
    # the boundary density integrates to the posterior mean count
    assert res.boundary_prob.sum() == pytest.approx(res.expected_boundaries, rel=1e-9)


class RisingHazard(Hazard):
    """A length-dependent hazard H[r] = min(0.9, 0.05 + 0.1 r) (segments get likelier to end as they age)."""
    name = "rising"

    def hazard(self, run_length):
        return np.minimum(0.9, 0.05 + 0.1 * np.asarray(run_length, dtype=float))

    @property
    def table_size(self):
        return 9

    def _settings(self):
        return {}


@pytest.mark.parametrize("T,Lmax", [(9, 9), (11, 5)])
def test_renewal_with_a_length_dependent_hazard_matches_enumeration(T, Lmax):
    hz = RisingHazard()

    def log_prior(b):                       # walk the gaps: H[r] with r + 1 frames in the running segment
        lp, r, bset = 0.0, 0, set(b)
        for s in range(1, T):
            h = float(hz.hazard(r))
            if s in bset:
                lp, r = lp + np.log(h), 0
            else:
                lp, r = lp + np.log1p(-h), r + 1
        return lp

    rng = np.random.default_rng(T)
    S = random_table(rng, T, Lmax)
    segs, logpost, Z = enumerate_posterior(T, table_seg_loglik(S), log_prior)
    res = fit_renewal_table(S, hz)
    assert res.log_evidence == pytest.approx(Z, abs=1e-9)
    np.testing.assert_allclose(res.boundary_prob, boundary_marginals(T, segs, logpost), atol=1e-9, rtol=0)
    assert tuple(res.map_boundaries) == segs[int(np.argmax(logpost))]
    np.testing.assert_allclose(np.exp(res.segment_logpost()), segment_marginals(T, Lmax, segs, logpost),
                               atol=1e-9, rtol=0)
