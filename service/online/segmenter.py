"""The per-stream online segmenter: one frame in, boundary probabilities out (``update(frame) -> BoundaryUpdate``).

State (all of it, see ``get_state``): the model's rolling statistics for each run-length hypothesis, the
hypotheses' log posterior weights and run lengths, the lag table of the last D frames' q vectors, the frame
counter and the running log evidence. Memory per stream with ``max_hypotheses=R``:
    (R + 1) * (model bytes per hypothesis + 16) + 8 * D * (D + 1) bytes
(a model may round its slots up: Gauss-Wishart to a multiple of 4, so that its rows start aligned)
e.g. Gauss-Wishart, L = 30, order 3, D = 30: about 0.95 MB with R = 192 (the default), 1.25 MB with R = 256.
``max_hypotheses=None`` keeps every hypothesis (exact; memory grows linearly with the stream).
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..hazards import Hazard, as_hazard
from ..models.base import ObservationModel
from ..kernels.recursion import lag_step, prune, reweight

# The default bound on run-length hypotheses per stream: on the bundled recordings the smallest count whose
# published output matches that of larger bounds to about one part in a million, small enough that the state of
# many streams stays in cache (docs/decisions/max-hypotheses-192.md). `actseg hypotheses RECORDING` tells when a
# recording needs more.
DEFAULT_MAX_HYPOTHESES = 192


class LaneArrays(NamedTuple):
    """The segmenter's arrays and bounds a model's compiled filter reads (the last part of a lane_handle)."""
    logw: np.ndarray
    runlen: np.ndarray
    rel: np.ndarray
    logpred: np.ndarray
    moves: np.ndarray
    ring: np.ndarray
    log_h: np.ndarray
    log_1mh: np.ndarray
    max_keep: int
    log_threshold: float


# What a model's compiled ``filter_block(stats, X, arrays, Q, totals)`` works on (see gw_filter_block): the
# LaneArrays and the call's n (active hypotheses) and t (index of its first frame).
FilterArrays = NamedTuple("FilterArrays", [*LaneArrays.__annotations__.items(), ("n", int), ("t", int)])

_new_tuple = tuple.__new__   # a namedtuple's own constructor costs a microsecond a call


class BoundaryUpdate:
    """What one frame tells us.

    frame            index t of the frame just absorbed (0-based)
    lag_probs        q_t(d) for d = 0..D: P(frame t-d starts a segment | x_0..x_t); 0 where t-d < 0
    run_length_probs P(r_t = r | x_0..x_t) for r = 0..max kept run length (r_t = frames since the running
                     segment began; r_t = 0: frame t starts a segment); built on first access
    log_evidence     log p(x_0..x_t) (exact with max_hypotheses=None)
    missing          the frame was missing (NaN): the time axis advanced, no likelihood term
    """
    __slots__ = ("frame", "lag_probs", "log_evidence", "missing", "_runlen", "_logw", "_dense")

    def __init__(self, frame: int, lag_probs: np.ndarray, runlen: np.ndarray, logw: np.ndarray,
                 log_evidence: float, missing: bool = False):
        self.frame = frame
        self.lag_probs = lag_probs
        self.log_evidence = log_evidence
        self.missing = missing
        self._runlen, self._logw, self._dense = runlen, logw, None

    @property
    def run_length_probs(self) -> np.ndarray:
        if self._dense is None:
            out = np.zeros(int(self._runlen.max()) + 1 if self._runlen.size else 0)
            out[self._runlen] = np.exp(self._logw)
            self._dense = out
        return self._dense

    @property
    def lag(self) -> int:
        return self.lag_probs.shape[0] - 1

    def __repr__(self) -> str:
        return f"BoundaryUpdate(frame={self.frame}, lag_probs={self.lag_probs!r}, log_evidence={self.log_evidence})"


class OnlineSegmenter:
    """Exact Bayesian filtering over the time of the most recent change point, with bounded-lag output.

    Parameters
    ----------
    model           an ObservationModel (e.g. GaussWishartPoly)
    hazard          P(a segment ends after any given frame): a number (constant hazard, default 1/120 per
                    frame: 1 s mean segments at 120 Hz) or a Hazard (e.g. NegativeBinomialHazard: a minimum
                    and a typical duration); the bounded-lag output is exact for either
    lag             D: every update reports q_t(0..D)
    max_hypotheses  keep at most this many run-length hypotheses (drop the least probable; default
                    DEFAULT_MAX_HYPOTHESES = 192, see there); None = exact
    prune_threshold also drop hypotheses whose posterior probability falls below this (never the most probable)
    on_nan          "raise" (default): a frame with NaN is a ValueError; "missing": it is a missing frame
    """

    def __init__(self, model: ObservationModel, hazard: float | Hazard = 1 / 120, lag: int = 30,
                 max_hypotheses: int | None = DEFAULT_MAX_HYPOTHESES, prune_threshold: float | None = None,
                 on_nan: str = "raise"):
        if lag < 0:
            raise ValueError(f"lag must be >= 0, got {lag}")
        if max_hypotheses is not None and max_hypotheses < 1:
            raise ValueError(f"max_hypotheses must be >= 1 or None, got {max_hypotheses}")
        if on_nan not in ("raise", "missing"):
            raise ValueError(f"on_nan must be 'raise' or 'missing', got {on_nan!r}")
        if prune_threshold is not None and not (0.0 <= prune_threshold < 1.0):
            raise ValueError(f"prune_threshold must be in [0, 1), got {prune_threshold}")
        self.model = model
        self.hazard = as_hazard(hazard)
        self.lag = int(lag)
        self.max_hypotheses = max_hypotheses
        self.prune_threshold = prune_threshold
        self.on_nan = on_nan
        self._log_h, self._log_1mh = self.hazard.log_tables()
        self._log_threshold = -math.inf if not prune_threshold else math.log(prune_threshold)
        capacity = (max_hypotheses + 1) if max_hypotheses is not None else 64
        self._stats = model.new_stats(capacity)
        self._logw = np.full(capacity, -np.inf)
        self._runlen = np.zeros(capacity, dtype=np.int64)
        self._logpred = np.zeros(capacity)
        self._rel = np.zeros(capacity, dtype=np.int64)
        self._moves = np.zeros((capacity, 2), dtype=np.int64)
        self._ring = np.zeros((max(self.lag, 1), self.lag + 1))
        self.n = 0                 # active hypotheses, slots 0..n-1
        self.t = 0                 # index of the next frame
        self.use_compiled = True   # use the model's compiled filter_block when it has one
        self.log_evidence = 0.0
        self.pruned_mass = 0.0     # total posterior probability dropped by pruning (0 when exact)
        self.missing_frames = 0
        self._totals = np.zeros(3)  # scratch for the compiled path's running sums (see _absorb)

    # ---- one frame ----------------------------------------------------------------------------------------
    def update(self, x) -> BoundaryUpdate:
        x = self._check_frame(x)
        q = self._absorb(x[None, :])[0]
        n = self.n
        return BoundaryUpdate(self.t - 1, q, self._runlen[:n].copy(), self._logw[:n].copy(), self.log_evidence,
                              bool(x[0] != x[0]))

    def update_missing(self) -> BoundaryUpdate:
        """A frame known to be missing (e.g. a frame-counter gap): time advances, no likelihood term."""
        q = self._absorb(np.full((1, self.model.dims), np.nan))[0]
        n = self.n
        return BoundaryUpdate(self.t - 1, q, self._runlen[:n].copy(), self._logw[:n].copy(), self.log_evidence,
                              True)

    def run(self, X) -> np.ndarray:
        """Absorb a block of frames (T, L); returns Q (T, D+1) with Q[i] = q_t(0..D) for t = first + i.

        Exactly the numbers update() gives frame by frame. The whole block is checked before any frame is used.
        """
        return self._absorb(self.check_block(X))

    def run_finite(self, X: np.ndarray) -> np.ndarray:
        """run() for a block its caller has checked already (the daemon's sessions): float64, C-contiguous,
        shape (T, dims), every value finite. Skips run()'s own pass over the values; same numbers."""
        if X.dtype != np.float64 or X.ndim != 2 or X.shape[1] != self.model.dims or not X.flags.c_contiguous:
            return self.run(X)
        return self._absorb(X)

    def _absorb(self, X: np.ndarray) -> np.ndarray:
        Q = np.empty((X.shape[0], self.lag + 1))
        fused = getattr(self.model, "filter_block", None) if self.use_compiled else None
        if fused is None:
            for i in range(X.shape[0]):
                self._advance(X[i], Q[i])
            return Q
        done = 0
        # running sums continue inside the kernel, so that the result does not depend on how frames are blocked
        totals = self._totals
        totals[0], totals[1], totals[2] = self.log_evidence, self.pruned_mass, 0.0
        T = X.shape[0]
        while done < T:
            if self.n + 1 > self._logw.shape[0]:
                self._grow(2 * self._logw.shape[0])
            arrays = _new_tuple(FilterArrays, (*self._lane_arrays(), self.n, self.t))
            self.n, k = fused(self._stats, X[done:], arrays, Q[done:], totals)
            self.t += k
            done += k
        self.log_evidence = float(totals[0])
        self.pruned_mass = float(totals[1])
        self.missing_frames += int(totals[2])
        return Q

    # ---- many streams in one compiled call (lane.py) ---------------------------------------------------------
    @property
    def lane_kernel(self):
        """The model's compiled many-stream kernel (the many-stream form of its filter_block), or None (then
        run_finite() it is)."""
        if not self.use_compiled or getattr(self.model, "filter_block", None) is None:
            return None
        return self.model.lane_kernel

    def lane_handle(self) -> tuple:
        """This stream's entry for lane_kernel. It holds the arrays themselves: valid until _grow replaces
        them (lane_key changes then)."""
        return self.model.lane_handle(self._stats, self._lane_arrays())

    def _lane_arrays(self) -> LaneArrays:
        return _new_tuple(LaneArrays, (self._logw, self._runlen, self._rel, self._logpred, self._moves,
                                       self._ring, self._log_h, self._log_1mh, self.max_keep, self._log_threshold))

    @property
    def lane_key(self) -> int:
        return id(self._logw)

    def lane_end(self, n: int, done: int, log_evidence: float, pruned_mass: float, missing: float,
                 X: np.ndarray, Q: np.ndarray) -> None:
        """Take back a lane job's results (lane_jobs.py: n, frames done and the running sums, as _absorb does
        for its kernel); frames the kernel left undone (unbounded mode with its slots full) run here."""
        if n < 0:                     # not run: an earlier job of this stream stopped early
            Q[:] = self._absorb(X)
            return
        self.n = n
        self.t += done
        self.log_evidence = log_evidence
        self.pruned_mass = pruned_mass
        self.missing_frames += int(missing)
        if done < X.shape[0]:
            Q[done:] = self._absorb(X[done:])

    def run_length_probs(self) -> np.ndarray:
        n = self.n
        if n == 0:
            return np.zeros(0)
        r = self._runlen[:n]
        out = np.zeros(int(r.max()) + 1)
        out[r] = np.exp(self._logw[:n])
        return out

    @property
    def frames_seen(self) -> int:
        return self.t

    @property
    def max_keep(self) -> int:
        return self.max_hypotheses if self.max_hypotheses is not None else self._logw.shape[0]

    # ---- internals ----------------------------------------------------------------------------------------
    def _advance(self, x: np.ndarray, q_out: np.ndarray) -> bool:
        n = self.n
        if n + 1 > self._logw.shape[0]:
            self._grow(2 * self._logw.shape[0])
        model, stats = self.model, self._stats
        model.reset(stats, n)  # slot n: the hypothesis "frame t starts a segment"
        rel = self._rel
        rel[:n] = self._runlen[:n] + 1
        rel[n] = 0
        model.step(stats, n + 1, x, rel, self._logpred)
        missing = bool(np.isnan(x[0]))
        self.log_evidence += reweight(self._logw, self._runlen, n, self._logpred, self._log_h, self._log_1mh)
        n += 1
        keep = self.max_hypotheses if self.max_hypotheses is not None else n
        if n > keep or self._log_threshold > -math.inf:
            n, n_moves, dropped = prune(self._logw, self._runlen, n, keep, self._log_threshold, self._moves)
            for k in range(n_moves):
                model.copy_slot(stats, int(self._moves[k, 0]), int(self._moves[k, 1]))
            self.pruned_mass += dropped
        self.n = n
        lag_step(self._logw, self._runlen, n, self.t, self._log_h, self._ring, q_out)
        self.t += 1
        self.missing_frames += missing
        return missing

    def _grow(self, capacity: int) -> None:
        old = self._logw.shape[0]
        self._stats = self.model.grow_stats(self._stats, capacity)
        for name in ("_logw", "_runlen", "_logpred", "_rel"):
            a = getattr(self, name)
            b = np.full(capacity, -np.inf) if name == "_logw" else np.zeros(capacity, dtype=a.dtype)
            b[:old] = a
            setattr(self, name, b)
        self._moves = np.zeros((capacity, 2), dtype=np.int64)

    def _check_frame(self, x) -> np.ndarray:
        try:
            x = np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"frame is not numeric: {exc}") from None
        if x.shape != (self.model.dims,):
            raise ValueError(f"frame has shape {x.shape}, expected ({self.model.dims},) values")
        return self.check_block(x[None, :])[0]

    def check_block(self, X) -> np.ndarray:
        """The check run() makes of a block: float64, C-contiguous (T, dims), no inf; NaN is a ValueError with
        on_nan="raise", else partially observed rows become missing ones. Raises before any state changes."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.model.dims:
            raise ValueError(f"block has shape {X.shape}, expected (T, {self.model.dims})")
        if np.isfinite(X).all():        # the common case, in one pass
            return np.ascontiguousarray(X)
        if np.isinf(X).any():
            bad = np.argwhere(np.isinf(X))[0]
            raise ValueError(f"frame {bad[0]} channel {bad[1]} is inf")
        if self.on_nan == "raise" and np.isnan(X).any():
            bad = np.argwhere(np.isnan(X))[0]
            raise ValueError(f"frame {bad[0]} channel {bad[1]} is NaN (pass on_nan='missing' to treat "
                             "NaN frames as missing)")
        return self.model.check_block(X, allow_missing=True)

    # ---- checkpoints --------------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """The complete filter state (numpy arrays and numbers); ``from_state`` restores it exactly."""
        n = self.n
        state = {
            "n": n, "frames_seen": self.t, "log_evidence": self.log_evidence,
            "pruned_mass": self.pruned_mass, "missing_frames": self.missing_frames,
            "logw": self._logw[:n].copy(), "runlen": self._runlen[:n].copy(), "ring": self._ring.copy(),
            "lag": self.lag, "max_hypotheses": -1 if self.max_hypotheses is None else self.max_hypotheses,
            "prune_threshold": -1.0 if self.prune_threshold is None else self.prune_threshold,
            "on_nan": self.on_nan,
        }
        for key, a in self._stats.items():
            state["stats." + key] = a[..., :n].copy()
        return state

    @classmethod
    def from_state(cls, model: ObservationModel, state: dict, hazard: float | Hazard = 1 / 120) -> "OnlineSegmenter":
        max_h = int(state["max_hypotheses"])
        thr = float(state["prune_threshold"])
        seg = cls(model, hazard=hazard, lag=int(state["lag"]), max_hypotheses=None if max_h < 0 else max_h,
                  prune_threshold=None if thr < 0 else thr, on_nan=str(state["on_nan"]))
        n = int(state["n"])
        if n + 1 > seg._logw.shape[0]:
            seg._grow(max(2 * n, 64))
        seg.n = n
        seg.t = int(state["frames_seen"])
        seg.log_evidence = float(state["log_evidence"])
        seg.pruned_mass = float(state["pruned_mass"])
        seg.missing_frames = int(state["missing_frames"])
        seg._logw[:n] = state["logw"]
        seg._runlen[:n] = state["runlen"]
        seg._ring[...] = state["ring"]
        for key, a in seg._stats.items():
            a[..., :n] = state["stats." + key]
        return seg
