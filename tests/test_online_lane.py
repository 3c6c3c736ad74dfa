"""Many streams in one compiled call (service/online/lane.py) give exactly the numbers each stream's own
run() gives: q, log evidence, pruned mass, missing frames and the hypotheses, to the bit."""
import numpy as np
import pytest

from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.models.gauss_wishart_poly_reference import GaussWishartPolyReference
from actseg.service.online.lane import LaneBatch, LaneRegistry


def _streams(rng, models, T):
    data = []
    for m in models:
        X = np.cumsum(rng.normal(0, 0.05, (T, m.dims)), axis=0)
        X[rng.integers(0, T, 3)] = np.nan          # missing frames
        data.append(X)
    return data


def _same(a: OnlineSegmenter, b: OnlineSegmenter) -> None:
    assert (a.n, a.t, a.missing_frames) == (b.n, b.t, b.missing_frames)
    assert a.log_evidence == b.log_evidence and a.pruned_mass == b.pruned_mass
    np.testing.assert_array_equal(a._logw[:a.n], b._logw[:b.n])
    np.testing.assert_array_equal(a._runlen[:a.n], b._runlen[:b.n])
    for key in a._stats:
        np.testing.assert_array_equal(a._stats[key][..., :a.n], b._stats[key][..., :b.n])


@pytest.mark.parametrize("max_h", [8, 40, None])
def test_a_lane_of_many_streams_equals_each_stream_run_alone(max_h):
    rng = np.random.default_rng(5)
    models = [GaussWishartPoly(3, order=2), GaussWishartPoly(2, order=0, dt=0.01), GaussWishartPoly(3, order=2),
              GaussWishartPolyReference(2, order=1)]      # the last one has no lane kernel: run() in its turn
    lags = [4, 0, 7, 3]
    data = _streams(rng, models, 150)
    lone = [OnlineSegmenter(m, lag=D, max_hypotheses=max_h, on_nan="missing") for m, D in zip(models, lags)]
    laned = [OnlineSegmenter(m, lag=D, max_hypotheses=max_h, on_nan="missing") for m, D in zip(models, lags)]
    registry = LaneRegistry()
    t = [0] * len(models)
    while min(t) < 150:
        batch = LaneBatch(registry)
        expected = []
        for _ in range(int(rng.integers(1, 9))):
            k = int(rng.integers(0, len(models)))
            n = int(rng.integers(1, 6))
            X = data[k][t[k]:t[k] + n]
            if X.shape[0] == 0:
                continue
            t[k] += X.shape[0]
            X = laned[k]._check_block(X)
            batch.add(laned[k], X)
            expected.append(lone[k].run(X))
        batch.prepare()
        batch.run()
        batch.finish()
        assert len(batch.results) == len(expected)
        for got, want in zip(batch.results, expected):
            np.testing.assert_array_equal(got, want)
    for a, b in zip(laned, lone):
        _same(a, b)
    assert sum(1 for s in laned if registry.slot(s) is not None) == 3
    assert laned[0].n > 1 and laned[0].missing_frames > 0


def test_slots_are_reused_and_a_grown_segmenter_is_registered_again():
    registry = LaneRegistry()
    m = GaussWishartPoly(2, order=1)
    a, b = OnlineSegmenter(m, lag=2, max_hypotheses=None), OnlineSegmenter(m, lag=2, max_hypotheses=None)
    kind, slot_a = registry.slot(a)
    _kind, slot_b = registry.slot(b)
    assert slot_a != slot_b and registry.slot(a) == (kind, slot_a)
    a._grow(256)                                        # new arrays: the old handle would write to freed ones
    assert registry.slot(a) == (kind, slot_a) and kind.handles[slot_a][0] is a._stats["W"]
    registry.release(a)
    assert kind.handles[slot_a][0].size == 0            # the released slot no longer holds a's arrays
    c = OnlineSegmenter(m, lag=2, max_hypotheses=None)
    assert registry.slot(c) == (kind, slot_a) and len(registry) == 2


def test_a_failing_stream_without_a_kernel_stops_only_itself():
    registry = LaneRegistry()
    good = OnlineSegmenter(GaussWishartPoly(2), lag=2, max_hypotheses=8)
    bad = OnlineSegmenter(GaussWishartPolyReference(2), lag=2, max_hypotheses=8)
    bad.run_finite = lambda X: (_ for _ in ()).throw(FloatingPointError("injected"))
    alone = OnlineSegmenter(GaussWishartPoly(2), lag=2, max_hypotheses=8)
    batch = LaneBatch(registry)
    X = np.zeros((3, 2))
    batch.add(good, X)
    batch.add(bad, X)
    batch.add(good, X + 1)
    batch.prepare()
    batch.run()
    batch.finish()
    assert isinstance(batch.results[1], FloatingPointError)
    np.testing.assert_array_equal(batch.results[0], alone.run(X))
    np.testing.assert_array_equal(batch.results[2], alone.run(X + 1))


def test_a_kernel_call_that_raises_fails_every_job_of_that_call_and_no_other():
    registry = LaneRegistry()
    a, b = (OnlineSegmenter(GaussWishartPoly(2), lag=2, max_hypotheses=8) for _ in range(2))
    other = OnlineSegmenter(GaussWishartPolyReference(2), lag=2, max_hypotheses=8)
    kind, _slot = registry.slot(a)

    def broken(*args):
        raise MemoryError("injected")
    kind.kernel = broken
    batch = LaneBatch(registry)
    for seg in (a, other, b):
        batch.add(seg, np.zeros((2, 2)))
    batch.prepare()
    batch.run()
    batch.finish()
    assert isinstance(batch.results[0], MemoryError) and isinstance(batch.results[2], MemoryError)
    assert batch.results[1].shape == (2, 3) and (a.t, b.t, other.t) == (0, 0, 2)
