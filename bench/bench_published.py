#!/usr/bin/env python3
"""What a subscriber would see at each max_hypotheses: the daemon's published updates and boundary events on
real recordings, against a filter that never prunes.

    .venv/bin/python bench/bench_published.py                              # every trial in ../shared/data/cmu
    .venv/bin/python bench/bench_published.py --candidates 160,192,256 --seconds 30

`actseg hypotheses` (and bench/bench_pruning.py) compare the engine's q_t(d) at every lag 0..D with the exact
filter's. A subscriber sees less than that: one q_t(D) per frame (the daemon's `update`, D = lag) and the boundary
events the daemon's detector derives from them. This script runs each recording through exactly that per-stream
pipeline (StreamSession, as `actseg replay --local` does, one frame per message, the daemon's built-in defaults)
once per candidate count and once with 4,096 hypotheses, which for recordings of up to 4,095 frames is the exact
filter (no hypothesis is ever dropped), and prints for each count:
  - whether the confirmed boundary events fall on the same frames as the exact filter's (else which are added or
    missing), and the largest difference of their probabilities;
  - the largest difference of the published q_t(D).

Each trial runs twice: with the paper's arm angles (both shoulders' 3 and both elbows' 1 degrees of freedom) and
with every channel of the file. Reads ../shared/data/cmu (not a test: tests use only files in the repository).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE.parent.parent / "shared" / "data" / "cmu"
EXACT = 4096     # the daemon's limit; more hypotheses than frames in a 30-s recording at 120 Hz: nothing is pruned


def trials(data: Path):
    """(name, path, asf or None) of every AMC file: subject 86 has its ASF, subjects 13/14 their SkeletonJoints.key
    (found by the reader next to the file)."""
    for amc in sorted(data.glob("*/*.amc")):
        asfs = sorted(amc.parent.glob("*.asf"))
        yield amc.stem, amc, (asfs[0] if asfs else None)


def published(inp, max_hypotheses: int):
    """(confirmed events as sorted (frame, p), every published q) of one run of the daemon's per-stream pipeline."""
    from actseg.client.local_replay import replay_local
    from actseg.protocol import Boundary, Update
    events, qs = {}, []
    for msg in replay_local(inp, "bench", {"max_hypotheses": max_hypotheses}):
        if isinstance(msg, Boundary):
            events[msg.id] = (msg.frame, msg.p, msg.confirmed)     # a later revision replaces an earlier one
        elif isinstance(msg, Update):
            qs.append(msg.p)
    return sorted((f, p) for f, p, confirmed in events.values() if confirmed), np.concatenate(qs)


def compare(ref, got) -> str:
    (ev_ref, q_ref), (ev, q) = ref, got
    frames_ref, frames = [f for f, _ in ev_ref], [f for f, _ in ev]
    dq = float(np.abs(q - q_ref).max())
    if frames == frames_ref:
        dp = max((abs(a - b) for (_, a), (_, b) in zip(ev, ev_ref)), default=0.0)
        return f"same frames, p within {dp:.0e}; q within {dq:.0e}"
    added = sorted(set(frames) - set(frames_ref))
    missing = sorted(set(frames_ref) - set(frames))
    return f"**differ** (+{added} -{missing}); q within {dq:.0e}"


def main() -> int:
    from actseg.client.readers import load_recording
    from actseg.client.replay_input import ReplayInput
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DATA, help="folder of subject folders with AMC files")
    ap.add_argument("--candidates", default="160,192,224,256",
                    help="max_hypotheses to compare (default 160,192,224,256)")
    ap.add_argument("--seconds", type=float, default=30.0, help="the first S seconds of each trial (default 30)")
    args = ap.parse_args()
    counts = [int(c) for c in args.candidates.split(",")]
    print(f"# Published updates and events at each max_hypotheses against the exact filter (first {args.seconds:g} s; "
          f"daemon defaults otherwise)\n")
    print("| recording | channels | exact: events | " + " | ".join(f"{r} hypotheses" for r in counts) + " |")
    print("|---|---|---:|" + "---|" * len(counts))
    started = time.perf_counter()
    for name, path, asf in trials(args.data):
        for channels in ("arms", None):
            rec = load_recording(path, channels=channels, asf=asf)
            X = rec.X[:int(round(args.seconds / rec.dt))]
            if X.shape[0] >= EXACT:
                print(f"{name}: {X.shape[0]} frames: use --seconds below {EXACT * rec.dt:.0f}", file=sys.stderr)
                return 2
            T = X.shape[0]
            inp = ReplayInput(X, rec.dt, [f"c{i}" for i in range(X.shape[1])], np.arange(T), np.arange(T) * rec.dt,
                              str(path))
            ref = published(inp, EXACT)
            cells = [compare(ref, published(inp, r)) for r in counts]
            label = "arms (8)" if channels else f"all ({X.shape[1]})"
            print(f"| {name} | {label} | {len(ref[0])} | " + " | ".join(cells) + " |", flush=True)
    print(f"\n({time.perf_counter() - started:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
