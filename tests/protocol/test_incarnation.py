"""Incarnations without a daemon process: how they are issued, kept by a checkpoint (and given to one written
before checkpoints held them), and followed by the subscriber's sequence tracking, its snapshot catch-up, the
live view, standing(), and the LSL results publisher."""
import time

import numpy as np
import pytest
import zmq

from actseg.client.boundary_events import standing
from actseg.client.bridges.lsl_outbound import LslResultsPublisher
from actseg.client.cli.live_view import LiveView
from actseg.client.subscriber import SequenceGap, SequenceTracker, Subscriber
from actseg.protocol import Boundary, SnapshotReply, StreamClosed, StreamOpened, Update, decode, encode
from actseg.protocol.incarnation import legacy_incarnation, new_incarnation, opened_at
from actseg.service.daemon.config import Limits
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import ResolvedSettings

SETTINGS = {"dims": 2, "dt": 0.01, "channels": [], "order": 1, "noise_sd": 0.1, "coef_var": 10.0, "nu": None,
            "hazard": 0.05, "lag": 3, "max_hypotheses": 16, "all_lags": False, "first_counter": 0, "profile": None,
            "granularity": "movements", "decimation": 1, "calibrate": False, "velocity_prec": 1.0}


def test_incarnations_increase_within_a_process_and_record_the_open_time():
    before = time.time()
    issued = [new_incarnation() for _ in range(2000)]           # many within one millisecond
    assert all(b > a for a, b in zip(issued, issued[1:]))
    assert all(1 <= i < 2**53 for i in issued)
    assert before - 0.002 <= opened_at(issued[0]) <= time.time() + 0.002
    # a clock that steps back does not make a later incarnation smaller
    assert new_incarnation(now_ms=1) > issued[-1]


def feed(session, n, start=0):
    X = np.cumsum(np.random.default_rng(start).normal(size=(n, 2)), axis=0)
    return [m for i in range(0, n, 5)
            for m in session.process(decode(encode(_frames(session.stream, start + i, X[i:i + 5])))).published]


def _frames(stream, counter, X):
    from actseg.protocol import Frames
    return Frames(stream, counter, (counter + np.arange(X.shape[0])) * 0.01, X)


def test_every_publication_of_a_session_carries_its_incarnation_and_a_checkpoint_keeps_it():
    s = StreamSession("s", ResolvedSettings(**SETTINGS), Limits())
    msgs = s.open_messages() + feed(s, 30)
    assert {m.incarnation for m in msgs} == {s.incarnation}
    assert s.snapshot().incarnation == s.incarnation and s.summary()["incarnation"] == s.incarnation
    restored = StreamSession.from_state(s.get_state(), Limits())
    assert restored.incarnation == s.incarnation
    assert {m.incarnation for m in feed(restored, 10, 30)} == {s.incarnation}
    assert StreamSession("s", ResolvedSettings(**SETTINGS), Limits()).incarnation > s.incarnation    # re-opened: a new one


def test_a_checkpoint_without_an_incarnation_gets_the_same_old_one_at_every_restore():
    s = StreamSession("s", ResolvedSettings(**SETTINGS), Limits())
    feed(s, 20)
    state = {k: v for k, v in s.get_state().items() if k != "incarnation"}
    a, b = StreamSession.from_state(dict(state), Limits()), StreamSession.from_state(dict(state), Limits())
    assert a.incarnation == b.incarnation == legacy_incarnation("s", str(state["settings"]))
    assert 1 <= a.incarnation < 2**11 and opened_at(a.incarnation) == 0.0     # older than any issued since
    assert a.seq == s.seq and a.next_counter == s.next_counter
    assert legacy_incarnation("t", str(state["settings"])) != a.incarnation


def test_tracker_follows_a_new_incarnation_and_drops_an_old_ones_late_messages():
    t = SequenceTracker()
    assert [t.check("a", 10, seq) for seq in (0, 1, 2)] == ["ok"] * 3
    assert t.check("a", 20, 0) == "ok"                  # re-opened: seq starts again
    assert t.check("a", 20, 1) == "ok" and t.incarnations == 1
    assert t.check("a", 10, 3) == "stale"               # a late message of the incarnation that is over
    gap = t.check("a", 30, 2)                           # the start of a newer one was lost
    assert isinstance(gap, SequenceGap) and (gap.expected, gap.received, gap.incarnation) == (0, 2, 30)
    assert t.check("b", 30, 7) == "ok"                  # another stream: joined late, no gap
    # a snapshot older than the incarnation followed changes nothing; a newer one is followed
    assert not t.covered_by("a", 20, 50) and t.check("a", 30, 3) == "ok"
    assert t.covered_by("a", 40, 5) and t.check("a", 40, 5) == "stale" and t.check("a", 40, 6) == "ok"


def _update(stream, incarnation, seq):
    return Update(stream, incarnation, seq, seq, 2, np.array([0.5]), np.array([0.0]))


def _snapshot(stream, incarnation, seq):
    return SnapshotReply(stream, incarnation, seq, 2, 0.01, 2)


@pytest.fixture
def subscriber():
    ctx = zmq.Context()
    pub = ctx.socket(zmq.PUB)
    port = pub.bind_to_random_port("tcp://127.0.0.1")
    sub = Subscriber(f"tcp://127.0.0.1:{port}", ["a"], control="tcp://127.0.0.1:1", context=ctx)
    yield sub
    sub.close()
    pub.close(linger=0)
    ctx.term()


def test_catch_up_skips_what_the_snapshot_covers_and_older_incarnations(subscriber, monkeypatch):
    for inc, seq in [(10, 4), (10, 5), (20, 0), (20, 1), (20, 2)]:
        subscriber._accept([b"a", encode(_update("a", inc, seq))], subscriber._pending)
    monkeypatch.setattr(subscriber, "snapshot", lambda stream: _snapshot(stream, 20, 1))
    subscriber.catch_up("a")
    assert [(m.incarnation, m.seq) for m in subscriber._pending] == [(20, 2)]


def test_catch_up_with_a_snapshot_of_an_incarnation_already_over_keeps_the_newer_messages(subscriber,
                                                                                         monkeypatch):
    for inc, seq in [(10, 7), (20, 0), (20, 1)]:
        subscriber._accept([b"a", encode(_update("a", inc, seq))], subscriber._pending)
    monkeypatch.setattr(subscriber, "snapshot", lambda stream: _snapshot(stream, 10, 9))
    subscriber.catch_up("a")
    assert [(m.incarnation, m.seq) for m in subscriber._pending] == [(10, 7), (20, 0), (20, 1)]
    subscriber._accept([b"a", encode(_update("a", 20, 2))], subscriber._pending)
    assert subscriber._pending[-1].seq == 2 and not subscriber.gaps


def test_live_view_starts_a_fresh_row_for_a_new_incarnation_and_ignores_an_old_one():
    view = LiveView()
    view.apply(StreamOpened("s", 10, 0, 3, 0.01, lag=2))
    view.apply(Boundary("s", 10, 3, "s:e0", 40, 0.4, 0.9))
    view.apply(_update("s", 10, 4))
    view.apply(StreamClosed("s", 10, 5, 60, "close"))
    view.apply(StreamOpened("s", 20, 0, 5, 0.02, lag=4))
    view.apply(Boundary("s", 10, 6, "s:e1", 80, 0.8, 0.9))     # late, of the incarnation that is over
    v = view.streams["s"]
    assert (v.incarnation, v.state, v.dt, v.lag, v.standing(), v.frames) == (20, "open", 0.02, 4, [], 0)


def test_standing_tells_incarnations_apart():
    first = [Boundary("s", 10, 1, "s:e0", 40, 0.4, 0.9, 0, False), Boundary("s", 10, 2, "s:e0", 44, 0.44, 0.9, 1)]
    second = [Boundary("s", 20, 1, "s:e0", 8, 0.08, 0.7, 0)]
    assert [(b.incarnation, b.frame) for b in standing(first + second)] == [(20, 8), (10, 44)]
    rows = [{"stream": b.stream, "incarnation": b.incarnation, "id": b.id, "frame": b.frame,
             "revision": b.revision, "confirmed": True} for b in first + second]
    assert [(r["incarnation"], r["frame"]) for r in standing(rows)] == [(20, 8), (10, 44)]


class FakeLsl:
    """Enough of pylsl for LslResultsPublisher: outlets that record what is pushed."""
    IRREGULAR_RATE, cf_string, cf_double64 = 0.0, "string", "double64"

    class _Node:
        def append_child(self, _name):
            return self

        def append_child_value(self, _name, _value):
            return self

    class StreamInfo:
        def __init__(self, name, kind, count, rate, fmt, source_id):
            self.name, self.rate = name, rate

        def desc(self):
            return FakeLsl._Node()

    class StreamOutlet:
        def __init__(self, info):
            self.info, self.samples, self.chunks = info, [], []

        def push_sample(self, sample, stamp):
            self.samples.append(sample[0])

        def push_chunk(self, chunk, stamps):
            self.chunks.append((np.asarray(chunk).ravel().tolist(), list(stamps)))

        def have_consumers(self):
            return False

    @staticmethod
    def local_clock():
        return 1000.0


def test_lsl_results_follow_a_new_incarnation_and_drop_an_old_one():
    import json
    pub = LslResultsPublisher(FakeLsl, "s", stamps="arrival", log=lambda text: None)
    pub.handle(StreamOpened("s", 10, 0, 3, 0.01, lag=1, decimation=1))
    pub.handle(Update("s", 10, 2, 0, 1, np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.01, 0.02])))
    first = pub.q_outlet
    pub.handle(StreamOpened("s", 20, 0, 5, 0.02, lag=2, decimation=1))
    pub.handle(Update("s", 10, 3, 3, 1, np.array([0.9]), np.array([0.03])))              # late: dropped
    pub.handle(Update("s", 20, 2, 0, 2, np.array([0.4, 0.5, 0.6]), np.array([0.0, 0.02, 0.04])))
    assert pub.incarnation == 20 and pub.q_outlet is not first and pub.q_outlet.info.rate == 50.0
    assert first.chunks[0][0] == [0.2, 0.3] and pub.q_outlet.chunks[0][0] == [0.6]
    markers = [json.loads(m) for m in pub.events_outlet.samples]
    assert [(m["type"], m["incarnation"], m["dims"]) for m in markers] == [("stream_opened", 10, 3),
                                                                            ("stream_opened", 20, 5)]
    assert pub.samples_pushed == 3
