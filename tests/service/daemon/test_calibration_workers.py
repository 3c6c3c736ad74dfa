"""The self-calibration workers: a job past its timeout is stopped and the others still run; workers never
outlive the daemon that started them."""
import concurrent.futures as cf
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from actseg.service.daemon.calibration_workers import CalibrationWorkers


def test_an_overdue_job_fails_the_workers_restart_and_a_waiting_fit_still_returns():
    w = CalibrationWorkers(1)
    try:
        w.start()
        stuck = cf.Future()
        w._submit(stuck, time.sleep, (60,), "stuck")          # a fit that would never end
        X = np.cumsum(np.random.default_rng(0).normal(scale=0.01, size=(300, 2)), axis=0)
        waiting = w.fit(("movements", X, 1 / 30, ["a", "b"]), owner="waiting")
        time.sleep(1.0)
        assert w.overdue(0.5) == ["stuck"]
        with pytest.raises(TimeoutError):
            stuck.result(timeout=1)
        assert waiting.result(timeout=60).status == "calibrated"     # submitted again after the restart
        assert w.outcome(stuck).status == "failed" and "timed out" in w.outcome(stuck).message
    finally:
        w.close()


def test_workers_exit_when_the_daemon_is_killed():
    code = ("import os, sys\n"
            "from actseg.service.daemon.calibration_workers import CalibrationWorkers\n"
            "w = CalibrationWorkers(1); w.start(); w._processes.submit(int).result(timeout=60)\n"
            "print(' '.join(str(p) for p in w._processes._processes), flush=True)\n"
            "os._exit(9)\n")                                   # gone without shutting anything down
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    pids = [int(p) for p in out.stdout.split()]
    assert pids, out.stderr
    deadline = time.monotonic() + 10
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = [p for p in pids if _alive(p)]
    assert not alive, f"workers {alive} outlived their daemon"


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False
    except OSError:
        return os.path.exists(f"/proc/{pid}")
