"""Rig clients: the sans-IO core (counters, unacknowledged frames, replies) and both I/O wrappers."""
import asyncio

import numpy as np
import pytest

from actseg.client.errors import DaemonError, DaemonTimeout
from actseg.client.rig import AsyncRigPublisher, RigPublisher
from actseg.client.rig_core import RigCore
from actseg.client.subscriber import AsyncSubscriber
from actseg.protocol import INGEST, Ack, ErrorCode, ErrorMessage, Frames, Update, decode, encode

DIMS, DT = 3, 1 / 120


def test_core_counters_and_unacked_release():
    core = RigCore()
    core.register_open("s", DIMS, 100)
    data, first, _ts, _x = core.frames_message("s", np.zeros((4, DIMS)), np.arange(4.0))
    msg = decode(data, INGEST)
    assert isinstance(msg, Frames) and msg.counter == first == 100 and msg.x.shape == (4, DIMS)
    core.frames_message("s", np.zeros(DIMS), [4.0])                       # one frame: counter 104
    assert core.streams["s"].next_counter == 105 and core.streams["s"].unacked_frames == 5
    core.on_reply(encode(Ack("s", 101, False)))                           # covers 100..101: half the batch
    assert core.streams["s"].unacked_frames == 3 and [b[0] for b in core.streams["s"].unacked] == [102, 104]
    resent = [decode(d, INGEST) for d in core.resend_batches("s")]
    assert [(m.counter, m.x.shape[0]) for m in resent] == [(102, 2), (104, 1)]
    core.on_reply(encode(Ack("s", 104, False)))
    assert core.all_acked("s") and core.streams["s"].unacked_frames == 0


def test_core_errors_and_warnings():
    core = RigCore()
    core.register_open("s", DIMS, 0)
    core.frames_message("s", np.zeros((2, DIMS)), [0.0, 1.0])
    core.frames_message("s", np.zeros((2, DIMS)), [2.0, 3.0])
    core.on_reply(encode(ErrorMessage(int(ErrorCode.DUPLICATE_FRAMES), "dup", "frames", "s", 0)))
    core.raise_pending()                                              # a warning is not raised
    assert core.warnings[0].code == ErrorCode.DUPLICATE_FRAMES
    core.on_reply(encode(ErrorMessage(int(ErrorCode.TIMESTAMPS_BACKWARDS), "back", "frames", "s", 2)))
    with pytest.raises(DaemonError) as info:
        core.raise_pending()
    assert info.value.counter == 2 and info.value.ref_type == "frames"
    assert [b[0] for b in core.streams["s"].unacked] == [0]           # the refused batch is not kept
    core.on_reply(b"not msgpack")
    with pytest.raises(DaemonError):
        core.raise_pending()


def test_core_refuses_bad_shapes_before_sending():
    core = RigCore()
    core.register_open("s", DIMS, 0)
    with pytest.raises(ValueError):
        core.frames_message("s", np.zeros((2, DIMS + 1)))
    with pytest.raises(ValueError):
        core.frames_message("t", np.zeros((2, DIMS)))
    assert core.streams["s"].next_counter == 0


def test_open_times_out_without_a_daemon():
    with RigPublisher("tcp://127.0.0.1:9", timeout=0.3, linger_ms=0) as rig:
        with pytest.raises(DaemonTimeout):
            rig.open("s", DIMS, DT)
        assert "s" not in rig.core.streams


DAEMON = {"metrics": False}     # the conftest's daemon fixture


def test_resend_of_unacked_frames_is_deduplicated(daemon):
    X = np.cumsum(np.random.default_rng(0).normal(scale=0.02, size=(40, DIMS)), axis=0)
    with RigPublisher(daemon.ingest, max_unacked=1000) as rig:
        rig.open("again", DIMS, DT, max_hypotheses=8)
        rig.send_batch("again", X[:20], np.arange(20) * DT)
        rig.core.streams["again"].unacked.clear()                 # pretend: nothing acknowledged yet ...
        rig.core.frames_message("again", X[20:30], np.arange(20, 30) * DT)   # ... and 20..29 never arrived
        rig.core.streams["again"].unacked.appendleft((0, np.arange(20) * DT, X[:20]))
        rig.core.streams["again"].unacked_frames = 30
        assert rig.resend_unacked("again") == 2                   # 0..19 again (duplicates) and 20..29 (new)
        rig.flush("again")
        closed = rig.close_stream("again")
    assert closed.frames == 30 and closed.next_counter == 30
    assert any(w.code == ErrorCode.DUPLICATE_FRAMES for w in rig.warnings)


def test_backpressure_blocks_until_acknowledged(daemon):
    with RigPublisher(daemon.ingest, max_unacked=8) as rig:
        rig.open("bp", DIMS, DT, max_hypotheses=8)
        for i in range(50):
            rig.send("bp", np.full(DIMS, i * 0.01), ts=i * DT)
            assert rig.unacked_frames("bp") <= 9
        assert rig.close_stream("bp").frames == 50


def test_async_rig_and_subscriber(daemon):
    X = np.cumsum(np.random.default_rng(1).normal(scale=0.02, size=(30, DIMS)), axis=0)

    nonlocal_profile = []

    async def scenario():
        sub = AsyncSubscriber(daemon.publish, ["async"])
        assert await sub.wait_ready(10)
        async with AsyncRigPublisher(daemon.ingest) as rig:
            opened = await rig.open("async", DIMS, DT, lag=4, max_hypotheses=8, order=3, decimation=1)
            assert not opened.resumed
            for i in range(10):
                await rig.send("async", X[i], ts=i * DT)
            await rig.send_batch("async", X[10:], np.arange(10, 30) * DT)
            with pytest.raises(DaemonError):
                await rig.open("async", DIMS, DT, lag=5, max_hypotheses=8, order=3, decimation=1)   # different
            closed = await rig.close_stream("async")
            nonlocal_profile.append(rig.last_profile("async").status)
        got = []
        async for msg in sub:
            got.append(msg)
            if msg.TYPE == "stream_closed":
                break
        sub.close()
        return closed, got

    closed, got = asyncio.run(scenario())
    rig_profile_status = nonlocal_profile[0]              # the rig learned the profile in use from its replies
    assert closed.frames == 30
    p = np.concatenate([m.p for m in got if isinstance(m, Update)])
    from actseg.service import GaussWishartPoly, OnlineSegmenter
    ref = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=4, max_hypotheses=8).run(X)[:, 4]
    assert np.array_equal(p, ref)
    assert [m.seq for m in got] == list(range(len(got)))
    assert got[1].TYPE == "stream_profile" and got[1].status == "fixed" and rig_profile_status == "fixed"
