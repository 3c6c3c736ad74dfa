"""Checkpoints: the atomic store, restore after SIGTERM, and kill -9 in the middle of a stream, after which the
restarted daemon and the re-sending rig produce exactly the numbers of an uninterrupted run."""
import time

import numpy as np
import pytest

from actseg.client.control import ControlClient
from actseg.client.daemon_process import DaemonProcess, free_port
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import Subscriber
from actseg.protocol import Boundary, ErrorCode, Frames, Open, StreamClosed, Update
from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.daemon.checkpoints import CheckpointStore
from actseg.service.daemon.config import PAPER_DEFAULTS, Limits, ModelDefaults
from actseg.service.stream.session import SessionError, StreamSession
from actseg.service.stream.settings import resolve_settings
from tests.helpers import motion

DIMS, LAG, DT, R = 3, 6, 1 / 120, 32


def session():
    msg = Open("s", DIMS, DT, lag=LAG, max_hypotheses=R)
    return StreamSession("s", resolve_settings(msg.settings(), PAPER_DEFAULTS, Limits()), Limits())


def test_store_roundtrip_is_atomic_and_survives_corruption(tmp_path):
    store = CheckpointStore(tmp_path)
    s = session()
    X = motion(50, pieces=4)
    s.process(Frames("s", 0, np.arange(50) * DT, X))
    store.write("s", s.get_state())
    store.write("s", s.get_state())                       # replaced as a whole
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoints.journal", "daemon.lock", "s.ckpt.npz"]
    (tmp_path / "bad.ckpt.npz").write_bytes(b"not a zip file")
    ((stream, state),) = store.load_all()
    assert stream == "s" and any(p.name.startswith("bad.ckpt.npz.corrupt-") for p in tmp_path.iterdir())
    restored = StreamSession.from_state(state, Limits())
    more = motion(80, seed=1, pieces=4)[50:]
    a = s.process(Frames("s", 50, np.arange(50, 80) * DT, more)).published[0].p
    b = restored.process(Frames("s", 50, np.arange(50, 80) * DT, more)).published[0].p
    assert np.array_equal(a, b)
    store.remove("s")
    store.flush()
    assert not (tmp_path / "s.ckpt.npz").exists()
    store.close()


def test_restored_session_asks_for_a_resend_instead_of_filling_a_gap():
    s = session()
    X = motion(40, pieces=4)
    s.process(Frames("s", 0, np.arange(20) * DT, X[:20]))
    r = StreamSession.from_state(s.get_state(), Limits())
    r.awaiting_resume = True
    with pytest.raises(SessionError) as info:
        r.process(Frames("s", 25, np.arange(25, 30) * DT, X[25:30]))
    assert info.value.code == ErrorCode.RESUME_REQUIRED and info.value.counter == 20
    out = r.process(Frames("s", 18, np.arange(18, 30) * DT, X[18:30]))   # a re-send overlapping the checkpoint
    assert out.duplicates == 2 and out.accepted == 10 and not r.awaiting_resume


def updates_by_frame(msgs):
    got = {}
    for m in msgs:
        if isinstance(m, Update):
            for i, v in enumerate(m.p.tolist()):
                assert got.setdefault(m.frame + i, v) == v      # a re-published frame carries the same number
    return got


def test_kill_9_mid_stream_then_restart_gives_the_uninterrupted_numbers(tmp_path):
    ports = [free_port() for _ in range(3)]
    endpoints = [f"tcp://127.0.0.1:{p}" for p in ports]
    args = ["--ingest", endpoints[0], "--publish", endpoints[1], "--control", endpoints[2],
            "--state-dir", str(tmp_path / "state")]
    cfg = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 30, "analysis_fps": 0.0}, "checkpoint": {"every_frames": 40, "every_seconds": 0.0}, "heartbeat": {"interval": 0.1}}
    T = 300
    X = motion(T, seed=4, pieces=4)
    first = DaemonProcess(cfg, args=args, metrics=False).start()
    second = None
    msgs = []
    try:
        sub = Subscriber(endpoints[1], ["crash"], report_gaps=True)
        assert sub.wait_ready(10)
        rig = RigPublisher(endpoints[0], timeout=20)
        opened = rig.open("crash", DIMS, DT, lag=LAG, max_hypotheses=R)
        assert opened.durable
        for i in range(0, 150, 5):
            rig.send_batch("crash", X[i:i + 5], np.arange(i, i + 5) * DT)
        rig.flush("crash")
        time.sleep(0.3)
        while (m := sub.recv(timeout=0.2)) is not None:
            msgs.append(m)
        first.kill()                                              # SIGKILL: no final checkpoint
        assert rig.unacked_frames("crash") > 0                    # frames after the last checkpoint are still held
        second = DaemonProcess(cfg, args=args, metrics=False).start()
        assert second.ready["restored_streams"] == ["crash"]
        deadline = time.monotonic() + 10
        sub.ready = False
        while not sub.ready and time.monotonic() < deadline:     # the subscriber reconnected to the new daemon
            m = sub.recv(timeout=0.1)
            if m is not None:
                msgs.append(m)
        assert sub.ready
        for i in range(150, T, 5):
            rig.send_batch("crash", X[i:i + 5], np.arange(i, i + 5) * DT)
        closed = rig.close_stream("crash")
        rig.close()
        while True:
            m = sub.recv(timeout=10)
            assert m is not None, "no stream_closed"
            msgs.append(m)
            if isinstance(m, StreamClosed):
                break
        sub.close()
    finally:
        first.kill()
        if second is not None:
            second.stop()
    assert closed.frames == T
    assert not [m for m in msgs if getattr(m, "TYPE", "") == "gap"]
    Q = OnlineSegmenter(GaussWishartPoly(dims=DIMS, order=3, dt=DT), lag=LAG, max_hypotheses=R).run(X)
    got = updates_by_frame(msgs)
    assert sorted(got) == list(range(T))
    assert [got[t] for t in range(T)] == Q[:, LAG].tolist()
    frames = sorted({m.frame for m in msgs if isinstance(m, Boundary)})
    expected = [b for b in range(1, T - LAG) if Q[b + LAG, LAG] >= 0.5]
    assert frames[:len(expected)] == expected and expected
    assert not (tmp_path / "state" / "crash.ckpt.npz").exists()  # closed: its checkpoint is gone


def test_sigterm_checkpoints_and_the_stream_resumes_after_restart(tmp_path):
    args = ["--state-dir", str(tmp_path / "state")]
    X = motion(60, seed=2, pieces=4)
    with DaemonProcess({}, args=args, metrics=False) as d:
        with RigPublisher(d.ingest) as rig:
            rig.open("calm", DIMS, DT, lag=LAG, max_hypotheses=R)
            rig.send_batch("calm", X[:30], np.arange(30) * DT)
            rig.flush("calm")
        assert d.stop() == 0
    assert (tmp_path / "state" / "calm.ckpt.npz").exists()
    with DaemonProcess({}, args=args, metrics=False) as d:
        with ControlClient(d.control) as ctl:
            snap = ctl.snapshot("calm")
            # analysed at 30 Hz: the last analysis frame starts at input frame 24; frames 28-29, the block in
            # progress, came back with the checkpoint
            assert snap.next_counter == 30 and (snap.frame, snap.step) == (24, 4) and ctl.status().durable
        with RigPublisher(d.ingest) as rig:
            again = rig.open("calm", DIMS, DT, lag=LAG, max_hypotheses=R)
            assert again.resumed and again.next_counter == 30
            rig.send_batch("calm", X[30:], np.arange(30, 60) * DT)
            assert rig.close_stream("calm").frames == 60
