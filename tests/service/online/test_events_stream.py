"""Boundary events on the real engine's output: a synthetic piecewise-cubic stream with known boundaries, the
equivalence of the input paths, the run-length recovery of trigger="recent", and checkpoints."""
from __future__ import annotations

import numpy as np
import pytest

from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.online.boundary_detector import BoundaryEventDetector, EventSettings, run_length_head

DT = 1 / 30


def piecewise_cubic(seed: int, T: int = 900, L: int = 3):
    """A fresh random cubic (position, velocity, acceleration, jerk terms) every 0.6-1.6 s, noise 0.02 rad."""
    rng = np.random.default_rng(seed)
    X = np.empty((T, L))
    starts, a = [], 0
    while a < T:
        n = int(rng.uniform(0.6, 1.6) / DT)
        t = np.arange(n)[:, None] * DT
        c = rng.normal(0, 1, (4, L)) * np.array([0.5, 1.0, 2.0, 2.0])[:, None]
        X[a:a + n] = (c[0] + c[1] * t + c[2] * t ** 2 + c[3] * t ** 3)[:T - a]
        if a:
            starts.append(a)
        a += n
    return X + rng.normal(0, 0.02, X.shape), np.array(starts)


def engine(lag: int, max_hypotheses: int | None = 256, L: int = 3):
    return OnlineSegmenter(GaussWishartPoly(dims=L, order=3, dt=DT), hazard=DT, lag=lag,
                           max_hypotheses=max_hypotheses)


def by_id(pubs):
    out = {}
    for e in pubs:
        out.setdefault(e.id, []).append(e)
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_known_boundary_is_one_confirmed_event(seed):
    X, truth = piecewise_cubic(seed)
    s = EventSettings.from_seconds(DT)                       # the defaults: lag 1.5 s, window 0.5 s
    Q = engine(s.lag).run(X)
    det = BoundaryEventDetector(s)
    pubs = det.feed_block(0, Q) + det.flush()
    events = by_id(pubs)
    finals = [v[-1] for v in events.values()]
    confirmed = np.array(sorted(e.frame for e in finals if e.confirmed))
    assert len(truth) >= 20
    # found within 2 frames (67 ms), one each: no confirmed event without a true boundary, none twice
    assert confirmed.size == truth.size
    assert np.abs(confirmed - truth).max() <= 2
    for id_, v in events.items():
        assert [e.revision for e in v] == list(range(len(v)))        # one id, consecutive revisions
        assert [e.final for e in v] == [False] * (len(v) - 1) + [True]
        assert abs(v[-1].frame - v[0].frame) <= s.window             # located near where it was announced
        assert all(e.emitted_at >= e.frame for e in v)
    assert sorted(events) == list(range(len(events)))
    # announced well before the lag: median first publication under half of it
    first = [v[0].emitted_at - truth[np.abs(truth - v[-1].frame).argmin()] for v in events.values()
             if v[-1].confirmed]
    assert np.median(first) < s.lag / 2


def test_feed_paths_and_a_longer_engine_lag_give_the_same_events():
    X, _ = piecewise_cubic(3, T=300)
    s = EventSettings(lag=20, window=9, dt=DT)
    seg = engine(20)
    updates = [seg.update(x) for x in X]
    det1 = BoundaryEventDetector(s)
    a = [e for u in updates for e in det1.feed_update(u)]
    b = BoundaryEventDetector(s).feed_block(0, np.array([u.lag_probs for u in updates]))
    c = BoundaryEventDetector(s).feed_block(0, engine(35).run(X))   # q_t(0..20) does not depend on the lag
    assert a == b and len(a) > 10
    assert [(e.id, e.frame, e.revision, e.final) for e in c] == [(e.id, e.frame, e.revision, e.final) for e in a]
    np.testing.assert_allclose([e.p for e in c], [e.p for e in a], rtol=0, atol=1e-12)


@pytest.mark.parametrize("max_hypotheses", [None, 12])
def test_recent_trigger_recovers_the_run_length_probabilities_from_q(max_hypotheses):
    X, _ = piecewise_cubic(4, T=240)
    D, W = 12, 6
    seg = engine(D, max_hypotheses)
    hist = np.zeros((W - 1, W - 1))
    worst = 0.0
    updates = []
    for x in X:
        u = seg.update(x)
        updates.append(u)
        rl = np.zeros(W)
        rl[:min(W, u.run_length_probs.size)] = u.run_length_probs[:W]
        worst = max(worst, np.abs(run_length_head(u.lag_probs, hist, u.frame, W) - rl).max())
        hist[u.frame % (W - 1)] = u.lag_probs[:W - 1]
    assert worst < 1e-12
    s = EventSettings(lag=D, window=W, trigger="recent", dt=DT)
    det_rl, det_q = BoundaryEventDetector(s), BoundaryEventDetector(s)
    with_rl = [e for u in updates for e in det_rl.feed_update(u)]
    from_q = [e for u in updates for e in det_q.feed(u.frame, u.lag_probs)]
    assert with_rl == from_q and len(with_rl) >= 5


@pytest.mark.parametrize("trigger", ["scan", "recent"])
def test_checkpoint_continues_exactly(trigger):
    X, _ = piecewise_cubic(5, T=400)
    s = EventSettings(lag=30, window=15, trigger=trigger, dt=DT)
    Q = engine(30).run(X)
    ref = BoundaryEventDetector(s)
    expected = ref.feed_block(0, Q) + ref.flush()
    for cut in (37, 150, 263):
        det = BoundaryEventDetector(s)
        got = det.feed_block(0, Q[:cut])
        state = det.get_state()
        assert all(isinstance(v, (int, np.ndarray)) for v in state.values())
        det2 = BoundaryEventDetector.from_state(s, {k: (v.copy() if isinstance(v, np.ndarray) else v)
                                                    for k, v in state.items()})
        got += det2.feed_block(cut, Q[cut:]) + det2.flush()
        assert got == expected
