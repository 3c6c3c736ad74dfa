#!/usr/bin/env python3
"""What max_hypotheses costs in accuracy: the bounded filter against the exact one, on real and synthetic motion.

    .venv/bin/python bench/bench_pruning.py

For each R the online engine runs with max_hypotheses=R and with max_hypotheses=None (exact: every run length
kept), on (1) the bundled CMU excerpt (subject 86 trial 1, 8 arm angles, 3,619 frames at 120 Hz,
client/demo/data/86_01_arms.npz) and (2) the service benchmark's synthetic stream (30 angles, 2,400 frames).
Printed: the largest |q_t(d) - exact q_t(d)| over every frame and lag 0..30, the probability mass pruning
dropped in total, and the cost per frame. Pruning drops the least probable hypotheses; the error can be far
larger than the dropped mass, because a run length that is improbable now can become the best explanation
later (a long segment), and once dropped it cannot come back.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
RS = (64, 96, 128, 160, 192, 224, 256)


def cases():
    from bench_service import motion
    d = np.load(HERE.parent / "client" / "demo" / "data" / "86_01_arms.npz")
    yield "CMU 86_01, 8 arm angles", np.asarray(d["X"], dtype=float), float(d["dt"])
    yield "synthetic, 30 angles", motion(2400, 3), 1 / 120


def run(model, X, R):
    from actseg.service import OnlineSegmenter
    seg = OnlineSegmenter(model, hazard=1 / 120, lag=30, max_hypotheses=R)
    t0 = time.perf_counter()
    Q = seg.run(X)
    return Q, seg.pruned_mass, (time.perf_counter() - t0) / X.shape[0] * 1e6


def main() -> int:
    from actseg.service import GaussWishartPoly
    print(f"# max_hypotheses against the exact filter (order 3, lag 30, hazard 1/120, noise_sd 0.05, coef_var 160)\n")
    for name, X, dt in cases():
        model = GaussWishartPoly(dims=X.shape[1], order=3, dt=dt)
        exact, _, exact_us = run(model, X, None)
        print(f"## {name} ({X.shape[0]} frames; exact filter {exact_us:.0f} us/frame)\n")
        print("| max_hypotheses | max abs error of q | pruned mass (total) | us/frame |")
        print("|---:|---:|---:|---:|")
        for R in RS:
            Q, dropped, us = run(model, X, R)
            print(f"| {R} | {np.abs(Q - exact).max():.1e} | {dropped:.1e} | {us:.1f} |")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
