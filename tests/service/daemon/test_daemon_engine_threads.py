"""Engine threads (service/daemon/engine_pool.py): a batch's streams run in parallel, and nothing a peer or a
subscriber sees changes — the same messages give the same publications and replies, byte for byte."""
import itertools
import threading
from unittest import mock

import numpy as np
import pytest

from actseg.protocol import REPLY, Close, Heartbeat, Open, decode, encode
from actseg.protocol.codec import encode_frames
from actseg.service.daemon.engine_pool import EnginePool, resolve_workers, spread
from tests.service.daemon.test_reliability_fuzz import make_daemon


def test_spread_keeps_each_group_whole_and_in_order_and_balances_the_lanes():
    groups = [["a1", "a2", "a3", "a4"], ["b1"], ["c1", "c2"], ["d1", "d2"], ["e1"]]
    lanes = spread(groups, 2)
    assert sorted(len(lane) for lane in lanes) == [5, 5]
    for g in groups:
        holder = [lane for lane in lanes if g[0] in lane]
        assert len(holder) == 1
        lane = holder[0]
        assert [lane.index(x) for x in g] == sorted(lane.index(x) for x in g)   # order kept
    assert spread([["x"]], 4) == [["x"]]               # never more lanes than groups
    assert spread(groups, 1) == [[x for g in groups for x in g]]   # one lane: everything, in arrival order
    assert len(spread(groups, 8)) == 5


def test_lanes_run_concurrently_and_all_of_them_run():
    pool = EnginePool(3)
    barrier = threading.Barrier(3, timeout=10)   # breaks (raises) unless three lanes wait on it at the same time
    done = []

    def work(lane):
        if lane[0] <= 3:                          # the three that run at once; the 4th runs after lane 1
            barrier.wait()
        done.extend(lane)
    try:
        pool.run_lanes(work, [[1], [2], [3], [4]])   # 4 lanes, 3 threads: the caller runs the 4th after its own
    finally:
        pool.close()
    assert sorted(done) == [1, 2, 3, 4]


def test_a_failing_lane_is_raised_on_the_caller_after_every_lane_finished():
    pool = EnginePool(2)
    finished = []

    def work(lane):
        if lane == ["bad"]:
            raise RuntimeError("lane failed")
        finished.append(lane)
    try:
        with pytest.raises(RuntimeError, match="lane failed"):
            pool.run_lanes(work, [["ok"], ["bad"]])
        pool.run_lanes(work, [["again"], ["and"]])      # the pool still works afterwards
    finally:
        pool.close()
    assert ["ok"] in finished and ["again"] in finished and ["and"] in finished


def test_resolve_workers():
    import os
    assert resolve_workers(3) == 3
    assert resolve_workers(0) == len(os.sched_getaffinity(0))            # 0: one per CPU this process may use


def _session_messages(rng, n_streams=5, frames=60):
    """Opens, interleaved frames of several streams (some batched, a duplicate, a gap, a NaN row, a refused
    batch), heartbeats and closes: everything a drain's batch can hold."""
    msgs = []
    for k in range(n_streams):
        msgs.append([b"A" if k % 2 else b"B", encode(Open(f"s{k}", 3, 0.01, lag=5, max_hypotheses=16,
                                                          order=k % 3))])
    counters = [0] * n_streams
    for step in range(frames):
        for k in rng.permutation(n_streams):
            peer = b"A" if k % 2 else b"B"
            n = int(rng.integers(1, 4))
            X = rng.normal(size=(n, 3)) + (step // 20)
            if step == 17 and k == 1:
                X[0, 1] = np.nan
            ts = (counters[k] + np.arange(n)) * 0.01
            msgs.append([peer, encode_frames(f"s{k}", counters[k], ts, X)])
            if step == 23 and k == 2:
                msgs.append([peer, encode_frames(f"s{k}", counters[k], ts, X)])      # duplicate
            if step == 31 and k == 3:
                msgs.append([peer, encode_frames(f"s{k}", counters[k], ts, rng.normal(size=(n, 4)))])  # dims
            counters[k] += n
            if step == 40 and k == 4:
                counters[k] += 3                                                       # a gap
        if step == 30:
            msgs.append([b"A", encode(Heartbeat("s1"))])
    for k in range(n_streams):
        msgs.append([b"A" if k % 2 else b"B", encode(Close(f"s{k}"))])
    msgs.append([b"A", encode_frames("s0", 999, np.zeros(1), np.zeros((1, 3)))])        # after close
    return msgs


def _run(messages, workers: int, one_at_a_time: bool, prepare=None):
    # the streams' incarnations 1, 2, ... in the order they open, so that two runs publish the same bytes
    with mock.patch("actseg.service.stream.session.new_incarnation", itertools.count(1).__next__):
        return _run_daemon(messages, workers, one_at_a_time, prepare)


def _run_daemon(messages, workers: int, one_at_a_time: bool, prepare=None):
    d = make_daemon(workers)
    if prepare is not None:
        prepare(d)
    raw = d.ingest_raw
    replies, published = [], []
    chunks = [[m] for m in messages] if one_at_a_time else [messages]
    for chunk in chunks:
        raw.inbox.extend([list(m) for m in chunk])
        while raw.inbox or d.backlog:   # (backlog: received, not yet handled)
            assert d.drain(raw) > 0
        d.flush_outbox()
    for frames in raw.sent:
        msg = decode(frames[1], REPLY)
        if msg.TYPE != "ack":             # acks are per drain by design (ack_interval): not comparable
            replies.append((frames[0], frames[1]))
    published = list(d.pub_raw.sent)
    d.pool.close()
    return replies, published


def test_batched_drains_on_two_engine_threads_equal_one_message_at_a_time_inline():
    messages = _session_messages(np.random.default_rng(7))
    serial = _run(messages, workers=1, one_at_a_time=True)
    threaded = _run(messages, workers=2, one_at_a_time=False)
    assert len(serial[1]) > 300 and any(b"boundary" in p for _t, p in serial[1])
    assert any(b"error" in r for _p, r in serial[0])          # the refusals are part of what is compared
    assert threaded[0] == serial[0]
    assert threaded[1] == serial[1]


def test_batch_sizes_are_counted():
    from tests.service.daemon.test_daemon_metrics import samples
    messages = _session_messages(np.random.default_rng(3), n_streams=2, frames=40)
    d = make_daemon(2)
    d.ingest_raw.inbox.extend([list(m) for m in messages])
    while d.ingest_raw.inbox or d.backlog:
        d.drain(d.ingest_raw)
    d.pool.close()
    got = samples(d.metrics)
    count = got[("actseg_ingest_batch_messages_count", ())]
    total = got[("actseg_ingest_batch_messages_sum", ())]
    assert total == len(messages) and count == -(-len(messages) // 64)   # all queued: full batches of 64
    last = len(messages) % 64                                              # ... and the rest
    assert 0 < last <= 32
    assert got[("actseg_ingest_batch_messages_bucket", (("le", "32.0"),))] == 1
    assert got[("actseg_ingest_batch_messages_bucket", (("le", "64.0"),))] == count


def _fail_engine_of(stream: str, on_call: int):
    """A `prepare` for _run: the engine of `stream` raises on its `on_call`-th block (once the stream is open)."""
    def prepare(d):
        original = d._on_open

        def on_open(raw, envelope, msg, *peer):
            original(raw, envelope, msg, *peer)
            session = d.sessions.get(msg.stream)
            if msg.stream == stream and session is not None:
                calls = [0]
                run_finite = session.seg.run_finite
                session.seg.use_compiled = False     # so that its lane runs it with run_finite (the same numbers)

                def failing(X):
                    calls[0] += 1
                    if calls[0] == on_call:
                        raise FloatingPointError("injected engine failure")
                    return run_finite(X)
                session.seg.run_finite = failing
        d._on_open = on_open
    return prepare


def test_a_stream_whose_engine_fails_ends_the_same_way_whatever_the_batch_size(monkeypatch):
    """The failure is in one batch; the stream's later frames, in the same batch or the next ones, are refused
    (as for a stream that is not open) exactly as one message at a time would refuse them."""
    import actseg.service.daemon.pipeline as server
    messages = [m for m in _session_messages(np.random.default_rng(11), n_streams=3, frames=30)
                if b"heartbeat" not in m[1]]
    serial = _run(messages, workers=1, one_at_a_time=True, prepare=_fail_engine_of("s1", 9))
    for batch in (2, 3, 7, 64):
        monkeypatch.setattr(server, "BATCH_MAX", batch)
        batched = _run(messages, workers=2, one_at_a_time=False, prepare=_fail_engine_of("s1", 9))
        assert batched[0] == serial[0], batch
        assert batched[1] == serial[1], batch
    refusals = [decode(r, REPLY) for _p, r in serial[0] if b"error" in r]
    assert [m.code for m in refusals if "engine failed" in m.message] == [500]      # ErrorCode.INTERNAL, once
    assert sum("is not open" in m.message and m.stream == "s1" for m in refusals) >= 5
