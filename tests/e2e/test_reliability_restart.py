"""Crashes and restarts, end to end with real processes: `actseg replay` streaming to `actseg serve`, the daemon
killed with SIGKILL in the middle and started again on the same endpoints and state directory. The final
outputs (q_t(D) for every frame as a subscriber collected them, deduplicated by frame; the boundary events;
the frame count) equal those of an uninterrupted run (`actseg replay --local`, the same pipeline in-process)
exactly. And SIGTERM: intake stops, queued input is drained, a final checkpoint is written, exit 0 within
[shutdown] drain_timeout; the restarted daemon continues exactly where the last acknowledged frame left off.
"""
import json
import subprocess
import time

import numpy as np

from actseg.client.control import ControlClient
from actseg.client.daemon_process import DaemonProcess, free_port
from actseg.client.rig import RigPublisher
from actseg.client.subscriber import SequenceGap, Subscriber
from actseg.protocol import Boundary, StreamClosed, StreamProfile
from actseg.service import GaussWishartPoly, OnlineSegmenter
from tests.helpers import CLI, motion, quick_reconnect_context, updates_by_frame

DIMS, LAG, DT, R = 3, 6, 1 / 120, 32


def endpoints_args(state_dir):
    eps = {name: f"tcp://127.0.0.1:{free_port()}" for name in ("ingest", "publish", "control")}
    args = [a for name, ep in eps.items() for a in (f"--{name}", ep)] + ["--state-dir", str(state_dir)]
    return eps, args


def local_run(path, stream):
    out = subprocess.run(CLI + ["replay", str(path), "--local", "--jsonl", "-", "--stream", stream, "--lag",
                                str(LAG), "--max-hypotheses", str(R), "--batch", "4"],
                         capture_output=True, text=True, timeout=120, check=True)
    rows = [json.loads(line) for line in out.stdout.splitlines()]
    return ({r["frame"]: r["p"] for r in rows if r["type"] == "update"},
            sorted({(r["frame"], r["p"]) for r in rows if r["type"] == "boundary"}),   # revisions: same key
            [(r["revision"], r["frame"], r["status"], r["order"], r["noise_sd"]) for r in rows
             if r["type"] == "stream_profile"])


def test_kill_9_during_a_replay_then_restart_gives_the_uninterrupted_outputs(tmp_path):
    T = 2400
    X = motion(T, seed=7, pieces=6)
    rec = tmp_path / "session.npz"
    np.savez(rec, X=X, dt=DT)
    eps, args = endpoints_args(tmp_path / "state")
    # the daemon's defaults: analysed at 30 Hz on the movement preset; the stream calibrates itself at 10 s of
    # analysis time (input frame 1200) and switches at 13 s (input frame 1560); the kill comes in between
    # (max_hold_s: the stream waits for its fit however loaded the machine, so the switch is the scheduled one)
    cfg = {"checkpoint": {"every_frames": 100, "every_seconds": 0.25}, "heartbeat": {"interval": 0.1},
           "calibration": {"max_hold_s": 600.0}}
    first = DaemonProcess(cfg, args=args).start()
    second = replay = None
    ctx = quick_reconnect_context()
    msgs = []
    try:
        sub = Subscriber(eps["publish"], ["crash"], context=ctx, report_gaps=True)
        assert sub.wait_ready(10)
        replay = subprocess.Popen(CLI + ["replay", str(rec), "--to", eps["ingest"], "--stream", "crash",
                                         "--speed", "4", "--batch", "4", "--lag", str(LAG), "--max-hypotheses",
                                         str(R), "--timeout", "60"], stderr=subprocess.PIPE, text=True)
        while max(updates_by_frame(msgs), default=-1) < 1300:          # the calibration is due or under way ...
            m = sub.recv(timeout=10)
            assert m is not None, "no updates from the first daemon"
            msgs.append(m)
        checkpoints = first.metric("actseg_checkpoints_total")
        first.kill()                                                   # ... SIGKILL: no final checkpoint
        assert checkpoints >= 1
        killed_at = max(updates_by_frame(msgs))
        second = DaemonProcess(cfg, args=args).start()
        assert second.ready["restored_streams"] == ["crash"]
        while not (msgs and isinstance(msgs[-1], StreamClosed)):
            m = sub.recv(timeout=30)
            assert m is not None, "the replay did not finish through the restarted daemon"
            msgs.append(m)
        assert replay.wait(60) == 0, replay.stderr.read()
        restored_at = next(r["next_counter"] for r in second.logs()
                           if r.get("msg") == "stream restored from its checkpoint")
        taken = second.metric("actseg_frames_in_total")
        sub.close()
    finally:
        if replay is not None and replay.poll() is None:
            replay.kill()
        first.kill()
        if second is not None:
            second.stop()
        ctx.term()
    assert killed_at < T - 100, "the kill came too late to test anything"
    assert not [m for m in msgs if isinstance(m, SequenceGap)]
    got = updates_by_frame(msgs)
    want, want_events, want_profiles = local_run(rec, "crash")
    assert sorted(got) == list(range(0, T, 4)) == sorted(want)
    assert [got[t] for t in range(0, T, 4)] == [want[t] for t in range(0, T, 4)]   # bit for bit
    assert killed_at < 1560                                           # before the switch ...
    profiles = [(m.revision, m.frame, m.status, m.order, np.asarray(m.noise_sd).tolist()) for m in msgs
                if isinstance(m, StreamProfile)]
    assert profiles[-1][:3] == (1, 1560, "calibrated") and profiles[-1] == want_profiles[-1]   # ... the same one
    events = sorted({(m.frame, m.p) for m in msgs if isinstance(m, Boundary)})
    assert events == want_events and events
    assert msgs[-1].frames == T
    assert restored_at <= killed_at + 1 + 64     # the checkpoint is older than the kill (kill -9 writes none) ...
    assert taken == T - restored_at                # ... and the rig re-sent exactly what it lacked, then the rest


def test_sigterm_drains_writes_a_final_checkpoint_and_exits_0_within_the_deadline(tmp_path):
    dims, R_big, T, drain = 30, 1024, 3000, 3.0
    X = motion(T, dims=dims, seed=8, pieces=6)
    eps, args = endpoints_args(tmp_path / "state")
    # checkpoints only at shutdown: everything the restarted daemon knows comes from the final checkpoint
    cfg = {"model": {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "lag": 30, "analysis_fps": 0.0}, "checkpoint": {"every_frames": 0, "every_seconds": 0.0}, "shutdown": {"drain_timeout": drain},
           "heartbeat": {"interval": 0.1}}
    ctx = quick_reconnect_context()
    first = DaemonProcess(cfg, args=args).start()
    second = sub = None
    msgs = []
    try:
        sub = Subscriber(eps["publish"], ["calm"], context=ctx, report_gaps=True)
        assert sub.wait_ready(10)
        rig = RigPublisher(eps["ingest"], timeout=30)
        rig.open("calm", dims, DT, lag=LAG, max_hypotheses=R_big)
        rig.send_batch("calm", X[:10], np.arange(10) * DT)
        rig.flush("calm", timeout=30)                   # the daemon has the stream's first frames for certain
        for i in range(10, 2000, 10):                   # ~0.8 s of engine work queued at once, no flush
            rig.send_batch("calm", X[i:i + 10], np.arange(i, i + 10) * DT)
        t0 = time.monotonic()
        code = first.stop(timeout=drain + 10)          # SIGTERM
        took = time.monotonic() - t0
        assert code == 0 and took < drain + 2.0, (code, took)
        stopped = first.logs()[-1]
        assert stopped["msg"] == "stopped"
        while (m := sub.recv(timeout=0.2)) is not None:
            msgs.append(m)
        assert not any(isinstance(m, StreamClosed) for m in msgs)     # the stream survives the restart
        second = DaemonProcess(cfg, args=args).start()
        assert second.ready["restored_streams"] == ["calm"]
        with ControlClient(eps["control"]) as ctl:
            snap = ctl.snapshot("calm")
        assert snap.next_counter == stopped["frames_in"] and snap.frame == stopped["frames_in"] - 1
        sub.ready, deadline = False, time.monotonic() + 10
        while not sub.ready:                           # subscribed to the new daemon (a heartbeat from it)
            assert time.monotonic() < deadline
            sub.recv(timeout=0.1)
        for i in range(2000, T, 10):                   # the rig carries on; what the daemon lacks it re-sends
            rig.send_batch("calm", X[i:i + 10], np.arange(i, i + 10) * DT)
        closed = rig.close_stream("calm", timeout=60)
        rig.close()
        while not (msgs and isinstance(msgs[-1], StreamClosed)):
            m = sub.recv(timeout=30)
            assert m is not None
            msgs.append(m)
        sub.close()
    finally:
        first.kill()
        if second is not None:
            second.stop()
        if sub is not None:
            sub.close()                                # (again: an open socket would make term() wait forever)
        ctx.term()
    assert closed.frames == T
    Q = OnlineSegmenter(GaussWishartPoly(dims=dims, order=3, dt=DT), lag=LAG, max_hypotheses=R_big).run(X)
    got = updates_by_frame(msgs)
    assert sorted(got) == list(range(T)) and [got[t] for t in range(T)] == Q[:, LAG].tolist()
