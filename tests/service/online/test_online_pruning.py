"""actseg.service.online.pruning and `actseg hypotheses`: bounded filters against the exact one."""
import subprocess
import sys

import numpy as np

from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.online.pruning import PruningRow, compare_with_exact, smallest_within
from tests.helpers import DATA

EXCERPT = DATA / "cmu" / "86_01_excerpt.amc"


def _piecewise(T=120, L=2, seed=0):
    rng = np.random.default_rng(seed)
    X = np.zeros((T, L))
    for start in range(0, T, 30):
        t = np.arange(min(30, T - start)) / 60
        X[start:start + len(t)] = rng.normal(size=L) + np.outer(t, rng.normal(size=L))
    return X + 0.02 * rng.normal(size=X.shape)


def test_enough_hypotheses_are_exactly_the_exact_filter_and_too_few_are_not():
    X = _piecewise()
    model = GaussWishartPoly(dims=2, order=1, dt=1 / 60)
    exact_us, rows = compare_with_exact(model, X, hazard=1 / 30, lag=5, candidates=(1, 2, 200))
    assert exact_us > 0 and [r.max_hypotheses for r in rows] == [1, 2, 200]
    assert rows[2].max_error == 0.0 and rows[2].pruned_mass == 0.0        # 200 >= T: nothing is ever dropped
    assert rows[0].max_error > 1e-5 and rows[0].pruned_mass > 1e-3          # one hypothesis: not exact
    # the reported error is what a direct comparison gives
    exact = OnlineSegmenter(model, hazard=1 / 30, lag=5, max_hypotheses=None).run(X)
    two = OnlineSegmenter(model, hazard=1 / 30, lag=5, max_hypotheses=2).run(X)
    assert rows[1].max_error == np.abs(two - exact).max()


def test_smallest_within_takes_the_tail_that_is_within_tolerance():
    rows = [PruningRow(64, 1e-3, 0, 1), PruningRow(128, 1e-12, 0, 1), PruningRow(192, 1e-8, 0, 1),
            PruningRow(256, 1e-15, 0, 1)]
    assert smallest_within(rows, 1e-9).max_hypotheses == 256     # 192 fails, so 128 does not count
    assert smallest_within(rows, 1e-7).max_hypotheses == 128
    assert smallest_within(rows, 1e-16) is None


def test_the_command_reports_and_recommends():
    cmd = [sys.executable, "-m", "actseg.client.cli", "hypotheses", str(EXCERPT), "--channels", "arms",
           "--candidates", "8,400", "--max-seconds", "1.5", "--quiet"]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    # 1.5 s of 120 Hz input is 45 analysis frames at the daemon's 30 Hz
    assert "45 analysis frames (1.5 s at 30 Hz, decimation 4)" in out.stdout and "8 channels" in out.stdout
    rows = {line.split()[0]: float(line.split()[1]) for line in out.stdout.splitlines()
            if line.strip().split()[0] in ("8", "400")}
    assert rows["400"] == 0.0 and rows["8"] > 1e-6                          # 400 >= 45 frames: exact; 8 is not
    assert "smallest within 1e-09: max_hypotheses = 400" in out.stdout
    none = subprocess.run(cmd[:-1] + ["--candidates", "2", "--tolerance", "0", "--quiet"], capture_output=True,
                          text=True, timeout=300)
    assert none.returncode == 2 and "no count up to 2" in none.stdout
