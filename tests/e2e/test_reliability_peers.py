"""Slow and late peers against a real daemon: a subscriber that stops reading, one that joins late, and a rig
that sends faster than the engine can absorb.

* A stuck subscriber (tiny RCVHWM and kernel buffer, never reads) stalls neither ingest nor a subscriber that
  keeps up: the PUB high-water mark drops messages for the stuck one alone. When it reads again it sees the loss
  as a jump in `seq`, and the snapshot brings it back to exactly the state the reading subscriber has.
* A rig faster than the engine is held back, never silently dropped: RigPublisher keeps at most `max_unacked`
  frames in flight (it waits for acks: backpressure), so the lag from a frame leaving the rig to its update
  reaching a subscriber stays bounded; the test measures it. A raw peer that ignores acks meets ZeroMQ's own
  backpressure (ingest RCVHWM, then TCP): its sends fail with EAGAIN at the sender, and every message it did
  send is processed.
"""
import time

import numpy as np
import zmq

from actseg.client.rig import RigPublisher
from actseg.client.subscriber import SequenceGap, Subscriber
from actseg.client.boundary_events import standing
from actseg.protocol import Boundary, Close, Frames, Open, StreamClosed, StreamSettings, Update, encode
from actseg.protocol.codec import encode_frames
from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.daemon.config import PAPER_DEFAULTS, Limits
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import resolve_settings
from tests.helpers import motion


def _frame(event):
    return event["frame"] if isinstance(event, dict) else event.frame

DT = 1 / 120
# publish_hwm 1000: a subscriber that reads keeps up with the daemon's bursts (<= 512 messages per drain), one that
# does not read overflows it; ingest_hwm 50: a peer that ignores acks meets backpressure soon.
CONFIG = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 30, "analysis_fps": 0.0}, "limits": {"publish_hwm": 1000, "ingest_hwm": 50, "stream_idle_timeout": 0.0, "max_lag": 600},
          "heartbeat": {"interval": 0.1}}
DAEMON = {"config": CONFIG}     # the conftest's daemon fixture


def reference(X, lag, R):
    return OnlineSegmenter(GaussWishartPoly(dims=X.shape[1], order=3, dt=DT), hazard=1 / 120, lag=lag,
                           max_hypotheses=R).run(X)


def drain(sub, out):
    """Take what has arrived, without waiting."""
    while sub.sock.poll(0) or sub._pending:
        m = sub.recv(timeout=0.01)
        if m is None:
            return
        out.append(m)


def test_stuck_subscriber_loses_only_its_own_messages_sees_the_gap_and_catches_up(daemon):
    """3,000 updates of ~4 kB (all 501 lags): 12 MB, far beyond what the stuck subscriber's queues hold (the
    daemon's per-subscriber high-water mark of 1,000 messages plus the kernel's socket buffers)."""
    dims, lag, R, T1, T2 = 3, 500, 16, 3000, 100
    X = motion(T1 + T2, dims, seed=1, pieces=5)
    Q = reference(X, lag, R)
    ctx = zmq.Context()
    stuck = Subscriber(daemon.publish, ["busy"], control=daemon.control, context=ctx, rcvhwm=5, report_gaps=True)
    stuck.sock.setsockopt(zmq.RCVBUF, 4096)    # before the (re)connect below takes effect
    stuck.sock.disconnect(daemon.publish)
    stuck.sock.connect(daemon.publish)
    assert stuck.wait_ready(10)
    with Subscriber(daemon.publish, ["busy"], report_gaps=True) as keeper, RigPublisher(daemon.ingest) as rig:
        assert keeper.wait_ready(10)
        rig.open("busy", dims, DT, lag=lag, max_hypotheses=R, all_lags=True)
        got, started = [], time.monotonic()
        for i in range(T1):                  # one frame per message: 3,000 updates while `stuck` reads nothing
            rig.send("busy", X[i], ts=i * DT)
            if i % 20 == 0:                  # ~1,000 frames/s (8x real time): a reader that reads keeps up
                drain(keeper, got)
                time.sleep(max(0.0, started + i / 1000 - time.monotonic()))
        rig.flush("busy", timeout=30)
        ingest_seconds = time.monotonic() - started
        while sum(m.p.shape[0] for m in got if isinstance(m, Update)) < T1:
            m = keeper.recv(timeout=10)
            assert m is not None, "the reading subscriber stalled"
            got.append(m)
        # the reading subscriber saw everything, in order, with the engine's numbers
        assert not keeper.gaps and [m.seq for m in got] == list(range(len(got)))   # from stream_opened on
        assert np.array_equal(np.vstack([m.p for m in got if isinstance(m, Update)]), Q[:T1])
        assert ingest_seconds < 10

        # the stuck one now reads what survived in its queues (the oldest messages; the rest was dropped for it)
        seen = []
        while (m := stuck.recv(timeout=0.5)) is not None:
            seen.append(m)
        delivered = [m for m in seen if isinstance(m, Update)]
        assert 0 < len(delivered) < T1
        for m in delivered:                  # what did arrive is exact
            assert np.array_equal(m.p, Q[m.frame:m.frame + m.p.shape[0]])
        # the next message shows the loss as a jump in seq
        rig.send("busy", X[T1], ts=T1 * DT)
        while not (seen and isinstance(seen[-1], Update) and seen[-1].frame == T1):
            m = stuck.recv(timeout=10)
            assert m is not None
            seen.append(m)
        gaps = [m for m in seen if isinstance(m, SequenceGap)]
        assert gaps and gaps[-1].received == seen[-1].seq and sum(g.lost for g in gaps) >= T1 - len(delivered)

        # ... and the snapshot (Clone pattern) brings it back: from there on it misses nothing
        rig.flush("busy")
        snap = stuck.catch_up("busy")
        assert snap.frame == T1 and np.array_equal(snap.q, Q[T1])
        rig.send_batch("busy", X[T1 + 1:], ts=np.arange(T1 + 1, T1 + T2) * DT)
        rig.close_stream("busy", timeout=30)
        after = []
        while not (after and isinstance(after[-1], StreamClosed)):
            m = stuck.recv(timeout=10)
            assert m is not None
            after.append(m)
    assert not [m for m in after if isinstance(m, SequenceGap)]
    assert after[0].seq == snap.seq + 1
    assert np.array_equal(np.vstack([m.p for m in after if isinstance(m, Update)]), Q[T1 + 1:])
    stuck.close()
    ctx.term()


def test_fast_rig_is_held_back_by_acks_and_the_lag_stays_bounded(daemon):
    """dims 30 with 1,024 hypotheses: the engine absorbs ~2,500 frames/s; the rig could send ten times that."""
    dims, lag, R, T, max_unacked = 30, 30, 1024, 2400, 120
    X = motion(T, dims, seed=2, pieces=5)
    dropped_before = sum(daemon.metric("actseg_frames_dropped_total", f'reason="{r}"')
                         for r in ("publish_hwm", "invalid", "duplicate", "late"))
    lags, unacked_max, blocked = [], 0, 0.0
    with Subscriber(daemon.publish, ["fast"], rcvhwm=0) as sub, \
            RigPublisher(daemon.ingest, max_unacked=max_unacked) as rig:
        assert sub.wait_ready(10)
        rig.open("fast", dims, DT, lag=lag, max_hypotheses=R)
        sent_at = np.zeros(T)
        t0 = time.monotonic()
        for i in range(T):
            before = time.perf_counter()
            sent_at[i] = time.time()
            rig.send("fast", X[i], ts=sent_at[i])     # the source timestamp comes back in the update
            blocked += time.perf_counter() - before
            unacked_max = max(unacked_max, rig.unacked_frames("fast"))
            new = []
            drain(sub, new)
            for m in new:
                if isinstance(m, Update):
                    lags.extend(time.time() - m.ts)
        closed = rig.close_stream("fast", timeout=60)
        elapsed = time.monotonic() - t0
        while len(lags) < T:
            m = sub.recv(timeout=10)
            assert m is not None
            if isinstance(m, Update):
                lags.extend(time.time() - m.ts)
    lags = np.array(lags)
    engine_rate = T / elapsed
    p50, p99, worst = np.percentile(lags, 50) * 1e3, np.percentile(lags, 99) * 1e3, lags.max() * 1e3
    print(f"\nfast rig: {T} frames in {elapsed:.2f} s ({engine_rate:.0f} frames/s through the engine), "
          f"rig blocked {blocked:.2f} s, unacked <= {unacked_max}, lag p50 {p50:.1f} ms p99 {p99:.1f} ms "
          f"max {worst:.1f} ms (bound: {max_unacked} frames = {1e3 * max_unacked / engine_rate:.0f} ms)")
    assert closed.frames == T                                         # nothing dropped
    assert unacked_max <= max_unacked + 1                            # the rig waited for acks instead
    assert blocked > 0.3 * elapsed                                   # ... most of the time: backpressure
    # a frame waits behind at most max_unacked others (plus one ack round trip, throttled to 50 ms)
    assert worst / 1e3 < (max_unacked + 1) / engine_rate + 0.25
    dropped_after = sum(daemon.metric("actseg_frames_dropped_total", f'reason="{r}"')
                        for r in ("publish_hwm", "invalid", "duplicate", "late"))
    assert dropped_after == dropped_before


def test_a_peer_that_ignores_acks_meets_backpressure_at_its_own_socket(daemon):
    """No application-level flow control at all: ZeroMQ's queues (ingest RCVHWM 50, the sender's SNDHWM 50,
    TCP buffers) fill and the sender's non-blocking send fails with EAGAIN; nothing it sent is dropped."""
    dims, R = 30, 1024
    X = motion(4000, dims, seed=3, pieces=5)
    frames_before = daemon.metric("actseg_frames_in_total")
    ctx = zmq.Context()
    s = ctx.socket(zmq.DEALER)
    s.setsockopt(zmq.LINGER, 0)
    s.setsockopt(zmq.SNDHWM, 50)
    s.setsockopt(zmq.SNDBUF, 8192)
    s.connect(daemon.ingest)
    s.send(encode(Open("flood", dims, DT, max_hypotheses=R)))
    assert s.poll(10_000)
    s.recv()
    pushed_back, waited, t0 = 0, 0.0, time.monotonic()
    for i in range(X.shape[0]):
        data = encode_frames("flood", i, np.array([i * DT]), X[i:i + 1])
        while True:
            try:
                s.send(data, zmq.NOBLOCK)
                break
            except zmq.Again:            # the queues are full: the sender is told, and waits
                pushed_back += 1
                before = time.monotonic()
                assert s.poll(10_000, zmq.POLLOUT), "the daemon stopped taking messages"
                waited += time.monotonic() - before
    deadline = time.monotonic() + 30
    while daemon.metric("actseg_frames_in_total") < frames_before + X.shape[0]:
        assert time.monotonic() < deadline, "frames that were sent were not all processed"
        time.sleep(0.05)
    elapsed = time.monotonic() - t0
    assert daemon.metric("actseg_frames_in_total") == frames_before + X.shape[0]
    assert pushed_back > 10 and waited > 0.3 * elapsed
    s.send(encode(Close("flood")))
    s.close()
    ctx.term()
    print(f"\nraw flood: {X.shape[0]} frames in {elapsed:.2f} s, the sender got EAGAIN {pushed_back} times and "
          f"waited {waited:.2f} s; every frame processed")


def test_boundary_events_reach_a_late_subscriber_through_the_snapshot(daemon):
    dims, lag, R = 3, 6, 32
    X = motion(300, dims, seed=4, pieces=5)
    with RigPublisher(daemon.ingest) as rig:
        rig.open("late2", dims, DT, lag=lag, max_hypotheses=R)
        rig.send_batch("late2", X[:200], np.arange(200) * DT)
        rig.flush("late2")
        with Subscriber(daemon.publish, ["late2"], control=daemon.control) as sub:
            assert sub.wait_ready(10)
            snap = sub.catch_up("late2")
            rig.send_batch("late2", X[200:], np.arange(200, 300) * DT)
            rig.close_stream("late2")
            rest = []
            while not (rest and isinstance(rest[-1], StreamClosed)):
                m = sub.recv(timeout=10)
                assert m is not None
                rest.append(m)
    # what the daemon's pipeline publishes for this stream, run in-process: the boundaries that stand
    session = StreamSession("late2", resolve_settings(StreamSettings(dims, DT, lag=lag, max_hypotheses=R),
                                                      PAPER_DEFAULTS, Limits()), Limits())
    published = session.process(Frames("late2", 0, np.arange(200) * DT, X[:200])).published
    published += session.process(Frames("late2", 200, np.arange(200, 300) * DT, X[200:])).published
    published += session.close()
    expected = [e.frame for e in standing([m for m in published if isinstance(m, Boundary)])]
    live = [m for m in rest if isinstance(m, Boundary)]
    assert snap.events and all(e["frame"] <= 199 for e in snap.events)
    # the snapshot's events plus what came live afterwards give exactly the boundaries an early subscriber has
    assert [_frame(e) for e in standing(list(snap.events) + live)] == expected and expected
