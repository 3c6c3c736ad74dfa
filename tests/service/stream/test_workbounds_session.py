"""A stream takes a message in slices (service/stream/work_bounds.py): the same numbers as one engine run, no
update beyond MAX_UPDATE_BYTES, a long gap filled in over slices, refusals still whole, and a work model that
does not under-count the engine."""
from __future__ import annotations

import time

import numpy as np
import pytest

from actseg.protocol import Boundary, ErrorCode, Frames, StreamSettings, Update
from actseg.protocol.codec import encode_update
from actseg.protocol.limits import MAX_SLICE_WORK, MAX_UPDATE_BYTES
from actseg.service.daemon.config import Limits, ModelDefaults
from actseg.service.stream import work_bounds
from actseg.service.stream.session import SessionError, StreamSession, build_segmenter
from actseg.service.stream.settings import resolve_settings

DT = 1 / 120
FIXED = dict(order=3, noise_sd=0.05, coef_var=160.0, hazard=0.01)


def session_for(dims, lag, all_lags, decimation=1, max_hypotheses=64):
    s = resolve_settings(StreamSettings(dims, DT, lag=lag, all_lags=all_lags, decimation=decimation,
                                        max_hypotheses=max_hypotheses, **FIXED), ModelDefaults(), Limits())
    return StreamSession("s", s, Limits()), s


def motion(T, dims, seed=0):
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(scale=0.02, size=(T, dims)), axis=0)
    X[T // 2:] += rng.normal(size=dims)
    return X


@pytest.mark.parametrize("dims,lag,all_lags,decimation", [(1, 1024, True, 1), (4, 200, True, 4), (8, 30, False, 1)])
def test_slices_give_the_engine_s_numbers_and_bounded_updates(dims, lag, all_lags, decimation):
    session, settings = session_for(dims, lag, all_lags, decimation)
    T = min(4096, 262_144 // dims)
    X = motion(T, dims)
    out = session.process(Frames("s", 0, np.arange(T) * DT, X))
    ups = [m for m in out.published if isinstance(m, Update)]
    rows = session.slice_rows
    assert len(ups) == -(-(T // decimation) // rows)          # one update per slice
    for u in ups:
        assert u.p.shape[0] <= rows
        assert len(encode_update(u.stream, u.incarnation, u.seq, u.frame, u.lag, u.p, u.ts, u.step)) <= MAX_UPDATE_BYTES
    assert [m.seq for m in out.published] == sorted(m.seq for m in out.published)
    seg = build_segmenter(settings)
    Xa = X.reshape(-1, decimation, dims).mean(axis=1) if decimation > 1 else X
    Q = seg.run_finite(seg.check_block(Xa))
    P = np.concatenate([u.p for u in ups])
    assert np.array_equal(P, Q if all_lags else Q[:, lag])
    assert [u.frame for u in ups] == [k * rows * decimation for k in range(len(ups))]


def test_the_cut_does_not_depend_on_how_the_rig_batches():
    """Slices end where the stream's work budget does: frame by frame or in one message, the same q."""
    a, _ = session_for(1, 512, True)
    b, _ = session_for(1, 512, True)
    X = motion(1500, 1)
    whole = a.process(Frames("s", 0, np.arange(1500) * DT, X)).published
    parts = []
    for i in range(0, 1500, 7):
        parts.extend(b.process(Frames("s", i, np.arange(i, min(i + 7, 1500)) * DT, X[i:i + 7])).published)
    pa = np.concatenate([m.p for m in whole if isinstance(m, Update)])
    pb = np.concatenate([m.p for m in parts if isinstance(m, Update)])
    assert np.array_equal(pa, pb)
    ea = [(m.id, m.revision, m.p) for m in whole if isinstance(m, Boundary)]
    eb = [(m.id, m.revision, m.p) for m in parts if isinstance(m, Boundary)]
    assert ea == eb


def test_a_gap_longer_than_a_slice_is_filled_in_over_slices():
    session, settings = session_for(1, 1024, True)
    rows = session.slice_rows
    gap = 5 * rows + 3
    X = motion(40, 1)
    session.process(Frames("s", 0, np.arange(20) * DT, X[:20]))
    out = session.process(Frames("s", 20 + gap, np.arange(20 + gap, 40 + gap) * DT, X[20:]))
    assert out.missing == gap and out.accepted == 20 and out.rest is None
    assert session.next_counter == 40 + gap
    assert list(session.filled) == [(20, 20 + gap)]            # one range, however many slices filled it
    seg = build_segmenter(settings)
    Q = seg.run_finite(seg.check_block(np.vstack([X[:20], np.full((gap, 1), np.nan), X[20:]])))
    P = np.concatenate([m.p for m in out.published if isinstance(m, Update)])
    assert np.array_equal(P, Q[20:])
    ups = [m for m in out.published if isinstance(m, Update)]
    assert all(u.p.shape[0] <= rows for u in ups) and np.isnan(ups[0].ts).all()


def test_a_refused_message_changes_nothing_even_beyond_its_first_slice():
    session, _ = session_for(1, 1024, True)
    ts = np.arange(1000) * DT
    ts[900] = ts[899] - 1                           # backwards far beyond the first slice
    before = session.get_state()
    with pytest.raises(SessionError) as exc:
        session.admit(Frames("s", 0, ts, motion(1000, 1)))
    assert exc.value.code == ErrorCode.TIMESTAMPS_BACKWARDS
    after = session.get_state()
    assert session.next_counter == 0 and session.finished == 0
    assert all(np.array_equal(np.asarray(before[k]), np.asarray(after[k])) for k in before)


def test_settings_whose_one_frame_exceeds_a_slice_are_named():
    def resolved(dims, R):
        return resolve_settings(StreamSettings(dims, DT, lag=30, max_hypotheses=R, **FIXED), ModelDefaults(),
                                Limits(max_stream_bytes=2**31))
    assert work_bounds.settings_fit(resolved(512, 127)) is not None
    for dims in (30, 128, 256):
        assert work_bounds.settings_fit(resolved(dims, 192)) is None


def test_the_work_model_does_not_under_count_the_engine():
    """Measured engine time per work unit stays below 4 ns (a unit is meant as about 1 ns of a core): a slice
    stays within about 8 ms even on a loaded machine. Best of three runs."""
    for dims, lag, R in [(1, 1024, 192), (30, 45, 192), (64, 30, 64), (1, 30, 192)]:
        settings = resolve_settings(StreamSettings(dims, DT, lag=lag, max_hypotheses=R, decimation=1, **FIXED),
                                    ModelDefaults(), Limits())
        units = work_bounds.frame_work(dims, 3, R, lag)
        n = max(8, min(400, MAX_SLICE_WORK // units))
        X = motion(n + 8, dims)
        best = np.inf
        for _ in range(3):
            seg = build_segmenter(settings)
            seg.run_finite(X[:8])
            t0 = time.perf_counter()
            seg.run_finite(X[8:])
            best = min(best, (time.perf_counter() - t0) / n)
        assert best / units < 4e-9, (dims, lag, R, best, units)
