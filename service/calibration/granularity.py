"""Granularity: what one segment is.

movements   the paper's level: one segment per movement (a stroke of the arm, a knee lift), a polynomial
            trajectory of order 0..4 with evidence-tuned scales (actseg.service.calibration.search). On the CMU
            exercise routines this gives 1.5-2.5 boundaries per second.
activities  one segment per activity (an exercise made of many repetitions): a segment is a *distribution of
            postures*, order 0 (constant mean, full covariance) with a broad noise scale learned from the data -
            each channel's s.d. over the whole recording (or calibration window) - and a 5 s mean duration.
            Evidence maximisation would pull the scales back to the movement level (the evidence prefers small
            noise scales; see bench/results/granularity_report.md), so this level is a fixed recipe, not a fit.

The activity recipe's constants were chosen once, on all five CMU 13/14 trials together, from
bench/granularity_report.py (not per file): noise factor 1.0 gives about as many boundaries as the labels have
(5.6 expected per trial vs 5.0) with the largest hit rate above the Poisson line of the factors in the bench
(0.2, 0.5, 1.0, 1.5: +0.09, +0.50, +0.54, +0.45); merging movement segments into activities (activity boundaries
restricted to the movement level's MAP boundaries) measured worse at +-250 ms (+0.30). In exploratory sweeps
(not part of the bench) a minimum duration (negative binomial hazard, 1-2 s), Wishart dof 2L-8L and mean
durations of 3-10 s did not measure better; the hazard barely matters at this level (the likelihood dominates).
The label changes are gradual: within +-1 s the recipe finds 97% of them at 0.025 FP/s.
"""
from __future__ import annotations

import numpy as np

from .profile import GRANULARITIES, Profile

ACTIVITY_ORDER = 0
ACTIVITY_NOISE_FACTOR = 1.0       # noise_sd = factor * per-channel s.d. of the data
ACTIVITY_MEAN_SEGMENT_S = 5.0
ACTIVITY_MAX_SEGMENT_S = 20.0     # the longest labelled exercise in CMU 13/14 is 10.8 s
ACTIVITY_COEF_VAR = 1e4           # order 0: the prior on the mean is N(0, coef_var * noise cov): flat here

# The movement preset (no data to calibrate on yet: what a self-calibrating stream starts on): the live fit's
# choice (service/daemon/self_calibration.py, order 3) on the block means at 30 Hz of each of the five CMU 13/14
# arm recordings as a whole, median noise_sd 0.0032 rad and median coef_var 1.5e5 (the offline fit over orders
# 0..4 prefers order 4 there with similar scales; the live fit is order 3, so the preset is too, and a stream's
# switch changes scales, not the model). Noise scales are per-frame quantities, so the preset belongs to 30 Hz
# like a calibrated profile (segment/replay decimate to it).
MOVEMENT_PRESET = {"order": 3, "noise_sd": 0.0032, "coef_var": 1.5e5, "fps": 30.0, "mean_segment_s": 1.0,
                   "max_segment_s": 4.0}
# Without data the activity level cannot learn its covariance; 0.4 rad is the median per-channel s.d. of the
# CMU 13/14 arm angles.
ACTIVITY_PRESET_NOISE_SD = 0.4


def data_scale(X: np.ndarray) -> np.ndarray:
    """Per-channel s.d. over the observed frames (floored so that a constant channel stays usable)."""
    sd = np.nanstd(np.asarray(X, dtype=float), axis=0)
    floor = max(1e-6, 1e-3 * float(np.nanmax(sd)) if np.isfinite(sd).any() else 1e-6)
    sd = np.where(np.isfinite(sd), sd, floor)
    return np.maximum(sd, floor)


def activities_profile(X: np.ndarray, dt: float, *, noise_factor: float = ACTIVITY_NOISE_FACTOR,
                       mean_segment_s: float = ACTIVITY_MEAN_SEGMENT_S,
                       max_segment_s: float = ACTIVITY_MAX_SEGMENT_S, nu: float | None = None,
                       channels=()) -> Profile:
    sd = noise_factor * data_scale(X)
    return Profile(granularity="activities", order=ACTIVITY_ORDER, noise_sd=[float(v) for v in sd],
                   coef_var=ACTIVITY_COEF_VAR, nu=nu, fps=1.0 / dt, mean_segment_s=mean_segment_s,
                   max_segment_s=max_segment_s, channels=list(channels))


def preset(granularity: str) -> Profile:
    """A built-in profile with no data behind it: "movements" (at 30 Hz) or "activities" (rate-free: order 0 with
    a fixed broad noise scale; the hazard follows the stream's frame rate)."""
    if granularity == "movements":
        return Profile(granularity="movements", name="movements", **MOVEMENT_PRESET)
    if granularity == "activities":
        return Profile(granularity="activities", name="activities", order=ACTIVITY_ORDER,
                       noise_sd=ACTIVITY_PRESET_NOISE_SD, coef_var=ACTIVITY_COEF_VAR,
                       mean_segment_s=ACTIVITY_MEAN_SEGMENT_S, max_segment_s=ACTIVITY_MAX_SEGMENT_S)
    raise ValueError(f"granularity must be one of {', '.join(GRANULARITIES)}, not {granularity!r}")
