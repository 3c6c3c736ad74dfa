"""Granularity: what one segment is.

movements   the paper's level: one segment per movement (a stroke of the arm, a knee lift), a polynomial
            trajectory of order 0..4 with evidence-tuned scales (actseg.service.calibration.search).
activities  one segment per activity (an exercise made of many repetitions): a segment is a *distribution of
            postures*, order 0 (constant mean, full covariance) with a broad noise scale learned from the data -
            each channel's s.d. over the whole recording (or calibration window) - and a 5 s mean duration.
            Evidence maximisation would pull the scales back to the movement level (the evidence prefers small
            noise scales), so this level is a fixed recipe, not a fit.

The activity recipe's constants were chosen once, on the development recordings together (not per file); the
measurements behind them and the preset's derivation are in docs/decisions/granularity-levels.md.
"""
from __future__ import annotations

import numpy as np

from .profile import GRANULARITIES, Profile

ACTIVITY_ORDER = 0
ACTIVITY_NOISE_FACTOR = 1.0       # noise_sd = factor * per-channel s.d. of the data
ACTIVITY_MEAN_SEGMENT_S = 5.0
ACTIVITY_MAX_SEGMENT_S = 20.0     # about twice the longest labelled exercise of the development data
ACTIVITY_COEF_VAR = 1e4           # order 0: the prior on the mean is N(0, coef_var * noise cov): flat here

# The movement preset: what a self-calibrating stream starts on before it has data to calibrate on. It is the
# live fit's choice (order 3, as service/stream/self_calibration.py fits), so a stream's switch changes scales,
# not the model. Noise scales are per-frame quantities, so the preset belongs to 30 Hz like a calibrated profile
# (segment/replay decimate to it). Derivation: docs/decisions/granularity-levels.md.
MOVEMENT_PRESET = {"order": 3, "noise_sd": 0.0032, "coef_var": 1.5e5, "fps": 30.0, "mean_segment_s": 1.0,
                   "max_segment_s": 4.0}
# Without data the activity level cannot learn its covariance: a typical per-channel s.d. of arm angles (radians;
# docs/decisions/granularity-levels.md).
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
