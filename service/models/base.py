"""The one small interface every observation model implements.

A model describes how the frames of ONE segment are distributed (a conjugate prior integrated out), through
rolling sufficient statistics kept for many segment hypotheses at once. The engine (online filter, offline
binning, renewal smoother) only ever talks to a model through this interface, so a new model is one new file.

Statistics are a dict of numpy arrays whose LAST axis is the hypothesis slot ("structure of arrays"): the
compiled kernels then run their innermost loop over hypotheses with unit stride, which vectorises.
Active hypotheses always occupy slots 0..n-1 (compact); the engine moves slots with `copy_slot`.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

Stats = dict[str, np.ndarray]


class ObservationModel(ABC):
    """Segment model with rolling sufficient statistics.

    Subclasses set ``dims`` and implement the four abstract methods. ``name`` is the key used by
    :func:`actseg.service.model_from_dict`.
    """

    name: str = ""
    dims: int

    # ---- statistics for many hypotheses -------------------------------------------------------------------
    @abstractmethod
    def new_stats(self, capacity: int) -> Stats:
        """Statistics for ``capacity`` slots, every slot at the prior (an empty segment)."""

    @abstractmethod
    def reset(self, stats: Stats, slot: int) -> None:
        """Put one slot back to the prior (an empty segment)."""

    @abstractmethod
    def step(self, stats: Stats, n: int, frames: np.ndarray, rel: np.ndarray, out: np.ndarray) -> None:
        """Score and absorb one frame into slots 0..n-1.

        ``frames`` is either (L,) (the same frame for every slot: online filtering) or (n, L) (slot h gets row h:
        segment tables, where slot h is the segment starting at frame h). ``rel[h]`` is the frame's index within
        slot h's segment (0 = the segment's first frame; relative time rel*dt). A frame containing NaN is
        missing: it scores 0 and changes nothing but the time axis (which the caller advances through ``rel``).
        Writes log p(frame | slot's segment so far) into ``out[:n]``.
        """

    @abstractmethod
    def segment_loglik(self, X: np.ndarray) -> float:
        """Closed-form log marginal likelihood of X (N, L) as ONE segment (NaN rows are missing frames)."""

    # ---- optional: many streams' online filtering in one compiled call (service/online/lane.py) ---------------
    # A model with a compiled filter may set ``lane_kernel(handles, jobs, Xflat, Qflat, totals)``
    # (kernels/lane_jobs.py says what these are) and implement ``lane_handle(stats, arrays) -> tuple``;
    # without them the daemon runs its streams one call each, with the same numbers.
    lane_kernel = None

    def lane_handle(self, stats: Stats, arrays) -> tuple:
        raise NotImplementedError

    # ---- generic helpers -----------------------------------------------------------------------------------
    def copy_slot(self, stats: Stats, src: int, dst: int) -> None:
        for a in stats.values():
            a[..., dst] = a[..., src]

    def grow_stats(self, stats: Stats, capacity: int) -> Stats:
        """The same statistics with room for ``capacity`` slots (new slots at the prior)."""
        fresh = self.new_stats(capacity)
        old = next(iter(stats.values())).shape[-1]
        for key, a in stats.items():
            fresh[key][..., :old] = a
        return fresh

    def segment_loglik_table(self, X: np.ndarray, max_len: int | None = None) -> np.ndarray:
        """All segment log marginal likelihoods: ``table[c, j] = log p(x_c..x_{c+j})``, -inf where c+j >= T.

        Computed by the same rolling recursion the online filter uses, vectorised over the T segment starts
        (slot c is the segment starting at frame c): O(T * max_len) frame updates, O(L^2) each.
        """
        X = self.check_block(X, allow_missing=True)
        T = X.shape[0]
        max_len = T if max_len is None else max(1, min(int(max_len), T))
        table = np.full((T, max_len), -np.inf)
        stats = self.new_stats(T)
        out = np.zeros(T)
        cumulative = np.zeros(T)
        for j in range(max_len):
            n = T - j  # segments starting at c < T - j still have a frame c + j
            rel = np.full(n, j, dtype=np.int64)
            self.step(stats, n, X[j:], rel, out)
            cumulative[:n] += out[:n]
            table[:n, j] = cumulative[:n]
        return table

    def check_block(self, X: np.ndarray, allow_missing: bool = False) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.dims:
            raise ValueError(f"expected frames of shape (T, {self.dims}), got {X.shape}")
        finite = bool(np.isfinite(X).all())
        if finite:                      # the common case, in one pass
            return np.ascontiguousarray(X)
        if not allow_missing:
            raise ValueError("frames contain NaN or inf")
        if np.isinf(X).any():
            raise ValueError("frames contain inf (NaN marks a missing frame; inf is never valid)")
        X = np.array(X, dtype=np.float64, order="C")
        # Policy: a partially observed frame (some channels NaN) is treated as missing as a whole.
        X[np.isnan(X).any(axis=1)] = np.nan
        return X

    def to_dict(self) -> dict[str, Any]:
        """JSON-able settings; ``actseg.service.model_from_dict`` rebuilds the model."""
        return {"model": self.name, **self._settings()}

    def _settings(self) -> dict[str, Any]:
        raise NotImplementedError
