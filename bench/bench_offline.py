"""Offline segmentation speed at the paper's scale: 40 s at 120 Hz (T = 4800), L = 8 joint angles, cubic
segments, max segment 2 s (240 frames), Bayesian binning with M_max = 100 (target: under 20 s in total), plus the
renewal smoother and posterior extras. Table-building (the model's rank-one recursion) and the DP are timed
separately. Compiled code is warmed up on a small input first, so the numbers are steady-state.

    .venv/bin/python bench/bench_offline.py [--T 4800] [--L 8] [--order 3] [--max-seg-s 2] [--M 100]
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from actseg.service import GaussWishartPoly
from actseg.service.offline import BayesianBinning, RenewalSmoother
from actseg.service.offline.table import build_table
from machine import cpu_model  # bench/machine.py (this script's folder is on sys.path)


def synthetic(T, L, fps, rng):
    """Piecewise cubic traces with segments of 0.5-2 s, plus noise (radians)."""
    X = np.empty((T, L))
    a = 0
    while a < T:
        b = min(T, a + int(rng.uniform(0.5, 2.0) * fps))
        t = np.arange(b - a)[:, None] / fps
        c = rng.normal(0, 1, (4, L)) * np.array([0.5, 1.0, 2.0, 2.0])[:, None]
        X[a:b] = c[0] + c[1] * t + c[2] * t ** 2 + c[3] * t ** 3
        a = b
    return X + rng.normal(0, 0.02, X.shape)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def cli_seconds(X, dt):
    """The CLI with the settings of the table (the paper's priors, binning, segments up to 2 s), in-process (no
    interpreter start-up), on an .npz of X."""
    import tempfile

    from actseg.client.cli.main import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "rec.npz")
        np.savez(path, X=X, dt=dt)
        t0 = time.perf_counter()
        assert cli(["segment", path, "--priors", "paper", "--max-segment-s", "2", "--json",
                    os.path.join(tmp, "out.json"), "--quiet"]) == 0
        return time.perf_counter() - t0


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--T", type=int, default=4800)
    ap.add_argument("--L", type=int, default=8)
    ap.add_argument("--order", type=int, default=3)
    ap.add_argument("--fps", type=float, default=120.0)
    ap.add_argument("--max-seg-s", type=float, default=2.0)
    ap.add_argument("--M", type=int, default=100)
    ap.add_argument("--hazard", type=float, default=1 / 120)
    args = ap.parse_args()

    rng = np.random.default_rng(0)
    Lmax = int(round(args.max_seg_s * args.fps))
    model = GaussWishartPoly(dims=args.L, order=args.order, dt=1 / args.fps, noise_sd=0.05)
    X = synthetic(args.T, args.L, args.fps, rng)

    warm = X[:300]                                       # compile / load the numba caches
    RenewalSmoother(model, hazard=args.hazard, max_segment_len=50).fit(warm).sample(2)
    small = BayesianBinning(model, max_boundaries=10, max_segment_len=50).fit(warm)
    small.sample(2)
    small.predictive_trajectory(warm)

    S, t_table = timed(lambda: build_table(model, X, Lmax))
    res, t_dp = timed(lambda: BayesianBinning(model, max_boundaries=args.M, max_segment_len=Lmax).fit(X, table=S))
    ren, t_ren = timed(lambda: RenewalSmoother(model, hazard=args.hazard, max_segment_len=Lmax).fit(X, table=S))
    _, t_samp = timed(lambda: res.sample(1000, np.random.default_rng(1)))
    _, t_traj = timed(lambda: res.predictive_trajectory(X))
    t_cli = cli_seconds(X, 1 / args.fps)

    print(f"machine: {cpu_model()} x{os.cpu_count()}, {platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}")
    print(f"T={args.T} L={args.L} order={args.order} Lmax={Lmax} frames ({args.max_seg_s} s) M_max={args.M}")
    rows = [
        ("segment table (model rank-one recursion)", t_table),
        ("binning DP (forward+backward+MAP)", t_dp),
        ("binning total (table + DP)", t_table + t_dp),
        ("renewal smoother DP (same table)", t_ren),
        ("binning: 1000 exact samples", t_samp),
        ("binning: predictive trajectory", t_traj),
        ("`actseg segment --priors paper --max-segment-s 2` (read, fit, JSON)", t_cli),
    ]
    w = max(len(r[0]) for r in rows)
    print(f"{'step'.ljust(w)}  seconds")
    print(f"{'-' * w}  -------")
    for name, sec in rows:
        print(f"{name.ljust(w)}  {sec:7.2f}")
    print(f"binning: MAP M = {res.map_M}, E[M|D] = {res.expected_boundaries:.1f}, log P(D) = {res.log_evidence:.1f}; "
          f"renewal: E[#boundaries] = {ren.expected_boundaries:.1f}")
    target = 20.0
    print(f"target: binning total < {target:.0f} s -> {'OK' if t_table + t_dp < target else 'TOO SLOW'}")


if __name__ == "__main__":
    main()
