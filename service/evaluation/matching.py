"""Matching machine boundaries to human boundaries: the paper's hit / miss / false-positive measure.

Endres et al. (2011): a machine boundary is a *hit* if it lies within +-w (0.25 s) of a human boundary that has
not been matched yet; the remaining machine boundaries are false positives; unmatched human boundaries are
misses; hit rate = hits / (hits + misses); false positives are reported per second of recording.

"Not yet matched" leaves the matching order open, so we fix it precisely:

**We use a maximum matching.** Machine boundary m and human boundary h *may* be paired iff |m - h| <= w
(closed window, with a 1e-9 s tolerance so that e.g. 30 frames at 120 Hz count as exactly 0.25 s). Every human
boundary is paired with at most one machine boundary and vice versa, and the number of pairs (hits) is the
largest possible. Every window has the same width, so the following greedy rule attains the maximum and is
what we compute (deterministic; O(n + m) after sorting):

    process machine boundaries in increasing time; pair each with the EARLIEST unmatched human boundary
    inside its window (human boundaries that lie more than w before it can never be paired again).

Why this is maximal: human boundaries left of the current window are dead for every later machine boundary
(windows move right), and among the live ones inside the window the earliest one is the least useful to
later machine boundaries, so taking it never loses a pair (the usual exchange argument for interval matching).

The literal reading "match each machine boundary to the *nearest* unmatched human boundary" can lose hits:
human at 0.0 and 0.3 s, machine at 0.2 and 0.5 s, w = 0.25: nearest pairs 0.2 with 0.3 and leaves 0.5 without
a partner (1 hit), whereas 0.2-0.0 and 0.5-0.3 are both legal (2 hits). ``rule="nearest"`` implements that
reading (ties go to the earlier human boundary) for comparison; the default ``"maximum"`` is order-free: it
does not matter whether one walks forward or backward in time, or from the human side.

Duplicate times are separate boundaries (two machine boundaries at the same time can take two human ones).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

#: Distances up to ``window + TIME_TOLERANCE`` seconds count as inside the window (float round-off in i*dt).
TIME_TOLERANCE = 1e-9

RULES = ("maximum", "nearest")


@dataclass(frozen=True)
class MatchResult:
    """Outcome of matching one machine point set against one human point set."""

    hits: int
    misses: int
    false_positives: int
    #: (hits, 2) integer array: rows (index into sorted machine times, index into sorted human times).
    pairs: np.ndarray
    machine_times: np.ndarray  # sorted
    human_times: np.ndarray    # sorted

    @property
    def hit_rate(self) -> float:
        """hits / (hits + misses); NaN when there are no human boundaries."""
        n = self.hits + self.misses
        return self.hits / n if n else float("nan")

    def fp_per_second(self, duration: float) -> float:
        return self.false_positives / duration


@njit(cache=True)
def _greedy_earliest(machine, human, reach):
    """Maximum matching on the line (both inputs sorted). Returns (hits, pair array)."""
    n_m = machine.shape[0]
    n_h = human.shape[0]
    pairs = np.empty((min(n_m, n_h), 2), dtype=np.int64)
    hits = 0
    j = 0  # first human boundary not yet matched and not dead
    for i in range(n_m):
        m = machine[i]
        while j < n_h and human[j] < m - reach:
            j += 1  # too early for this and every later machine boundary: a miss
        if j < n_h and human[j] <= m + reach:
            pairs[hits, 0] = i
            pairs[hits, 1] = j
            hits += 1
            j += 1
    return hits, pairs[:hits]


@njit(cache=True)
def count_hits_sorted(machine, human, reach):
    """Number of hits of the maximum matching; both arrays sorted ascending, ``reach`` = window + tolerance."""
    n_h = human.shape[0]
    hits = 0
    j = 0
    for i in range(machine.shape[0]):
        m = machine[i]
        while j < n_h and human[j] < m - reach:
            j += 1
        if j < n_h and human[j] <= m + reach:
            hits += 1
            j += 1
    return hits


def _greedy_nearest(machine: np.ndarray, human: np.ndarray, reach: float) -> np.ndarray:
    matched = np.zeros(human.shape[0], dtype=bool)
    pairs = []
    for i, m in enumerate(machine):
        dist = np.abs(human - m)
        ok = (~matched) & (dist <= reach)
        if not ok.any():
            continue
        candidates = np.flatnonzero(ok)
        j = candidates[np.argmin(dist[candidates])]  # argmin takes the first (earliest) on ties
        matched[j] = True
        pairs.append((i, j))
    return np.array(pairs, dtype=np.int64).reshape(-1, 2)


def as_sorted_times(times) -> np.ndarray:
    arr = np.sort(np.asarray(times, dtype=np.float64).ravel())
    if arr.size and not np.all(np.isfinite(arr)):
        raise ValueError("boundary times must be finite")
    return arr


def match_boundaries(machine_times, human_times, window: float = 0.25, rule: str = "maximum") -> MatchResult:
    """Pair machine with human boundary times (seconds) within +-``window`` s; see the module docstring."""
    if window < 0:
        raise ValueError("window must be >= 0")
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}")
    machine = as_sorted_times(machine_times)
    human = as_sorted_times(human_times)
    reach = window + TIME_TOLERANCE
    if rule == "maximum":
        hits, pairs = _greedy_earliest(machine, human, reach)
        pairs = np.ascontiguousarray(pairs)
    else:
        pairs = _greedy_nearest(machine, human, reach)
        hits = pairs.shape[0]
    return MatchResult(hits=int(hits), misses=int(human.size - hits), false_positives=int(machine.size - hits),
                       pairs=pairs, machine_times=machine, human_times=human)


@dataclass(frozen=True)
class Score:
    """The paper's numbers for one pair of point sets over a recording of ``duration`` seconds."""

    hits: int
    misses: int
    false_positives: int
    n_machine: int
    n_human: int
    duration: float
    window: float

    @property
    def hit_rate(self) -> float:
        n = self.hits + self.misses
        return self.hits / n if n else float("nan")

    @property
    def fp_per_s(self) -> float:
        return self.false_positives / self.duration

    @property
    def machine_rate(self) -> float:
        """Machine boundaries per second."""
        return self.n_machine / self.duration

    def to_dict(self) -> dict:
        return {"hits": self.hits, "misses": self.misses, "false_positives": self.false_positives,
                "n_machine": self.n_machine, "n_human": self.n_human, "duration": self.duration,
                "window": self.window, "hit_rate": self.hit_rate, "fp_per_s": self.fp_per_s}


def score_point_sets(machine_times, human_times, duration: float, window: float = 0.25,
                     rule: str = "maximum") -> Score:
    """Hit rate and false positives per second of one machine point set against one human point set.

    ``duration`` is the length of the recording in seconds (T * dt), the denominator of FP/s.
    """
    if not duration > 0:
        raise ValueError("duration must be > 0")
    r = match_boundaries(machine_times, human_times, window, rule)
    return Score(hits=r.hits, misses=r.misses, false_positives=r.false_positives,
                 n_machine=r.machine_times.size, n_human=r.human_times.size, duration=float(duration),
                 window=float(window))
