"""The contract every registered observation model (actseg.service.models.MODELS) keeps, checked the same way for
each: the one-frame predictives it reports are log densities that chain to its closed-form segment evidence; many
slots at once give what each slot gives alone; slots and statistics are independent copies; its settings rebuild
it; the online filter over it equals brute-force enumeration, and its compiled paths equal the plain ones.

A new model is one file plus one line in MODELS; it needs an entry in EXAMPLES below, and the suite fails until it
has one."""
from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest

from actseg.service import OnlineSegmenter
from actseg.service.models import MODELS, BernoulliBeta, GaussWishartPoly, ObservationModel, model_from_dict
from actseg.service.models.gauss_wishart_poly_reference import GaussWishartPolyReference
from tests.reference.brute_force import filtering_posterior


@dataclass(frozen=True)
class Example:
    build: Callable[[], ObservationModel]                # a small instance of the registered class
    frames: Callable[[np.random.Generator, int], np.ndarray]   # (T, dims) frames with a change half way
    support: tuple | None = None        # discrete models: every value a channel takes (its predictives sum to 1)
    grid: tuple = (6.0, 0.05)           # continuous models: half-width and step of the grid a predictive is
                                        # integrated over, around the last frame
    reference: type | None = None       # a plain implementation its compiled kernels must agree with


def _smooth(rng, T, dims=2):
    X = np.cumsum(rng.normal(0.0, 0.2, (T, dims)), axis=0) * 0.3
    X[T // 2:] += 1.0
    return X


def _binary(rng, T, dims=3):
    p = np.where(np.arange(T) < T // 2, 0.15, 0.8)[:, None]
    return (rng.random((T, dims)) < p).astype(float)


EXAMPLES = {
    "gauss_wishart_poly": Example(lambda: GaussWishartPoly(dims=2, order=2, dt=0.05, noise_sd=0.2, coef_var=10.0),
                                  _smooth, reference=GaussWishartPolyReference),
    "bernoulli_beta": Example(lambda: BernoulliBeta(dims=3, gamma=0.7, delta=1.3), _binary, support=(0.0, 1.0)),
}

T = 10
MISSING = 4                                   # a frame lost in the middle of the examples' segments


def close(a, b, tol=1e-9):
    return abs(a - b) <= tol * max(1.0, abs(a), abs(b))


@pytest.fixture(params=sorted(MODELS))
def case(request):
    name = request.param
    if name not in EXAMPLES:
        pytest.fail(f"registered model {name!r} has no example configuration in {__name__}.EXAMPLES")
    example = EXAMPLES[name]
    model = example.build()
    assert type(model) is MODELS[name] and model.name == name
    X = example.frames(np.random.default_rng(sorted(MODELS).index(name)), T)
    assert X.shape == (T, model.dims)
    return model, example, X


def with_missing(X):
    X = X.copy()
    X[MISSING] = np.nan
    return X


def sequential(model, X, stats=None, slot_count=1, start=0):
    """One-frame log predictives of X fed to slot 0 as one segment, X[0] being its frame `start` (shared-frame
    path)."""
    stats = model.new_stats(slot_count) if stats is None else stats
    out, preds = np.zeros(slot_count), []
    for t, x in enumerate(X, start):
        model.step(stats, 1, x, np.array([t], dtype=np.int64), out)
        preds.append(out[0])
    return np.array(preds), stats


def test_every_registered_model_has_an_example():
    assert sorted(EXAMPLES) == sorted(MODELS)


def test_sequential_log_predictives_sum_to_the_segment_log_evidence(case):
    model, _, X = case
    for data in (X, with_missing(X)):
        preds, _ = sequential(model, data)
        assert np.isfinite(preds).all()
        for n in range(1, T + 1):
            assert close(preds[:n].sum(), model.segment_loglik(data[:n])), n
    preds, _ = sequential(model, with_missing(X))
    assert preds[MISSING] == 0.0                                          # a missing frame scores nothing


def test_predictives_are_normalised(case):
    """exp(log predictive) sums to 1 over every frame a discrete model can see, or integrates to 1 over a grid
    around the last frame for a continuous one: the numbers are log probabilities (densities), not scores."""
    model, example, X = case
    if example.support is not None:
        frames = np.array(list(itertools.product(example.support, repeat=model.dims)))
        cell = 1.0
    else:
        half, step = example.grid
        axis = np.arange(-half, half, step) + step / 2
        frames = X[4] + np.stack(np.meshgrid(*[axis] * model.dims, indexing="ij"), -1).reshape(-1, model.dims)
        cell = step ** model.dims
    N = len(frames)
    stats, out = model.new_stats(N), np.zeros(N)
    for t in range(5):                                        # every slot holds the same 5-frame segment
        model.step(stats, N, X[t], np.full(N, t, dtype=np.int64), out)
    model.step(stats, N, frames, np.full(N, 5, dtype=np.int64), out)
    assert np.isfinite(out).all()
    if example.support is not None:
        assert (out <= 0.0).all()
    tolerance = 1e-12 if example.support is not None else 1e-6      # a sum, or a Riemann sum of a density
    assert abs(float(np.exp(out).sum()) * cell - 1.0) < tolerance


def test_segment_table_equals_the_closed_form_for_every_segment(case):
    model, _, X = case
    for data in (X, with_missing(X)):
        table = model.segment_loglik_table(data)
        for c in range(T):
            for j in range(T):
                if c + j < T:
                    assert close(table[c, j], model.segment_loglik(data[c:c + j + 1])), (c, j)
                else:
                    assert table[c, j] == -np.inf


def test_many_slots_at_once_equal_each_slot_alone(case):
    """Online filtering: slot h holds the segment that started at frame h and gets the same frame as the others."""
    model, _, X = case
    X = with_missing(X)
    H = 4
    together = model.new_stats(H)
    got = np.full((T, H), np.nan)
    out = np.zeros(H)
    for t in range(T):
        n = min(t + 1, H)
        rel = np.array([t - h for h in range(n)], dtype=np.int64)
        if t < H:
            model.reset(together, t)
        model.step(together, n, X[t], rel, out)
        got[t, :n] = out[:n]
    for h in range(H):
        alone, _ = sequential(model, X[h:])
        assert np.allclose(got[h:, h], alone, rtol=1e-12, atol=1e-12), h


def test_copied_reset_and_grown_slots_are_independent(case):
    model, _, X = case
    prior_preds, _ = sequential(model, X)
    stats = model.new_stats(3)
    first, _ = sequential(model, X[:4], stats, 3)
    model.copy_slot(stats, 0, 1)
    copied = {k: a[..., 1].copy() for k, a in stats.items()}
    rest, _ = sequential(model, X[4:], stats, 3, start=4)                    # slot 0 only
    assert all(np.array_equal(a[..., 1], copied[k]) for k, a in stats.items())
    model.copy_slot(stats, 1, 0)                                           # slot 1's state, back in slot 0
    again, _ = sequential(model, X[4:], stats, 3, start=4)
    assert np.array_equal(again, rest) and close(first.sum() + rest.sum(), prior_preds.sum())

    grown = model.grow_stats(stats, 9)
    for k, a in stats.items():
        assert np.array_equal(grown[k][..., :3], a[..., :3])
    model.copy_slot(grown, 7, 0)                                           # a new slot is at the prior
    fresh, _ = sequential(model, X, grown, 9)
    assert np.array_equal(fresh, prior_preds)
    sequential(model, X[:3], stats, 3)
    model.reset(stats, 0)
    reset, _ = sequential(model, X, stats, 3)
    assert np.array_equal(reset, prior_preds)

    other = model.new_stats(3)                                             # statistics share no arrays
    sequential(model, X, other, 3)
    untouched, _ = sequential(model, X, model.new_stats(3), 3)
    assert np.array_equal(untouched, prior_preds)


def test_settings_rebuild_the_same_model(case):
    model, _, X = case
    settings = json.loads(json.dumps(model.to_dict()))
    assert settings["model"] == model.name
    rebuilt = model_from_dict(settings)
    assert type(rebuilt) is type(model) and rebuilt.to_dict() == model.to_dict()
    assert np.array_equal(sequential(rebuilt, X)[0], sequential(model, X)[0])
    assert rebuilt.segment_loglik(X) == model.segment_loglik(X)


def test_frames_of_the_wrong_shape_are_refused(case):
    model, _, X = case
    with pytest.raises(ValueError):
        model.check_block(np.zeros((T, model.dims + 1)))
    with pytest.raises(ValueError):
        model.check_block(X[0])


@pytest.mark.parametrize("lag", [0, 3])
def test_online_filter_equals_enumeration(case, lag):
    model, _, X = case
    X = X[:8]
    h = 0.2
    reference = filtering_posterior(model, X, lambda r: h, lag)
    compiled = OnlineSegmenter(model, hazard=h, lag=lag, max_hypotheses=None).run(X)
    generic = OnlineSegmenter(model, hazard=h, lag=lag, max_hypotheses=None)
    generic.use_compiled = False
    plain = generic.run(X)
    stepwise = OnlineSegmenter(model, hazard=h, lag=lag, max_hypotheses=None)
    for t, (_run, q, log_z) in enumerate(reference):
        u = stepwise.update(X[t])
        np.testing.assert_allclose(u.lag_probs, q, atol=1e-9, rtol=0)
        assert close(u.log_evidence, log_z)
    np.testing.assert_allclose(compiled, np.array([r[1] for r in reference]), atol=1e-9, rtol=0)
    np.testing.assert_allclose(compiled, plain, atol=1e-12, rtol=0)
    assert close(generic.log_evidence, reference[-1][2])


def test_compiled_kernels_equal_the_reference_implementation(case):
    model, example, X = case
    if example.reference is None:
        return                                     # no separate plain implementation of this model
    reference = example.reference(**{k: v for k, v in model.to_dict().items() if k != "model"})
    data = with_missing(X)
    assert np.allclose(sequential(model, data)[0], sequential(reference, data)[0], rtol=1e-10, atol=1e-10)
    assert np.allclose(model.segment_loglik_table(data), reference.segment_loglik_table(data), rtol=1e-10,
                       atol=1e-10, equal_nan=False)
    fast = OnlineSegmenter(model, hazard=0.1, lag=4, max_hypotheses=6, on_nan="missing").run(data)
    slow = OnlineSegmenter(reference, hazard=0.1, lag=4, max_hypotheses=6, on_nan="missing").run(data)
    np.testing.assert_allclose(fast, slow, atol=1e-10, rtol=0)
    assert math.isfinite(float(fast.sum()))
