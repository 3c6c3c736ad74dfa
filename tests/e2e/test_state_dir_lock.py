"""Issue 18 item 8: one daemon per --state-dir. A second `actseg serve` on a directory a running daemon holds exits
1 with one line naming the holder's pid (before it restores anything); after kill -9 of the holder the OS has
released the lock and a new daemon starts and restores the streams (real processes on 127.0.0.1)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np

from actseg.client.daemon_process import DaemonProcess, free_port
from actseg.client.rig import RigPublisher


def _second_serve(state_dir):
    argv = [sys.executable, "-m", "actseg.client.cli", "serve", "--state-dir", str(state_dir),
            "--metrics-port", str(free_port())]
    for name in ("ingest", "publish", "control"):
        argv += [f"--{name}", f"tcp://127.0.0.1:{free_port()}"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(argv, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=300)


def test_second_daemon_on_a_state_dir_fails_naming_the_holder_and_kill_9_leaves_no_stale_lock(tmp_path):
    state = tmp_path / "state"
    first = DaemonProcess(args=["--state-dir", str(state)]).start()
    try:
        with RigPublisher(first.ingest, timeout=30) as rig:
            rig.open("held", 2, 0.01, order=1, noise_sd=0.1, coef_var=10.0, hazard=0.01, lag=3, calibrate=False)
            rig.send_batch("held", np.zeros((20, 2)), np.arange(20) * 0.01)
            rig.flush("held")
        assert (state / "daemon.lock").read_text().strip() == str(first.pid)
        done = _second_serve(state)
        assert done.returncode == 1
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        assert len(lines) == 1, done.stderr
        rec = json.loads(lines[0])
        assert f"pid {first.pid}" in rec["msg"] and str(state) in rec["msg"] and "--state-dir" in rec["msg"]
        assert rec["holder_pid"] == first.pid
        assert "Traceback" not in done.stderr and "restored" not in done.stderr
    finally:
        first.kill()                                   # SIGKILL: no clean-up runs
    assert first.proc.returncode == -9
    second = DaemonProcess(args=["--state-dir", str(state)]).start()
    try:
        assert second.ready["restored_streams"] == ["held"]
        assert (state / "daemon.lock").read_text().strip() == str(second.pid)
    finally:
        assert second.stop() == 0
    first.stop()
