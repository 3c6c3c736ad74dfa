"""End to end with real processes on loopback: `actseg serve`, `actseg watch`, `actseg replay`.

A replay through the daemon, as `actseg watch --jsonl` records it, equals `actseg replay --local` line for line
(every probability bit for bit); the daemon's --record-dir archive of a live session with lost frames replays
locally to exactly what was published live.
"""
import subprocess
import time

import numpy as np
import pytest

from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher
from tests.helpers import DATA
from tests.helpers import CLI, finish, read_jsonl, start_watch, without_incarnation

AMC = DATA / "cmu" / "86_01_excerpt.amc"
MODEL = ["--lag", "20", "--max-hypotheses", "64"]


@pytest.fixture(scope="module")
def record_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("recordings")


@pytest.fixture(scope="module")
def daemon_options(record_dir):
    """The conftest's daemon, archiving every stream in record_dir.

    max_hold_s: a stream waits for its fit however long it takes, as a local replay does (the deterministic
    switch these tests compare against; the default's bounded hold is tested below)."""
    return {"config": {"heartbeat": {"interval": 0.1}, "calibration": {"max_hold_s": 600.0}},
            "args": ["--record-dir", str(record_dir)], "metrics": False}


def run(args, timeout=120):
    res = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, res.stderr
    return res


def test_replay_through_daemon_equals_local(daemon, record_dir, tmp_path):
    watched, local = tmp_path / "watch.jsonl", tmp_path / "local.jsonl"
    watch = start_watch(daemon, "amc", watched)
    run(["replay", str(AMC), "--channels", "arms", "--to", daemon.ingest, "--stream", "amc", "--speed", "max",
         "--batch", "5", *MODEL])
    finish(watch)
    run(["replay", str(AMC), "--channels", "arms", "--local", "--jsonl", str(local), "--stream", "amc",
         "--batch", "5", *MODEL])
    assert without_incarnation(read_jsonl(watched)) == without_incarnation(read_jsonl(local))
    lines = read_jsonl(local)
    updates = [x for x in lines if x["type"] == "update"]
    # 120 Hz input, analysed at 30 Hz: one update row per block of 4 frames, named by its first input frame
    assert [x["frame"] for x in updates] == list(range(0, 360, 4)) and {x["lag"] for x in updates} == {20}
    assert all(set(x) == {"type", "stream", "incarnation", "seq", "frame", "lag", "p", "ts"} for x in updates)
    assert all(set(x) == {"type", "stream", "incarnation", "frame", "time", "p", "seq", "id", "revision", "final",
                          "confirmed"}
               for x in lines if x["type"] == "boundary")

    # The same engine, called directly on the block means with the movement preset (3 s: too short for the
    # stream to calibrate itself): the service adds nothing to the numbers.
    from actseg.client.readers import load_recording
    from actseg.service.calibration.granularity import preset
    from actseg.service.online.decimation import block_means
    rec = load_recording(AMC, channels="arms")
    Q = preset("movements").segmenter(8, rec.dt * 4, lag=20, max_hypotheses=64).run(block_means(rec.X, 4))
    assert [x["p"] for x in updates] == Q[:, 20].tolist()

    # The daemon archived the session; replaying the archive locally gives the same lines again.
    (archive,) = [p for p in record_dir.glob("amc-*.npz")]
    again = tmp_path / "again.jsonl"
    run(["replay", str(archive), "--local", "--jsonl", str(again), "--stream", "amc", "--batch", "5"])
    assert without_incarnation(read_jsonl(again)) == without_incarnation(lines)


def test_live_session_with_lost_frames_replays_exactly(daemon, record_dir, tmp_path):
    rng = np.random.default_rng(5)
    X = np.cumsum(rng.normal(scale=0.03, size=(200, 4)), axis=0)
    X[100:] += 1.0
    X[60, 2] = np.nan                                    # an occluded marker: a partially observed frame
    sent = [i for i in range(200) if not 30 <= i < 37 and i != 150]   # frames the rig lost on the way
    watched = tmp_path / "live.jsonl"
    watch = start_watch(daemon, "live", watched)
    with RigPublisher(daemon.ingest) as rig:
        rig.open("live", 4, 1 / 120, lag=12, max_hypotheses=32)
        for i in sent:
            rig.core.streams["live"].next_counter = i    # the rig's own counter for the frame it did capture
            rig.send("live", X[i], ts=1000.0 + i / 120)
        rig.close_stream("live")
    finish(watch)
    (archive,) = [p for p in record_dir.glob("live-*.npz")]
    with np.load(archive) as z:
        assert z["counters"].tolist() == sent and z["X"].shape == (len(sent), 4)
        assert np.array_equal(z["X"], X[sent], equal_nan=True) and z["timestamps"][0] == 1000.0
    replayed = tmp_path / "replayed.jsonl"
    run(["replay", str(archive), "--local", "--jsonl", str(replayed), "--stream", "live"])
    assert without_incarnation(read_jsonl(replayed)) == without_incarnation(read_jsonl(watched))
    # 200 frames at 120 Hz analysed at 30 Hz: 50 update rows, the lost frames thinning their blocks
    assert len([1 for x in read_jsonl(watched) if x["type"] == "update"]) == 50


def test_real_time_pacing(daemon, tmp_path):
    path = tmp_path / "short.npz"
    np.savez(path, X=np.zeros((30, 2)), dt=1 / 60)           # 0.5 s of frames
    t0 = time.monotonic()
    run(["replay", str(path), "--to", daemon.ingest, "--stream", "paced", "--speed", "1.0", "--max-hypotheses", "4"])
    elapsed = time.monotonic() - t0
    assert elapsed >= 29 / 60


def test_a_self_calibrating_stream_through_the_daemon_equals_local_and_its_close_waits_off_the_loop(daemon,
                                                                                                   tmp_path):
    """15 s at 120 Hz sent as fast as the daemon takes it, then closed at once: the stream's fit (due at 10 s of
    analysis time) is still under way when the close arrives, so the daemon holds the frames past the switch
    frame, closes once the fit and the replay are in, and publishes exactly what the in-process pipeline does.
    Meanwhile its event loop keeps answering."""
    from actseg.client.control import ControlClient
    rng = np.random.default_rng(9)
    T = 1800
    X = np.cumsum(np.cumsum(rng.normal(scale=2e-4, size=(T, 3)), axis=0), axis=0)
    for b in range(150, T, 170):
        X[b:] += rng.normal(scale=0.05, size=3)                  # a new stroke every 1.4 s
    path = tmp_path / "long.npz"
    np.savez(path, X=X, dt=1 / 120)
    watched, local = tmp_path / "watch.jsonl", tmp_path / "local.jsonl"
    watch = start_watch(daemon, "selfcal", watched)
    replay = subprocess.Popen([*CLI, "replay", str(path), "--to", daemon.ingest, "--stream", "selfcal", "--speed",
                               "max", "--batch", "8"], stderr=subprocess.PIPE, text=True)
    slowest = 0.0
    with ControlClient(daemon.control) as ctl:
        while replay.poll() is None:
            t0 = time.monotonic()
            ctl.status()
            slowest = max(slowest, time.monotonic() - t0)
            time.sleep(0.02)
    assert replay.returncode == 0, replay.stderr.read()
    finish(watch)
    run(["replay", str(path), "--local", "--jsonl", str(local), "--stream", "selfcal", "--batch", "8"])
    assert without_incarnation(read_jsonl(watched)) == without_incarnation(read_jsonl(local))
    profiles = [x for x in read_jsonl(local) if x["type"] == "stream_profile"]
    assert [(p["revision"], p["status"], p["frame"]) for p in profiles] == [(0, "preset", 0),
                                                                           (1, "calibrated", 390 * 4)]
    assert slowest < 0.5, f"a control round trip took {slowest:.2f} s while the stream calibrated"


def test_a_late_calibration_does_not_stall_the_stream(tmp_path):
    """With max_hold_s 0 a stream never waits for its fit at the switch frame: every frame is published once, in
    order, promptly, and the calibration takes effect at the first frame after it returned."""
    rng = np.random.default_rng(9)
    T = 2400
    X = np.cumsum(np.cumsum(rng.normal(scale=2e-4, size=(T, 3)), axis=0), axis=0)
    with DaemonProcess({"heartbeat": {"interval": 0.1}, "calibration": {"max_hold_s": 0.0}}, metrics=False) as d:
        out = tmp_path / "late.jsonl"
        watch = start_watch(d, "late", out)
        with RigPublisher(d.ingest) as rig:
            rig.open("late", 3, 1 / 120)
            rig.send_batch("late", X[:1800], np.arange(1800) / 120)   # at once: the fit is not in at the switch
            for i in range(1800, T, 12):                              # then 5 s at real time
                rig.send_batch("late", X[i:i + 12], np.arange(i, i + 12) / 120)
                time.sleep(0.1)
            rig.close_stream("late")
        finish(watch)
    rows = read_jsonl(out)
    frames = [r["frame"] for r in rows if r["type"] == "update"]
    assert frames == list(range(0, T, 4))
    profiles = [r for r in rows if r["type"] == "stream_profile"]
    assert [p["status"] for p in profiles] == ["preset", "calibrated"] and profiles[1]["frame"] > 390 * 4
