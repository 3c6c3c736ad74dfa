"""The band of the offline computations (the longest segment, Lmax frames), chosen so that it does not decide
the answer, and the check that it did not.

A band makes every exact offline computation O(T * Lmax) instead of O(T^2), but segments longer than Lmax are
then impossible: a cap that the data would exceed cuts a segment and invents a boundary. So:

Prior rule (renewal priors). The smallest Lmax whose prior tail is negligible: the expected number of segments
longer than Lmax among the T frames, (1 + (T - 1) / mean length) * P(length > Lmax), at most
PRIOR_TAIL_TOLERANCE. For a constant hazard h per frame that is (1 + (T - 1) h) (1 - h)^Lmax <= 1e-3, i.e.
about 7 + ln(T h) mean segment lengths.

Binning (the paper's prior). M uniform on 0..M_max gives a single segment of all T frames prior probability
1 / (M_max + 1), so no band shorter than the recording has negligible prior mass: the band is the recording.

Both are bounded by MAX_BAND_CELLS table entries (T * Lmax float64 values: memory, and time, which grows with
T * Lmax, times M_max for binning).

Posterior check (``cap_report``). After a fit: the segments of the MAP segmentation (and of any posterior
samples) that are exactly Lmax frames long, and the posterior expected number of such segments. A segment at
the cap may have been cut; when the band was chosen automatically it is doubled (up to the recording and the
budget) and the fit repeated, and whatever still reaches the cap is reported, never silently kept.
"""
from __future__ import annotations

import math

import numpy as np

from actseg.service.hazards import Hazard, as_hazard
from actseg.service.offline import chain_dp

PRIOR_TAIL_TOLERANCE = 1e-3      # expected number of prior segments longer than the band, whole recording
CAP_TOLERANCE = 1e-3             # posterior expected number of segments at the cap that counts as reaching it
MAX_BAND_CELLS = 1 << 24         # T * Lmax table entries (128 MiB of float64 per table)


def budget_band(T: int, max_cells: int = MAX_BAND_CELLS) -> int:
    """The longest band memory and time allow for T frames (at least 1, at most T)."""
    T = max(1, int(T))
    return int(max(1, min(T, max_cells // T)))


def prior_band(hazard: float | Hazard, T: int, tolerance: float = PRIOR_TAIL_TOLERANCE) -> int:
    """The smallest Lmax (<= T) with (expected number of segments) * P(length > Lmax) <= tolerance under a
    renewal prior with this hazard (per frame)."""
    T = max(1, int(T))
    hz = as_hazard(hazard)
    if hz.is_constant:
        h = float(hz.hazard(np.zeros(1))[0])
        if h >= 1.0:
            return 1
        if h <= 0.0:
            return T
        n_segments = 1.0 + (T - 1) * h
        L = math.ceil(math.log(tolerance / n_segments) / math.log1p(-h))
        return int(min(T, max(1, L)))
    # a general hazard: survival P(length > j) = prod_{r < j} (1 - H[r]); mean length = sum_j P(length > j)
    H = np.clip(np.asarray(hz.hazard(np.arange(T)), dtype=float), 0.0, 1.0)
    with np.errstate(divide="ignore"):
        log_surv = np.cumsum(np.log1p(-H))              # [j-1] = log P(length > j), j = 1..T
    surv = np.exp(log_surv)
    mean_len = 1.0 + float(surv[:-1].sum())
    n_segments = 1.0 + (T - 1) / mean_len
    below = np.nonzero(n_segments * surv <= tolerance)[0]
    return int(below[0] + 1) if below.size else T


def segment_lengths(boundaries, T: int) -> list[tuple[int, int]]:
    """(start, length) of every segment of a segmentation given by its boundary frames."""
    edges = [0, *[int(b) for b in boundaries], int(T)]
    return [(a, b - a) for a, b in zip(edges[:-1], edges[1:])]


def at_cap(boundaries, T: int, Lmax: int) -> list[tuple[int, int]]:
    """The [start, end) frames of the segments that are exactly Lmax frames long (none when Lmax >= T: there
    is no cap then)."""
    if Lmax >= T:
        return []
    return [(a, a + n) for a, n in segment_lengths(boundaries, T) if n >= Lmax]


def expected_at_cap(res) -> float:
    """Posterior expected number of segments exactly ``res.max_segment_len`` frames long (0 without a cap), for
    a RenewalResult or a BinningResult."""
    T, Lmax = res.T, res.max_segment_len
    if Lmax >= T:
        return 0.0

    S = res.table
    if hasattr(res, "forward"):          # renewal: F[c] + S[c, L-1] + (end here and restart, or survive to T)
        c = np.arange(T - Lmax + 1)
        end = c + Lmax
        after = np.where(end < T, res.log_end[Lmax] + res.backward[np.minimum(end, T)], res.log_surv[Lmax])
        with np.errstate(invalid="ignore"):
            lp = res.forward[c] + S[c, Lmax - 1] + after - res.log_evidence
    else:
        lp = chain_dp.binning_segment_logpost_at(S, res.alpha, res.backward, res.log_weight, res.log_evidence,
                                                 Lmax)
    lp = lp[np.isfinite(lp)]
    return float(np.exp(lp).sum()) if lp.size else 0.0


def cap_report(res, dt: float, samples=None, tolerance: float = CAP_TOLERANCE) -> dict | None:
    """What reached the cap of a fit (None if nothing did): the MAP segments and sampled segments of exactly
    Lmax frames, and the posterior expected number of such segments (reported when above ``tolerance``)."""
    T, Lmax = res.T, res.max_segment_len
    if Lmax >= T:
        return None
    map_hits = at_cap(res.map_boundaries, T, Lmax)
    expected = expected_at_cap(res)
    sample_hits = 0
    if samples is not None:
        sample_hits = sum(1 for s in samples if at_cap(s, T, Lmax))
    if not map_hits and sample_hits == 0 and not expected > tolerance:
        return None
    return {"max_segment_len": int(Lmax), "max_segment_s": float(Lmax * dt),
            "map_segments": [[int(a), int(b)] for a, b in map_hits],
            "map_segment_times": [[a * dt, b * dt] for a, b in map_hits],
            "expected_segments_at_cap": expected,
            "samples_at_cap": int(sample_hits), "samples": 0 if samples is None else len(samples)}
