"""Time one published BOCD peer on a synthetic stream; prints one JSON object on stdout.

Runs in the peers' own venv (bench/.peers-venv, see bench/peers/README.md), never in the project's: the peers are
benchmark-only and pull in torch. It imports nothing from actseg: the data come in an .npz written by
bench/bench_engine.py (array X, T x L), and the model settings on the command line, so that every peer gets the
same frames and the closest equivalent of actseg's prior.

    bench/.peers-venv/bin/python bench/peers/run_peer.py changepoint --data X.npz --warmup 256 --frames 500

Protocol (the same as actseg's side of the peer table): feed frames 0..warmup-1 untimed, then time frames
warmup..warmup+frames-1 one by one through the peer's own per-frame call, with perf_counter (wall) and
process_time (CPU). One run: the peers' states cannot be cloned cheaply, and they are slow enough that one
run of a few hundred frames is already a stable number.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import importlib
import json
import math
import sys
import time

import numpy as np

ADAPTERS = {
    "changepoint": "peer_changepoint",
    "bayesian-changepoint": "peer_bayesian_changepoint",
    "multivariate-bocd": "peer_multivariate_bocd",
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("peer", choices=sorted(ADAPTERS))
    ap.add_argument("--data", required=True, help=".npz with X (T, L)")
    ap.add_argument("--warmup", type=int, default=256)
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--max-run", type=int, default=256, help="hypotheses kept, for a peer that can bound them")
    ap.add_argument("--hazard", type=float, default=1 / 120)
    ap.add_argument("--noise-sd", type=float, default=0.05, help="prior noise s.d. (actseg's noise_sd)")
    ap.add_argument("--coef-var", type=float, default=160.0, help="prior mean variance / noise variance")
    ap.add_argument("--posterior-out", help="save the final run-length posterior (actseg's convention) as .npy")
    ap.add_argument("--time-limit", type=float, default=60.0,
                    help="stop timing after this many seconds (the frames done so far count)")
    args = ap.parse_args(argv)

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    adapter = importlib.import_module(ADAPTERS[args.peer])
    X = np.load(args.data)["X"]
    need = args.warmup + args.frames
    if X.shape[0] < need:
        raise SystemExit(f"{args.data} has {X.shape[0]} frames, need {need}")
    L = X.shape[1]
    peer = adapter.Peer(L, hazard=args.hazard, noise_sd=args.noise_sd, coef_var=args.coef_var,
                        max_run=args.max_run)
    frames = peer.prepare(X[:need])          # the peer's own frame type (tensor rows, ...), outside the clock
    for i in range(args.warmup):
        peer.step(frames[i])
    done = 0
    w0, c0 = time.perf_counter(), time.process_time()
    for i in range(args.warmup, need):
        peer.step(frames[i])
        done += 1
        if (done & 15) == 0 and time.perf_counter() - w0 > args.time_limit:
            break
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    ok, problem = peer.check()
    posterior = peer.run_length_posterior()
    if args.posterior_out and posterior is not None:
        np.save(args.posterior_out, posterior)
    out = {
        "peer": args.peer, "version": adapter.version(), "L": L, "warmup": args.warmup, "frames": done,
        "wall_s": wall, "cpu_s": cpu, "fps_wall": done / wall if wall > 0 else math.inf,
        "fps_cpu": done / cpu if cpu > 0 else math.inf, "hypotheses_end": peer.hypotheses(),
        "bounded": peer.bounded, "model": adapter.MODEL, "finite": ok, "problem": problem,
        "truncated": done < args.frames, "posterior_saved": bool(args.posterior_out and posterior is not None),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
