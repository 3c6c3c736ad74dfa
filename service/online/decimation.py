"""The analysis rate: a stream analysed at a lower rate than it arrives.

Analysis frame j is the NaN-aware mean of input frames [j*m, (j+1)*m): per channel, the mean of the values that
were observed (a channel with no observed value in the block stays NaN, so the engine treats the analysis frame
as missing). Block means rather than every m-th frame because a mean uses every measurement (its noise is about
1/sqrt(m) of one frame's) and a missing input frame only thins its block instead of dropping it.

Mapping back to the input: analysis frame j starts at input frame j*m, so an analysis boundary at j names input
frame j*m (at j*m*dt seconds). A stream that ends inside a block analyses the partial block as the mean of the
frames it has (``BlockMeans.flush``, the same as the trailing block of ``block_means``).

    >>> block_means(np.array([[0.0], [2.0], [4.0], [np.nan], [8.0]]), 2).ravel().tolist()
    [1.0, 4.0, 8.0]
"""
from __future__ import annotations

import math

import numpy as np

_add_reduce = np.add.reduce

#: The rate a live stream is analysed at unless it asks otherwise: mocap joint angles are smooth far below
#: 30 Hz, and the movement-level preset's scales belong to it.
DEFAULT_ANALYSIS_FPS = 30.0
MAX_DECIMATION = 1000


def decimation_for(dt: float, analysis_fps: float | None) -> int:
    """m such that dt*m is closest to 1/analysis_fps (at least 1); None or 0: every frame as it arrives."""
    if analysis_fps is None or analysis_fps <= 0 or not math.isfinite(analysis_fps):
        return 1
    return int(min(MAX_DECIMATION, max(1, round(1.0 / (dt * analysis_fps)))))


def _nanmean_rows(block: np.ndarray) -> np.ndarray:
    observed = ~np.isnan(block)
    count = observed.sum(axis=0)
    total = np.where(observed, block, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def block_means(X: np.ndarray, m: int) -> np.ndarray:
    """(T, L) -> (ceil(T/m), L): NaN-aware means of consecutive blocks of m rows, the last block partial."""
    X = np.asarray(X, dtype=np.float64)
    if m < 1:
        raise ValueError(f"decimation must be >= 1, got {m}")
    if m == 1:
        return X
    T, L = X.shape
    full = T // m
    head = X[:full * m].reshape(full, m, L)
    if np.isfinite(head).all():     # the usual case: plain means (the same sums and division as below)
        out = head.sum(axis=1) / m
    else:
        observed = ~np.isnan(head)
        count = observed.sum(axis=1)
        total = np.where(observed, head, 0.0).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            out = np.where(count > 0, total / np.maximum(count, 1), np.nan)
    if T > full * m:
        out = np.vstack([out, _nanmean_rows(X[full * m:])[None, :]])
    return out


def block_last(ts: np.ndarray, m: int) -> np.ndarray:
    """(T,) -> (ceil(T/m),): the last non-NaN timestamp of each block of m (NaN when none arrived)."""
    ts = np.asarray(ts, dtype=np.float64)
    if m == 1:
        return ts
    T = ts.shape[0]
    nb = (T + m - 1) // m
    if not np.isnan(ts).any():
        return ts[np.minimum(np.arange(1, nb + 1) * m, T) - 1]
    out = np.empty(nb)
    for j in range(nb):
        block = ts[j * m:(j + 1) * m]
        seen = block[~np.isnan(block)]
        out[j] = seen[-1] if seen.size else np.nan
    return out


class BlockMeans:
    """Streaming ``block_means`` (and ``block_last`` of the timestamps): push input rows, get the analysis rows
    they complete.

    State: at most m - 1 input rows (and their timestamps) of the block in progress, checkpointed with the stream.

        >>> d = BlockMeans(dims=1, m=2)
        >>> X, ts = d.push(np.array([[0.0], [2.0], [4.0]]), np.array([0.0, 0.5, 1.0]))
        >>> X.ravel().tolist(), ts.tolist(), d.pending
        ([1.0], [0.5], 1)
        >>> d.flush()[0].ravel().tolist()
        [4.0]
    """

    def __init__(self, dims: int, m: int):
        if m < 1:
            raise ValueError(f"decimation must be >= 1, got {m}")
        self.dims, self.m = int(dims), int(m)
        self._rows = np.empty((self.m, self.dims))     # the block in progress: rows [0, _k)
        self._ts = np.empty(self.m)
        self._k = 0
        self._none = (np.empty((0, self.dims)), np.empty(0))

    @property
    def pending(self) -> int:
        """Input rows of the block in progress."""
        return self._k

    def fill(self, X: np.ndarray, ts: np.ndarray) -> None:
        """Add rows that do not complete the block in progress (the caller checked pending + len(X) < m)."""
        k = self._k
        n = k + X.shape[0]
        self._rows[k:n] = X
        self._ts[k:n] = ts
        self._k = n

    def push(self, X: np.ndarray, ts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m, k, n = self.m, self._k, X.shape[0]
        if m == 1:
            return X, ts
        if k + n < m:                  # the block is not complete yet (most messages of a live rig)
            self._rows[k:k + n] = X
            self._ts[k:k + n] = ts
            self._k = k + n
            return self._none
        if k + n == m:                 # the block completes exactly (most messages that complete one)
            rows, times = self._rows, self._ts
            rows[k:] = X
            times[k:] = ts
            self._k = 0
            # block_means' plain path (the same sum over the block's rows), taken only when the mean is finite:
            # then every value was, and block_means would take that path too; otherwise block_means decides
            mean = rows.sum(axis=0) / m
            last = times[m - 1]
            if math.isfinite(_add_reduce(mean)) and last == last:
                return mean[None, :], times[m - 1:].copy()
            return block_means(rows, m), block_last(times, m)     # (new arrays, not views)
        if k:
            X = np.concatenate((self._rows[:k], X))
            ts = np.concatenate((self._ts[:k], ts))
        full = (X.shape[0] // m) * m
        rest = X.shape[0] - full
        self._rows[:rest] = X[full:]
        self._ts[:rest] = ts[full:]
        self._k = rest
        return block_means(X[:full], m), block_last(ts[:full], m)

    def flush(self) -> tuple[np.ndarray, np.ndarray]:
        """The partial block as one analysis row (none if empty); the block in progress is then empty."""
        k = self._k
        if not k:
            return self._none
        self._k = 0
        return _nanmean_rows(self._rows[:k])[None, :], block_last(self._ts[:k].copy(), k)

    def get_state(self) -> dict:
        return {"rows": self._rows[:self._k].copy(), "ts": self._ts[:self._k].copy()}

    def set_state(self, state: dict) -> None:
        rows = np.asarray(state["rows"], dtype=np.float64).reshape(-1, self.dims)
        self._k = rows.shape[0]
        self._rows[:self._k] = rows
        self._ts[:self._k] = np.asarray(state["ts"], dtype=np.float64).reshape(-1)
