"""The hostile-peer soak's short mode (bench/bench_hostile_soak.py): honest streams stay byte-identical to
`replay --local` and the daemon's memory within its budget while it is attacked. The latency comparison with the
quiet run is the 5-minute run's (bench/results/hostile_soak_*): a short run on a shared machine is too noisy.

8 s of attack are enough for what is checked here. The attacker runs for 13 s (the phase's seconds + 5), from
2 s before the honest rigs start, so while they stream a 2 MiB all_lags message arrives every 5 s, an oversize
one at least once (every 10 s), the other attacks many times a second, and the first huge message's updates have filled
the stuck subscriber's buffer. 4 quiet seconds (480 frames per honest stream) give the baseline RSS that the
budget is measured from."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[2] / "bench" / "bench_hostile_soak.py"


def test_short_hostile_soak(tmp_path):
    out = tmp_path / "soak"
    proc = subprocess.run([sys.executable, str(BENCH), "--seconds", "8", "--quiet-seconds", "4", "--streams", "3",
                           "--out", str(out)], capture_output=True, text=True, timeout=600,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert out.with_suffix(".md").exists(), proc.stdout[-2000:] + proc.stderr[-3000:]
    report = json.loads(out.with_suffix(".json").read_text())
    checks = report["checks"]
    assert checks["daemon_up"] and checks["honest_identical"] and checks["rss_within_budget"], report
    hostile = report["hostile"]
    assert hostile["rig_errors"] == 0 and hostile["latency_ms"]["p99"] > 0
    attacks = hostile["attacks"]
    assert all(attacks[k] > 0 for k in ("malformed", "opens", "control", "half_open", "huge", "oversize")), attacks
    assert hostile["control_status_max_s"] < 5.0
    assert report["cpu"] and "CPU:" in out.with_suffix(".md").read_text()
