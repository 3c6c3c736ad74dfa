"""The streams benchmark's short mode (bench/bench_streams.py with bench/loadgen.py): a real daemon, the lean
generator and the lean subscriber on loopback. A few streams for a few seconds: every frame sent is acknowledged,
the subscriber sees every update row and no seq gap, and the table carries measured numbers. The latency target
itself is the benchmark's, not this test's (a shared machine is too noisy for it)."""
from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(BENCH))
import bench_streams  # noqa: E402  bench/bench_streams.py
import loadgen  # noqa: E402  bench/loadgen.py

STREAMS, SECONDS = 3, 2.0


def test_frame_encoder_writes_the_codec_bytes():
    from actseg.protocol import INGEST, decode
    loop, _ = loadgen.cmu_loop()
    enc = loadgen.FrameEncoder("load2", [r.tobytes() for r in loop], loop.shape[1])
    msg = decode(enc.encode(300, 12.25, 5), INGEST)
    assert (msg.stream, msg.counter, msg.ts.tolist()) == ("load2", 300, [12.25])
    assert np.array_equal(msg.x[0], loop[5])


def test_cmu_loop_is_30_moving_joint_angles_without_a_seam():
    loop, channels = loadgen.cmu_loop()
    assert loop.shape == (2 * 360 - 2, 30) and len(channels) == 30
    assert not any(c.startswith("root.") for c in channels)
    steps = np.abs(np.diff(np.concatenate([loop, loop[:1]]), axis=0)).max(axis=1)
    assert steps.max() < 0.1                                         # radians per frame, the seam included
    assert loop.std(axis=0).min() > 0.005


def test_latencies_join_sends_and_receipts_by_step():
    sent = np.zeros((2, 5), np.int64)
    sent[0, :] = [10_000_000, 20_000_000, 30_000_000, 40_000_000, 50_000_000]
    sent[1, 2] = 31_000_000
    updates = {"stream": np.array([0, 0, 1]), "frame": np.array([0, 4, 8]), "rows": np.array([1, 2, 1]),
               "step": np.array([4, 4, 4]), "recv_ns": np.array([12_000_000, 45_000_000, 33_500_000])}
    # rows: stream 0 steps 0 (warm-up: frame 0 < 4), 1 and 2 (one update of two rows), stream 1 step 2
    assert loadgen.step_latencies_ms(sent, updates, warmup_frames=4).tolist() == [25.0, 15.0, 2.5]


def test_short_point_through_a_real_daemon():
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    row = bench_streams.run_point(STREAMS, SECONDS)
    frames = int(SECONDS * loadgen.FPS)
    assert row["opened"] == STREAMS
    assert row["sent"] == STREAMS * frames and row["acked"] == row["sent"], row
    assert row["refused"] == 0 and row["drops"] == 0 and row["gaps"] == 0, row
    assert row["update_rows"] == row["expected_rows"] == STREAMS * frames // 4, row
    assert row["frames_in"] == row["sent"]                           # the daemon's own count agrees
    # latency samples: every step after the warm-up, each a positive finite figure
    assert row["latency_samples"] == STREAMS * (frames - bench_streams.WARMUP_FRAMES) // 4
    assert 0 < row["p50_ms"] <= row["p99_ms"] <= row["max_ms"] < math.inf
    assert abs(row["msg_s"] - STREAMS * loadgen.FPS) < 0.1 * STREAMS * loadgen.FPS
    assert row["cpu"]["daemon"] > 0 and row["cpu"]["generator"] > 0 and row["cpu"]["subscriber"] > 0
    text = bench_streams.points_table([row])
    for header in ("msg/s (offered)", "p50 ms", "p99 ms", "max ms", "drops", "seq gaps", "generator CPU",
                   "subscriber CPU", "daemon CPU", "sustained"):
        assert header in text


def test_the_command_prints_the_table_with_the_cpu_model(tmp_path):
    out = tmp_path / "streams"
    proc = subprocess.run([sys.executable, str(BENCH / "bench_streams.py"), "--null-sink", "--streams", "4",
                           "--seconds", "2", "--out", str(out)], capture_output=True, text=True, timeout=120,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "CPU: " + bench_streams.cpu_model() in proc.stdout
    assert "| 4 | 1 null | " in proc.stdout and out.with_suffix(".json").exists()
