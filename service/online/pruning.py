"""How many run-length hypotheses a stream needs: the bounded filter against the exact one on a recording.

Pruning keeps the `max_hypotheses` most probable run lengths. The probability mass it drops is no guide to the
error it makes: a long segment's run length can be improbable for a while and then win, and once dropped it
cannot come back. So the only honest check is to run the exact filter (every run length kept) beside the
bounded ones and compare q_t(0..D) frame by frame. Fewer hypotheses mean less engine time and memory per
stream (more streams per daemon), so the smallest count that is exact to a tolerance on representative
recordings is the one to deploy. `actseg hypotheses` and bench/bench_pruning.py print this comparison.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .segmenter import OnlineSegmenter

DEFAULT_CANDIDATES = (32, 64, 96, 128, 160, 192, 224, 256, 384, 512)


@dataclass(frozen=True)
class PruningRow:
    max_hypotheses: int
    max_error: float          # max over frames t and lags d of |q_t(d) - exact q_t(d)|
    pruned_mass: float        # posterior probability the bounded filter dropped, summed over the recording
    us_per_frame: float       # engine time of this run (one thread)


def compare_with_exact(model, X: np.ndarray, hazard=1 / 120, lag: int = 30, candidates=DEFAULT_CANDIDATES,
                       stage=lambda text: None) -> tuple[float, list[PruningRow]]:
    """(exact filter's us per frame, one PruningRow per candidate count). NaN rows are missing frames.

    The exact filter costs O(T^2) hypothesis updates over T frames: keep X to a few thousand frames."""
    def run(R):
        seg = OnlineSegmenter(model, hazard=hazard, lag=lag, max_hypotheses=R, on_nan="missing")
        started = time.perf_counter()
        Q = seg.run(X)
        return Q, seg.pruned_mass, (time.perf_counter() - started) / max(1, X.shape[0]) * 1e6

    stage(f"exact filter over {X.shape[0]} frames")
    exact, _, exact_us = run(None)
    rows = []
    for R in candidates:
        stage(f"max_hypotheses {R}")
        Q, dropped, us = run(int(R))
        rows.append(PruningRow(int(R), float(np.abs(Q - exact).max()) if Q.size else 0.0, float(dropped), us))
    return exact_us, rows


def smallest_within(rows: list[PruningRow], tolerance: float) -> PruningRow | None:
    """The row with the fewest hypotheses whose error, and every larger candidate's, is within tolerance."""
    best = None
    for row in sorted(rows, key=lambda r: -r.max_hypotheses):
        if row.max_error > tolerance:
            break
        best = row
    return best
