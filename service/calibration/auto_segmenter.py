"""An online segmenter that starts from a profile, or calibrates itself on the first N seconds of the stream.

    seg = AutoCalibratingSegmenter(dims=8, dt=1/120, calibrate_seconds=10)        # no profile: calibrate
    for x in frames:
        for u in seg.update(x):        # nothing for the first 10 s, then all of them at once, then one per frame
            publish(u)
    seg.finish()                       # a stream shorter than 10 s: calibrate on what there is and emit it

    seg = AutoCalibratingSegmenter(dims=8, dt=1/120, profile=Profile.load("me.toml"))   # no buffering

How the switch works (documented behaviour, tested):
1. buffer: frames are checked (shape, inf, the NaN policy) and kept; update() returns [] and run() an empty
   (0, lag + 1) block; nothing is published for them yet;
2. calibrate: when the buffer holds calibrate_seconds of frames, the profile is fitted on exactly those frames
   with actseg.service.calibration.calibrate at the stream's own rate (no decimation: a live stream cannot
   change rate, and a profile belongs to one rate); granularity and the calibration budget are options;
3. build: an OnlineSegmenter from the profile (its model and hazard; lag, max_hypotheses, prune_threshold,
   on_nan as given here);
4. replay: the buffered frames go through it in order, and their outputs are returned by the call that
   triggered the switch (so the first N seconds' boundary probabilities arrive N seconds late, once); every
   later frame is passed straight through.
After the switch the outputs are therefore exactly those of a plain OnlineSegmenter built from the same
profile and run on the whole stream. The calibration costs CPU once, at the switch, inside the update call
that triggers it: with the default online budget (order 3 only, grid plus <= 60 refinement evaluations) about
2-4 s for 10 s of 8 channels at 120 Hz; a server should run that call off its event loop.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from actseg.service.online.segmenter import BoundaryUpdate, OnlineSegmenter

from .fit import calibrate

# The online calibration budget (calibrate()'s options): one order, a 4 x 4 grid (it extends itself past an edge
# holding the maximum), <= 40 refinement evaluations; the evidence band is chosen from the window and the hazard
# and checked (max_segment_s None: see actseg.service.calibration.search), so that it cannot decide the profile.
# Offline `actseg calibrate` also chooses the order and uses the full grid.
ONLINE_CALIBRATION = {"orders": (3,), "refine_orders": 1, "max_refine_evals": 40, "max_segment_s": None,
                      "noise_grid": (0.001, 0.00316, 0.01, 0.0316), "coef_var_grid": (1e3, 1e4, 1e5, 1e6)}
MIN_CALIBRATION_FRAMES = 10


class AutoCalibratingSegmenter:
    def __init__(self, dims: int, dt: float, *, profile=None, calibrate_seconds: float = 10.0,
                 granularity: str = "movements", lag: int | None = None, max_hypotheses: int | None | str = "profile",
                 prune_threshold: float | None = None, on_nan: str = "raise", calibration: dict | None = None):
        if int(dims) < 1 or not (dt > 0 and math.isfinite(dt)):
            raise ValueError(f"need dims >= 1 and dt > 0, got {dims}, {dt}")
        if on_nan not in ("raise", "missing"):
            raise ValueError(f"on_nan must be 'raise' or 'missing', got {on_nan!r}")
        if profile is None and not calibrate_seconds > 0:
            raise ValueError("calibrate_seconds must be > 0 without a profile")
        self.dims, self.dt = int(dims), float(dt)
        self.granularity = granularity
        self.calibrate_frames = max(MIN_CALIBRATION_FRAMES, int(round(calibrate_seconds / dt))) if profile is None else 0
        self.lag = lag
        self.max_hypotheses = max_hypotheses
        self.prune_threshold = prune_threshold
        self.on_nan = on_nan
        self.calibration_options = {**ONLINE_CALIBRATION, **(calibration or {})}
        self.calibration = None              # the CalibrationResult, once calibrated here
        self.profile = None
        self.segmenter: OnlineSegmenter | None = None
        self._buffer: list[np.ndarray] = []
        if profile is not None:
            self._switch_to(profile)

    # ---- state ---------------------------------------------------------------------------------------------
    @property
    def calibrated(self) -> bool:
        return self.segmenter is not None

    @property
    def buffered(self) -> int:
        return len(self._buffer)

    @property
    def frames_seen(self) -> int:
        return self.buffered + (self.segmenter.frames_seen if self.segmenter is not None else 0)

    @property
    def output_lag(self) -> int:
        """The q_t(0..D) width minus one (known once a segmenter exists; the profile or 30 before)."""
        if self.segmenter is not None:
            return self.segmenter.lag
        return self.lag if self.lag is not None else 30

    # ---- frames --------------------------------------------------------------------------------------------
    def update(self, x) -> list[BoundaryUpdate]:
        """One frame in; the BoundaryUpdates that became available (none while buffering, the whole buffer at
        the switch, else exactly one)."""
        if self.segmenter is not None:
            return [self.segmenter.update(x)]
        x = np.asarray(x, dtype=np.float64)
        if x.shape != (self.dims,):
            raise ValueError(f"frame has shape {x.shape}, expected ({self.dims},) values")
        self._buffer.append(self._check(x[None, :])[0])
        if len(self._buffer) < self.calibrate_frames:
            return []
        return self._calibrate_and_replay(per_frame=True)

    def run(self, X) -> np.ndarray:
        """A block of frames in; the q_t(0..D) rows that became available, in frame order (possibly none)."""
        X = np.asarray(X, dtype=np.float64)
        if self.segmenter is not None:
            return self.segmenter.run(X)
        X = self._check(X)
        need = self.calibrate_frames - len(self._buffer)
        self._buffer.extend(X[:need])
        if len(self._buffer) < self.calibrate_frames:
            return np.zeros((0, self.output_lag + 1))
        Q = self._calibrate_and_replay(per_frame=False)
        rest = X[need:]
        return np.vstack([Q, self.segmenter.run(rest)]) if rest.shape[0] else Q

    def finish(self, per_frame: bool = True):
        """End of stream: if still buffering, calibrate on the frames there are (>= MIN_CALIBRATION_FRAMES) and
        return their outputs (BoundaryUpdates, or a Q block with per_frame=False); else nothing."""
        if self.segmenter is not None or not self._buffer:
            return [] if per_frame else np.zeros((0, self.output_lag + 1))
        if len(self._buffer) < MIN_CALIBRATION_FRAMES:
            raise ValueError(f"only {len(self._buffer)} frames: too few to calibrate on")
        return self._calibrate_and_replay(per_frame=per_frame)

    # ---- internals -----------------------------------------------------------------------------------------
    def _check(self, X: np.ndarray) -> np.ndarray:
        if X.ndim != 2 or X.shape[1] != self.dims:
            raise ValueError(f"frames have shape {X.shape}, expected (T, {self.dims})")
        if np.isinf(X).any():
            raise ValueError("frames contain inf")
        if self.on_nan == "raise" and np.isnan(X).any():
            raise ValueError("a frame contains NaN (pass on_nan='missing' to treat NaN frames as missing)")
        X = X.copy()
        X[np.isnan(X).any(axis=1)] = np.nan     # the engine's policy: a partial frame is missing as a whole
        return X

    def _calibrate_and_replay(self, per_frame: bool):

        B = np.asarray(self._buffer)
        observed = ~np.isnan(B).any(axis=1)
        if observed.sum() < MIN_CALIBRATION_FRAMES:
            raise ValueError(f"only {int(observed.sum())} observed frames in the calibration window")
        self.calibration = calibrate(B, self.dt, granularity=self.granularity, analysis_fps=None,
                                     source="online: first frames of the stream", **self.calibration_options)
        self._switch_to(self.calibration.profile)
        self._buffer = []
        if per_frame:
            return [self.segmenter.update(x) for x in B]
        return self.segmenter.run(B)

    def _switch_to(self, profile) -> None:
        k, message = profile.check_rate(self.dt)
        if k != 1:
            warnings.warn(f"{message or 'rate mismatch'}: a live stream cannot be decimated", stacklevel=3)
        self.profile = profile
        self.segmenter = profile.segmenter(self.dims, self.dt, lag=self.lag, max_hypotheses=self.max_hypotheses,
                                           prune_threshold=self.prune_threshold, on_nan=self.on_nan)
