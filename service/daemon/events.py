"""Boundary-event policy: which frames the daemon announces as boundaries, from the lagged probabilities.

Kept small and replaceable (the lead may refine it, e.g. peak-picking or revisions at several lags): the
daemon and `actseg replay --local` both use `make_policy`, so whatever this module decides is what both emit.

Current policy (ThresholdAtLag): once frame t is absorbed, frame b = t - D is announced with p = q_t(D) if
p >= threshold. Each frame is decided once, at lag D exactly, so events are final (revision 0). Frame 0
always starts a segment by convention and is never announced. When a stream closes, the last D frames never
reach lag D: `flush` decides them with the probabilities available at the last frame T-1, i.e. q_{T-1}(T-1-b).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class BoundaryEvent:
    frame: int
    p: float
    revision: int = 0
    final: bool = True       # this policy never revises
    confirmed: bool = True


def event_id(stream: str, frame: int) -> str:
    """Stable across re-sends and revisions: the same frame of the same stream is always the same event."""
    return f"{stream}:{frame}"


class ThresholdAtLag:
    def __init__(self, lag: int, threshold: float = 0.5):
        self.lag = int(lag)
        self.threshold = float(threshold)
        self.decided_through = -1   # every frame <= this has been decided (announced or not)

    def feed(self, first_frame: int, Q: np.ndarray) -> list[BoundaryEvent]:
        """Q[i] = q_t(0..D) for t = first_frame + i; returns the events these frames decide."""
        D, n = self.lag, Q.shape[0]
        if n == 0:
            return []
        base = first_frame - D
        self.decided_through = max(self.decided_through, base + n - 1)
        if n <= 16:   # the live case (one frame per message): plain floats beat numpy's per-call overhead
            thr = self.threshold
            return [BoundaryEvent(base + i, p) for i, p in enumerate(Q[:, D].tolist())
                    if p >= thr and base + i >= 1]
        col = Q[:, D]
        hits = np.flatnonzero(col >= self.threshold)
        return [BoundaryEvent(base + int(i), float(col[i])) for i in hits if base + int(i) >= 1]

    def flush(self, last_frame: int, last_q: np.ndarray | None) -> list[BoundaryEvent]:
        """Decide the frames after decided_through with the final probabilities q_{last}(last - b)."""
        if last_q is None:
            return []
        out = []
        for b in range(max(self.decided_through + 1, 1), last_frame + 1):
            p = float(last_q[last_frame - b])
            if p >= self.threshold:
                out.append(BoundaryEvent(b, p))
        self.decided_through = last_frame
        return out

    def get_state(self) -> dict:
        return {"decided_through": self.decided_through}

    def set_state(self, state: dict) -> None:
        self.decided_through = int(state["decided_through"])


def make_policy(lag: int, threshold: float = 0.5) -> ThresholdAtLag:
    return ThresholdAtLag(lag, threshold)
