"""StreamSession: the daemon's per-stream pipeline without sockets, against the engine called directly."""
import numpy as np
import pytest

from actseg.protocol import Boundary, ErrorCode, Frames, Open, StreamClosed, StreamSettings, Update
from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.daemon.config import PAPER_DEFAULTS, Limits, ModelDefaults
from actseg.service.stream.event_policy import ThresholdAtLag
from actseg.service.stream.session import SessionError, StreamSession
from actseg.service.stream.settings import resolve_settings

DIMS, LAG, DT = 3, 6, 1 / 120


def piecewise(T=240, seed=0):
    """Three segments of smooth random motion with jumps in level and slope: clear boundaries."""
    rng = np.random.default_rng(seed)
    t = np.arange(T)[:, None] * DT
    X = np.zeros((T, DIMS))
    for start in (0, T // 3, 2 * T // 3):
        X[start:] += rng.normal(size=DIMS) * 0.6 + rng.normal(size=DIMS) * 3.0 * (t[start:] - t[start])
    return X + rng.normal(scale=0.01, size=X.shape)


def make_session(first_counter=0, max_gap=50, policy="detector", **kw) -> StreamSession:
    msg = Open("s", DIMS, DT, lag=LAG, max_hypotheses=32, first_counter=first_counter, **kw)
    return StreamSession("s", resolve_settings(msg.settings(), PAPER_DEFAULTS, Limits(max_gap_frames=max_gap)),
                         Limits(max_gap_frames=max_gap), policy=policy)


def engine():
    model = GaussWishartPoly(dims=DIMS, order=3, dt=DT, coef_var=160.0, noise_sd=0.05)
    return OnlineSegmenter(model, hazard=1 / 120, lag=LAG, max_hypotheses=32, on_nan="missing")


def feed(session, X, counters, batch):
    """Send X with the given counters in batches (split where counters jump); returns all published msgs."""
    out = []
    i = 0
    while i < len(X):
        j = min(i + batch, len(X))
        breaks = np.flatnonzero(np.diff(counters[i:j]) != 1)
        if breaks.size:
            j = i + int(breaks[0]) + 1
        res = session.process(Frames("s", int(counters[i]), counters[i:j] * DT, X[i:j]))
        out.extend(res.published)
        i = j
    return out


def probs(msgs):
    return np.concatenate([m.p for m in msgs if isinstance(m, Update)])


def test_batches_equal_frame_by_frame_engine_updates():
    X = piecewise()
    expected = np.array([u.lag_probs[LAG] for u in map(engine().update, X)])
    for batch in (1, 7, 240):
        got = probs(feed(make_session(), X, np.arange(len(X)), batch))
        assert np.array_equal(got, expected), batch


def test_counter_gap_is_missing_frames_exactly():
    X = piecewise()
    keep = np.r_[0:50, 58:150, 151:240]          # frames 50..57 and 150 never sent
    session = make_session()
    msgs = feed(session, X[keep], keep, batch=5)
    reference = X.copy()
    reference[[*range(50, 58), 150]] = np.nan
    expected = engine().run(reference)[:, LAG]
    assert np.array_equal(probs(msgs), expected)
    ts = np.concatenate([m.ts for m in msgs if isinstance(m, Update)])
    assert np.isnan(ts[50:58]).all() and np.isnan(ts[150]) and not np.isnan(np.delete(ts, [*range(50, 58), 150])).any()
    assert session.frames == 240 and session.next_counter == 240


def test_duplicates_are_dropped_without_touching_the_state():
    X = piecewise()
    a, b = make_session(), make_session()
    ref = probs(feed(a, X, np.arange(240), 10))
    got = feed(b, X[:100], np.arange(100), 10)
    res = b.process(Frames("s", 90, np.arange(90, 100) * DT, X[90:100]))        # a full re-send
    assert res.published == [] and res.duplicates == 10 and res.warning.code == ErrorCode.DUPLICATE_FRAMES
    res = b.process(Frames("s", 95, np.arange(95, 110) * DT, X[95:110]))        # overlaps: 5 old, 10 new
    assert res.duplicates == 5 and res.accepted == 10
    got += res.published + feed(b, X[110:], np.arange(110, 240), 10)
    assert np.array_equal(probs(got), ref)


def test_late_frames_after_a_gap_are_dropped_as_late():
    X = piecewise()
    s = make_session()
    feed(s, X[:20], np.arange(20), 20)
    s.process(Frames("s", 25, np.arange(25, 30) * DT, X[25:30]))                # 20..24 filled as missing
    res = s.process(Frames("s", 22, np.arange(22, 27) * DT, X[22:27]))
    assert res.late == 3 and res.duplicates == 2 and res.warning.code == ErrorCode.LATE_FRAMES


@pytest.mark.parametrize("make_bad,code", [
    (lambda X: Frames("s", 5, np.array([0.5, 0.4]), X[:2]), ErrorCode.TIMESTAMPS_BACKWARDS),
    (lambda X: Frames("s", 5, np.array([0.001]), X[:1]), ErrorCode.TIMESTAMPS_BACKWARDS),
    (lambda X: Frames("s", 5 + 51, np.array([9.0]), X[:1]), ErrorCode.GAP_TOO_LARGE),
    (lambda X: Frames("s", 5, np.array([9.0]), np.zeros((1, DIMS + 1))), ErrorCode.DIMS_MISMATCH),
])
def test_refused_frames_leave_the_stream_unchanged(make_bad, code):
    X = piecewise()
    s, ref = make_session(), make_session()
    first = feed(s, X[:5], np.arange(5), 5)
    feed(ref, X[:5], np.arange(5), 5)
    before = s.get_state()
    with pytest.raises(SessionError) as info:
        s.process(make_bad(X))
    assert info.value.code == code
    after = s.get_state()
    assert before.keys() == after.keys()
    for k in before:
        assert np.array_equal(np.asarray(before[k]), np.asarray(after[k])), k
    assert np.array_equal(probs(feed(s, X[5:], np.arange(5, 240), 9)), probs(feed(ref, X[5:], np.arange(5, 240), 9)))
    assert first


def test_counter_before_first_counter():
    s = make_session(first_counter=1000)
    with pytest.raises(SessionError) as info:
        s.process(Frames("s", 999, np.array([0.0]), np.zeros((1, DIMS))))
    assert info.value.code == ErrorCode.BAD_COUNTER
    res = s.process(Frames("s", 1000, np.array([0.0]), np.zeros((1, DIMS))))
    assert res.accepted == 1 and res.published[0].frame == 0


def test_sequence_numbers_are_contiguous_from_open_to_close():
    X = piecewise()
    s = make_session()
    msgs = [s.opened_message()] + feed(s, X, np.arange(240), 8) + s.close()
    assert [m.seq for m in msgs] == list(range(len(msgs)))
    assert isinstance(msgs[-1], StreamClosed) and msgs[-1].frames == 240
    assert any(isinstance(m, Boundary) for m in msgs)


def test_default_detector_policy_finds_each_boundary_once_with_a_stable_id():
    X = piecewise()
    s = make_session()
    msgs = feed(s, X, np.arange(240), 16) + s.close()
    events = [m for m in msgs if isinstance(m, Boundary)]
    final = [e for e in events if e.final]
    assert [(e.frame, e.id, e.confirmed) for e in final] == [(80, "s:e0", True), (160, "s:e1", True)]
    assert {e.id for e in events} == {"s:e0", "s:e1"}       # revisions keep the id
    assert all(0.5 <= e.p <= 1.0 for e in final)


def test_threshold_policy_matches_its_definition():
    X = piecewise()
    s = make_session(policy="threshold")
    msgs = feed(s, X, np.arange(240), 16)
    Q = engine().run(X)
    expected = [b for b in range(1, 240 - LAG) if Q[b + LAG, LAG] >= 0.5]
    events = [m for m in msgs if isinstance(m, Boundary)]
    assert [e.frame for e in events] == expected and expected, expected
    for e in events:
        assert e.id == f"s:{e.frame}" and e.p == Q[e.frame + LAG, LAG] and e.time == e.frame * DT
    # at close the last LAG frames are decided with q_{T-1}
    tail = [m.frame for m in s.close() if isinstance(m, Boundary)]
    assert tail == [b for b in range(240 - LAG, 240) if Q[-1, 239 - b] >= 0.5]


def test_policy_decides_each_frame_once():
    pol = ThresholdAtLag(lag=2, threshold=0.5)
    Q = np.array([[1, 0, 0], [0.9, 0.1, 0], [0.2, 0.8, 0.7], [0.1, 0.3, 0.6]], dtype=float)
    assert [(e.frame, e.p) for e in pol.feed(0, Q)] == [(1, 0.6)]     # frame 0 (0.7 at t=2) is never announced
    assert pol.decided_through == 1
    assert [e.frame for e in pol.flush(3, Q[-1])] == []                 # frames 2, 3: q_3(1)=0.3, q_3(0)=0.1


def test_checkpoint_state_restores_exactly():
    X = piecewise()
    ref = make_session()
    ref_msgs = [ref.opened_message()] + feed(ref, X, np.arange(240), 10) + ref.close()
    a = make_session()
    msgs = [a.opened_message()] + feed(a, X[:130], np.arange(130), 10)
    state = a.get_state()
    assert all(isinstance(v, (np.ndarray, int, float, str, bool, np.generic)) for v in state.values())
    b = StreamSession.from_state(state, Limits(max_gap_frames=50))
    msgs += feed(b, X[130:], np.arange(130, 240), 10) + b.close()
    assert [(m.TYPE, m.seq) for m in msgs] == [(m.TYPE, m.seq) for m in ref_msgs]
    assert np.array_equal(probs(msgs), probs(ref_msgs))
    assert [m.frame for m in msgs if isinstance(m, Boundary)] == [m.frame for m in ref_msgs if isinstance(m, Boundary)]


def test_snapshot_covers_the_last_seq():
    X = piecewise()
    s = make_session()
    assert s.snapshot().q is None
    msgs = [s.opened_message()] + feed(s, X[:100], np.arange(100), 10)
    snap = s.snapshot()
    assert snap.seq == msgs[-1].seq and snap.frame == 99 and snap.next_counter == 100
    assert np.array_equal(snap.q, engine().run(X[:100])[-1])
    assert [e["frame"] for e in snap.events] == [m.frame for m in msgs if isinstance(m, Boundary)]


def test_resolve_settings_defaults_and_refusals():
    lim = Limits(max_lag=40, max_hypotheses=100)
    s = resolve_settings(StreamSettings(4, 0.01), ModelDefaults(order=2, lag=12, max_hypotheses=64), lim)
    # 100 Hz is analysed at 33 Hz (decimation 3); the hazard is per analysis frame (a mean segment of 1 s)
    assert (s.order, s.lag, s.max_hypotheses, s.nu, s.decimation) == (2, 12, 64, None, 3)
    assert s.hazard == pytest.approx(0.03) and not s.calibrate           # the daemon fixed a model setting
    s = resolve_settings(StreamSettings(4, 0.01, max_hypotheses=50), ModelDefaults(order=2, lag=12), lim)
    assert (s.order, s.lag, s.max_hypotheses, s.noise_sd, s.coef_var) == (2, 12, 50, 0.05, 160.0)
    for msg, code in [(Open("s", 4, 0.01, lag=41, max_hypotheses=5), ErrorCode.LIMIT_EXCEEDED),
                      (Open("s", 4, 0.01, max_hypotheses=0), ErrorCode.LIMIT_EXCEEDED),
                      (Open("s", 4, 0.01, max_hypotheses=5, profile="fast"), ErrorCode.BAD_SETTINGS)]:
        with pytest.raises(SessionError) as info:
            resolve_settings(msg.settings(), PAPER_DEFAULTS, lim)
        assert info.value.code == code


def test_open_naming_a_profile_or_granularity_takes_its_settings(tmp_path, monkeypatch):
    from actseg.service.calibration.granularity import preset
    want = preset("movements").settings(4, 1 / 30)
    s = resolve_settings(StreamSettings(4, 1 / 30, granularity="movements"), ModelDefaults(), Limits())
    assert (s.order, s.noise_sd, s.coef_var) == (want["order"], want["noise_sd"], want["coef_var"])
    assert s.order == 3 and s.hazard == pytest.approx(want["hazard"])
    s = resolve_settings(StreamSettings(4, 1 / 30, granularity="movements", order=2), ModelDefaults(), Limits())
    assert s.order == 2                                       # what the open message says wins
    preset("movements").save(tmp_path / "lab7.toml")
    monkeypatch.setenv("ACTSEG_PROFILE_DIR", str(tmp_path))
    s = resolve_settings(StreamSettings(4, 1 / 30, profile="lab7"), ModelDefaults(), Limits())
    assert s.order == 3 and s.noise_sd == want["noise_sd"]
    s = resolve_settings(StreamSettings(4, 1 / 120, granularity="movements"), ModelDefaults(), Limits())
    assert s.decimation == 4 and s.order == 3                # a 120 Hz stream is analysed at the preset's 30 Hz
    s = resolve_settings(StreamSettings(4, 1 / 120, profile="lab7"), ModelDefaults(), Limits())
    assert s.decimation == 4                                  # a 30 Hz profile sets a 120 Hz stream's rate
    for msg in (Open("s", 4, 1 / 120, profile="lab7", decimation=1),    # ... and refuses another
                Open("s", 4, 1 / 100, profile="lab7"),                  # 100 Hz is no multiple of 30 Hz
                Open("s", 4, 1 / 30, profile="nope")):
        with pytest.raises(SessionError) as info:
            resolve_settings(msg.settings(), PAPER_DEFAULTS, Limits())
        assert info.value.code == ErrorCode.BAD_SETTINGS


def test_engine_memory_budget_per_stream():
    from actseg.service.stream.settings import engine_bytes
    small = resolve_settings(StreamSettings(30, DT), PAPER_DEFAULTS, Limits())
    assert 0.9e6 < engine_bytes(small) < 1e6                   # L=30, R=192 (the default): about 0.95 MB
    auto = resolve_settings(StreamSettings(30, DT), ModelDefaults(), Limits())
    # a 60-s window of 30 Hz analysis frames kept for calibrations and replays (430 kB)
    assert 1.3e6 < engine_bytes(auto) < 1.5e6
    with pytest.raises(SessionError) as info:
        resolve_settings(StreamSettings(512, DT, max_hypotheses=4096), ModelDefaults(), Limits())
    assert info.value.code == ErrorCode.LIMIT_EXCEEDED and "MiB" in info.value.message
    # the estimate matches what the engine allocates (within the per-slot bookkeeping)
    seg = StreamSession("s", small, Limits()).seg
    stats = getattr(seg, "_stats", None)          # engine internals: checked while they look like this
    if isinstance(stats, dict):
        allocated = sum(a.nbytes for a in stats.values())
        assert 0.8 < allocated / engine_bytes(small) < 1.2
