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
            X = laned[k].check_block(X)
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


def test_a_kernel_that_raises_fails_only_the_stream_it_stopped_in():
    """Jobs before the failing one keep their results, jobs it never reached run with run_finite (the same
    numbers), and only the failing job's stream is refused, here and in its later jobs of the call."""
    from actseg.service.models.gauss_wishart_poly import gw_filter_lane
    from actseg.service.kernels.lane_jobs import RUNNING
    rng = np.random.default_rng(3)
    m = GaussWishartPoly(2, order=1)
    names = ("a", "b", "c")
    laned = {k: OnlineSegmenter(m, lag=3, max_hypotheses=8) for k in names}
    alone = {k: OnlineSegmenter(m, lag=3, max_hypotheses=8) for k in names}
    registry = LaneRegistry()
    for k in names:                                     # some history first, through a lane that works
        X = rng.normal(size=(20, 2))
        batch = LaneBatch(registry)
        batch.add(laned[k], X)
        batch.prepare()
        batch.run()
        batch.finish()
        alone[k].run(X)
    kind = registry.slot(laned["a"])[0]

    def stops_in_job_1(handles, jobs, Xflat, Qflat, totals):
        gw_filter_lane(handles, jobs[:1], Xflat, Qflat, totals[:1])    # job 0 completes
        jobs[1, 8] = RUNNING                                             # job 1 raises half-way
        raise MemoryError("injected")
    real = kind.kernel
    kind.kernel = stops_in_job_1
    order = ["a", "b", "c", "b", "a"]
    blocks = [rng.normal(size=(int(rng.integers(1, 4)), 2)) for _ in order]
    batch = LaneBatch(registry)
    for k, X in zip(order, blocks):
        batch.add(laned[k], X)
    batch.prepare()
    batch.run()
    batch.finish()
    kind.kernel = real
    got = batch.results
    assert isinstance(got[1], MemoryError) and isinstance(got[3], MemoryError)      # stream b only
    for i in (0, 2, 4):                                                               # a, c, a: exact
        np.testing.assert_array_equal(got[i], alone[order[i]].run(blocks[i]))
    for k in ("a", "c"):
        _same(laned[k], alone[k])


def test_a_kernel_that_raises_before_any_job_costs_no_stream():
    registry = LaneRegistry()
    segs = [OnlineSegmenter(GaussWishartPoly(2), lag=2, max_hypotheses=8) for _ in range(2)]
    ref = [OnlineSegmenter(GaussWishartPoly(2), lag=2, max_hypotheses=8) for _ in range(2)]
    kind, _slot = registry.slot(segs[0])

    def broken(*args):
        raise MemoryError("injected")
    kind.kernel = broken
    batch = LaneBatch(registry)
    X = np.arange(8.0).reshape(4, 2) / 10
    for seg in segs:
        batch.add(seg, X)
    batch.prepare()
    batch.run()
    batch.finish()
    for got, seg, r in zip(batch.results, segs, ref):
        np.testing.assert_array_equal(got, r.run(X))
        _same(seg, r)
