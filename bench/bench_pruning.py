#!/usr/bin/env python3
"""What max_hypotheses costs in accuracy: the bounded filter against the exact one, on real and synthetic motion.

    .venv/bin/python bench/bench_pruning.py

For each R the online engine runs with max_hypotheses=R and with max_hypotheses=None (exact: every run length
kept), on (1) the bundled CMU excerpt (subject 86 trial 1, 8 arm angles, 3,619 frames at 120 Hz,
client/demo/data/86_01_arms.npz) and (2) the service benchmark's synthetic stream (30 angles, 2,400 frames).
Printed: the largest |q_t(d) - exact q_t(d)| over every frame and lag 0..30, the probability mass pruning
dropped in total, and the cost per frame (actseg.service.online.pruning; `actseg hypotheses` does the same for
any recording).
"""
from __future__ import annotations

import sys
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


def main() -> int:
    from actseg.service import GaussWishartPoly
    from actseg.service.online.pruning import compare_with_exact
    print("# max_hypotheses against the exact filter (order 3, lag 30, hazard 1/120, noise_sd 0.05, coef_var 160)\n")
    for name, X, dt in cases():
        model = GaussWishartPoly(dims=X.shape[1], order=3, dt=dt)
        exact_us, rows = compare_with_exact(model, X, candidates=RS)
        print(f"## {name} ({X.shape[0]} frames; exact filter {exact_us:.0f} us/frame)\n")
        print("| max_hypotheses | max abs error of q | pruned mass (total) | us/frame |")
        print("|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r.max_hypotheses} | {r.max_error:.1e} | {r.pruned_mass:.1e} | {r.us_per_frame:.1f} |")
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
