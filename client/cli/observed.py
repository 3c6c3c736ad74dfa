"""What a recording gives the model, checked before it is segmented or calibrated: how much of it is observed,
and whether its scale is anywhere near the noise scale of the priors.

Observed frames. The observation model skips a frame in which any channel is NaN (a partially observed frame is
missing as a whole; it only advances time). A recording with too few observed frames would still give an
answer, but one that is the prior's alone (all-NaN data: "MAP M = 64", boundaries one frame apart). So:
  * the fraction of frames with every channel observed is measured on the frames the model will see: the
    input's frames, or the block means of the analysis rate when the input is decimated (a block mean is
    observed for a channel when any of the block's frames is, so decimation can fill partial frames in);
  * below MIN_OBSERVED (one half) it is an error naming the file and the fraction, and the channels that are
    never (or most often) observed; --min-observed F accepts less; a recording with no observed frame at all
    is refused whatever F is;
  * otherwise the partially missing frames are reported ("219 of 580 frames partially missing").

Scale. The priors' noise scale is in the data's units (radians for joint angles). Data whose spread is far
from it (positions in mm under the paper's 0.05 rad: every frame's deviation is "significant"; or data that
barely move against it) gives boundaries everywhere or nowhere. A hint is given when the median channel's
standard deviation is more than SCALE_RATIO_HIGH times the channel's noise_sd or less than SCALE_RATIO_LOW
times it, and when a calibration's noise scale lands on the limit of its search.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

MIN_OBSERVED = 0.5          # at least this fraction of the analysed frames must have every channel observed
SCALE_RATIO_HIGH = 1000.0   # median channel s.d. / noise_sd above this: the data are far larger than the noise
SCALE_RATIO_LOW = 0.01      # ... below this: the data barely move against the noise scale


@dataclass
class Coverage:
    """How much of a (T, L) array is observed."""

    frames: int                  # T
    complete: int                # frames with every channel observed (what the model uses)
    partial: int                 # frames with some but not all channels NaN (skipped by the model)
    empty: int                   # frames with no channel observed
    channel_missing: np.ndarray = field(repr=False)    # (L,) fraction of frames in which each channel is NaN

    @property
    def fraction(self) -> float:
        return self.complete / self.frames if self.frames else 0.0

    def to_dict(self) -> dict:
        return {"frames": int(self.frames), "complete": int(self.complete), "partially_missing": int(self.partial),
                "all_missing": int(self.empty), "fraction": float(self.fraction)}


def coverage(X: np.ndarray) -> Coverage:
    X = np.asarray(X, dtype=float)
    seen = ~np.isnan(X)
    per_frame = seen.sum(axis=1)
    L = X.shape[1]
    missing = 1.0 - seen.mean(axis=0) if X.shape[0] else np.ones(L)
    return Coverage(frames=int(X.shape[0]), complete=int((per_frame == L).sum()),
                    partial=int(((per_frame > 0) & (per_frame < L)).sum()), empty=int((per_frame == 0).sum()),
                    channel_missing=np.asarray(missing, dtype=float))


def _pct(x: float) -> str:
    return f"{100 * x:.0f}%" if x == 0 or x >= 0.01 else f"{100 * x:.2g}%"


def _channel_advice(cov: Coverage, channels) -> str:
    names = list(channels)
    never = [names[j] for j in np.flatnonzero(cov.channel_missing >= 1.0)]
    if never and len(never) == len(names):
        return "; no channel has any value"
    if never:
        shown = ", ".join(never[:8]) + (f", ... ({len(never)} in all)" if len(never) > 8 else "")
        return f"; never observed: {shown} (leave them out with --channels)"
    order = np.argsort(-cov.channel_missing, kind="stable")[:5]
    worst = [f"{names[j]} {_pct(cov.channel_missing[j])}" for j in order if cov.channel_missing[j] > 0]
    return f"; most often missing: {', '.join(worst)}" if worst else ""


def check_observed(source: str, cov_input: Coverage, cov_model: Coverage, channels, decimation: int,
                   min_observed: float = MIN_OBSERVED) -> None:
    """Raise ValueError when the model would see too little observed data (see the module doc)."""
    if cov_model.frames and cov_model.complete and cov_model.fraction >= min_observed:
        return
    text = (f"{source}: too little observed data: {_pct(cov_input.fraction)} of the frames have every channel "
            f"observed ({cov_input.complete} of {cov_input.frames}; a frame with any NaN channel is skipped)")
    if decimation > 1:
        text += (f", {_pct(cov_model.fraction)} of the analysis frames (block means of {decimation}: "
                 f"{cov_model.complete} of {cov_model.frames})")
    if cov_model.complete == 0:
        text += "; nothing to segment"
    else:
        text += f"; at least {_pct(min_observed)} needed (--min-observed F accepts less)"
    raise ValueError(text + _channel_advice(cov_input, channels))


def missing_text(cov_input: Coverage, cov_model: Coverage, decimation: int) -> str | None:
    """'219 of 580 frames partially missing ...', or None when every frame is observed."""
    if cov_input.complete == cov_input.frames:
        return None
    bits = []
    if cov_input.partial:
        bits.append(f"{cov_input.partial} of {cov_input.frames} frames partially missing (some channels NaN)")
    if cov_input.empty:
        bits.append(f"{cov_input.empty} of {cov_input.frames} frames with no channel observed")
    text = ", ".join(bits)
    if decimation > 1:
        lost = cov_model.frames - cov_model.complete
        text += (f"; after block means of {decimation} frames, {lost} of {cov_model.frames} analysis frames still "
                 "lack a channel" + (" and are skipped" if lost else ""))
    else:
        text += "; skipped by the model (a frame with any NaN channel is missing)"
    return text


def _noise_vector(noise_sd, L: int) -> np.ndarray:
    v = np.atleast_1d(np.asarray(noise_sd, dtype=float))
    return np.full(L, float(v[0])) if v.size == 1 else v[:L]


def scale_hint(X: np.ndarray, noise_sd, where: str) -> str | None:
    """A hint when the data's spread is far from the noise scale (``where`` names where noise_sd came from)."""
    X = np.asarray(X, dtype=float)
    if X.size == 0 or not np.isfinite(X).any():
        return None
    with np.errstate(invalid="ignore"), __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("ignore", RuntimeWarning)
        sd = np.nanstd(X, axis=0)
    noise = _noise_vector(noise_sd, X.shape[1])
    ok = np.isfinite(sd) & (noise > 0)
    if not ok.any():
        return None
    ratio = float(np.median(sd[ok] / noise[ok]))
    spread = float(np.median(sd[ok]))
    typical_noise = float(np.median(noise[ok]))
    if ratio > SCALE_RATIO_HIGH:
        return (f"the data's spread (median channel s.d. {spread:.4g}) is {ratio:.3g} times the noise scale "
                f"noise_sd {typical_noise:.4g} ({where}), so small changes are taken for boundaries: are these "
                f"radians? Positions in mm, or angles in degrees, need --noise-sd in the data's units (or scaling "
                f"to metres/radians, or --degrees); calibrated priors (--priors calibrated) choose the scale from "
                f"the data")
    if ratio < SCALE_RATIO_LOW:
        return (f"the data's spread (median channel s.d. {spread:.4g}) is only {ratio:.3g} times the noise scale "
                f"noise_sd {typical_noise:.4g} ({where}): hardly any boundary can be found; give --noise-sd in "
                f"the data's units, or calibrate (--priors calibrated)")
    return None


def calibration_edge_hint(noise_sd, channels, bounds) -> str | None:
    """A hint when a calibrated noise scale lies on the limit of the calibration's search (``bounds``: the
    (low, high) noise_sd the search allows): the data are then far from the scale the search is made for."""
    lo, hi = bounds
    noise = np.atleast_1d(np.asarray(noise_sd, dtype=float))
    names = list(channels) if len(channels) == noise.size else [f"channel {j}" for j in range(noise.size)]
    high = [names[j] for j in np.flatnonzero(noise >= hi / 1.05)]
    low = [names[j] for j in np.flatnonzero(noise <= lo * 1.05)]
    if not high and not low:
        return None
    parts = []
    if high:
        parts.append(f"at the largest noise scale the calibration searches ({hi:g}) for {len(high)} of "
                     f"{noise.size} channels ({', '.join(high[:5])}{' ...' if len(high) > 5 else ''}): the data "
                     "are far larger than joint angles in radians (positions in mm? angles in degrees?); scale "
                     "them (mm -> m, --degrees) or give --priors paper with --noise-sd in the data's units")
    if low:
        parts.append(f"at the smallest noise scale the calibration searches ({lo:g}) for {len(low)} of "
                     f"{noise.size} channels ({', '.join(low[:5])}{' ...' if len(low) > 5 else ''}): the data "
                     "are far smaller than joint angles in radians (or piecewise constant); scale them or give "
                     "--noise-sd in the data's units")
    return "the calibrated noise scale is " + "; and ".join(parts)


def min_observed_type(text: str) -> float:
    """argparse type of --min-observed: a fraction in [0, 1]."""
    import argparse
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0.0 <= value <= 1.0):
        raise argparse.ArgumentTypeError(f"a fraction from 0 to 1, not {text!r}")
    return value
