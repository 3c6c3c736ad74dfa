"""Issue 16 item 4: disk faults are per stream. A real `actseg serve` whose files may not grow past 256 KiB
(RLIMIT_FSIZE in the child, SIGXFSZ ignored: writes beyond it fail with EFBIG, as on a full volume) keeps
serving when a large stream's checkpoints and recording fail: the failures are counted by errno and logged
once, no temporary file is left to starve the others, a small stream still gets durable acks, and a final
checkpoint that fails makes the exit status 1. A record directory under a regular file (every open of a
recording fails, even as root) and a [recording] quota over open/close churn (real processes, 127.0.0.1)."""
from __future__ import annotations

import resource
import signal
import time

import numpy as np

from actseg.client.daemon_process import DaemonProcess
from actseg.client.rig import RigPublisher

LIMIT = 256 * 1024


def _small_files():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)     # inherited across exec: writes fail with EFBIG instead
    resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))


def _open(rig, name, dims, R):
    rig.open(name, dims, 0.01, order=1, noise_sd=0.1, coef_var=10.0, hazard=0.01, lag=3, max_hypotheses=R,
             calibrate=False)


def _wait_durable(rig, stream, timeout=30.0):
    """Ask with heartbeats until a durable ack covers every frame sent (flush waits for processed acks)."""
    deadline = time.monotonic() + timeout
    while rig.unacked_frames(stream):
        assert time.monotonic() < deadline, f"{stream}: {rig.unacked_frames(stream)} frames never durable"
        rig.heartbeat(stream)
        time.sleep(0.05)


def _frames(n, dims, seed=0):
    return np.random.default_rng(seed).normal(size=(n, dims))


def test_full_disk_fails_one_stream_s_checkpoints_and_recording_and_the_daemon_goes_on(tmp_path):
    state, rec = tmp_path / "state", tmp_path / "rec"
    d = DaemonProcess({"checkpoint": {"every_frames": 200, "every_seconds": 0.2}},
                      args=["--state-dir", str(state), "--record-dir", str(rec)], preexec=_small_files).start()
    try:
        with RigPublisher(d.ingest, timeout=30) as rig:
            _open(rig, "big", 32, 64)                 # checkpoints ~450 KB, 256 B of recording per frame
            _open(rig, "small", 2, 4)                 # checkpoints ~18 KB
            for k in range(6):
                rig.send_batch("big", _frames(400, 32, k), (np.arange(400) + 400 * k) * 0.01)
                rig.send_batch("small", _frames(400, 2, k), (np.arange(400) + 400 * k) * 0.01)
            rig.flush("small", timeout=30)
            _wait_durable(rig, "small")               # durable acks: the small stream's checkpoints succeed
            assert d.metric("actseg_disk_errors_total", 'errno="EFBIG",what="checkpoint"') >= 1
            assert d.metric("actseg_disk_errors_total", 'errno="EFBIG",what="recording"') >= 1
            assert rig.unacked_frames("big") > 0      # never acknowledged as durable
            _open(rig, "late", 2, 4)                  # the daemon still opens streams and records them
            rig.send_batch("late", _frames(50, 2), np.arange(50) * 0.01)
            rig.flush("late", timeout=30)
        assert d.proc.poll() is None
        # a failed write removes its temporary file (one may be seen while a write is under way, never for good)
        deadline = time.monotonic() + 10
        while [p.name for p in state.iterdir() if p.name.endswith(".tmp")]:
            assert time.monotonic() < deadline, sorted(p.name for p in state.iterdir())
            time.sleep(0.02)
        logs = d.logs()
        failures = [r for r in logs if r.get("msg") == "checkpoint failed: EFBIG"]
        assert 1 <= len(failures) <= 10 and failures[0]["stream"] == "big"
        assert any(r.get("msg") == "recording failed: EFBIG" and r.get("stream") == "big" for r in logs)
    finally:
        code = d.stop()
    assert code == 1                                  # the big stream's final checkpoint failed
    final = [r for r in d.logs() if r.get("msg", "").startswith("final checkpoints failed")]
    assert final and final[0]["streams"] == ["big"]
    assert not [p.name for p in state.iterdir() if p.name.endswith(".tmp")]


def test_a_record_dir_that_takes_no_file_leaves_streams_unrecorded_not_the_daemon_dead(tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a directory\n")
    d = DaemonProcess(args=["--record-dir", str(blocker / "rec")]).start()
    try:
        with RigPublisher(d.ingest, timeout=30) as rig:
            for name in ("a", "b"):
                _open(rig, name, 2, 4)
                rig.send_batch(name, _frames(30, 2), np.arange(30) * 0.01)
                assert rig.close_stream(name).frames == 30
        assert d.proc.poll() is None
        assert d.metric("actseg_disk_errors_total", 'errno="ENOTDIR",what="recording"') >= 2
    finally:
        assert d.stop() == 0


def test_recordings_have_a_quota_in_files(tmp_path):
    rec = tmp_path / "rec"
    d = DaemonProcess({"recording": {"max_files": 5}}, args=["--record-dir", str(rec)]).start()
    try:
        with RigPublisher(d.ingest, timeout=30) as rig:
            for k in range(12):
                _open(rig, f"churn-{k}", 2, 4)
                rig.send_batch(f"churn-{k}", _frames(20, 2, k), np.arange(20) * 0.01)
                rig.close_stream(f"churn-{k}")
        files = sorted(p.name for p in rec.iterdir())
        assert len(files) == 5 and all(f.endswith(".npz") for f in files), files
        assert any(f.startswith("churn-11-") for f in files)          # the newest are kept
        assert d.metric("actseg_recordings_deleted_total") == 7
    finally:
        assert d.stop() == 0


def test_a_long_recording_rotates_into_files_of_at_most_max_file_bytes(tmp_path):
    rec = tmp_path / "rec"
    d = DaemonProcess({"recording": {"max_file_bytes": 40_000}}, args=["--record-dir", str(rec)]).start()
    try:
        with RigPublisher(d.ingest, timeout=30) as rig:
            _open(rig, "long", 2, 4)                  # 32 B per frame: 1250 frames per file
            for k in range(5):
                rig.send_batch("long", _frames(1000, 2, k), (np.arange(1000) + 1000 * k) * 0.01)
            assert rig.close_stream("long").frames == 5000
    finally:
        assert d.stop() == 0
    files = sorted(rec.glob("long-*.npz"))
    assert len(files) >= 4
    counters = np.concatenate([np.load(f)["counters"] for f in sorted(files, key=lambda p: np.load(p)["counters"][0])])
    assert np.array_equal(counters, np.arange(5000))
