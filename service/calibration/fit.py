"""`calibrate(X, dt, granularity=...)`: a Profile for a recording, with its evidence surface and provenance.

movements   type-II maximum likelihood (search.calibrate_movements): noise scale per channel, coef_var and the
            order by the renewal prior's exact log evidence.
activities  the data-scaled recipe (granularity.activities_profile); the evidence of a few noise factors is
            reported next to it for information (it keeps rising towards small factors, i.e. towards the
            movement level, which is why this level is not chosen by evidence).

analysis_fps (default 30): the recording is decimated to about this rate first (every k-th frame), for speed
(the cost is T * Lmax per evaluation, 16x less at 30 Hz than at 120 Hz) and because a profile belongs to one
rate (profile.py explains why). None or 0 keeps the input's rate. max_seconds: calibrate on the first part only.
"""
from __future__ import annotations

import datetime as _dt
import math
import time

import numpy as np

from actseg.service.offline.band import budget_band, prior_band

from .evidence import RenewalEvidence
from .granularity import ACTIVITY_COEF_VAR, ACTIVITY_ORDER, activities_profile, data_scale
from .profile import GRANULARITIES
from .search import DEFAULT_ORDERS, CalibrationResult, OrderFit, calibrate_movements, decimate

DEFAULT_ANALYSIS_FPS = 30.0
ACTIVITY_REPORT_FACTORS = (0.1, 0.2, 0.5, 1.0, 2.0)


def calibrate(X: np.ndarray, dt: float, *, granularity: str = "movements",
              analysis_fps: float | None = DEFAULT_ANALYSIS_FPS, max_seconds: float | None = None,
              orders=DEFAULT_ORDERS, fit_hazard: bool = False, velocity_prec: float = 1.0, nu: float | None = None,
              refine_orders: int = 2, max_refine_evals: int = 150, channels=(), source: str | None = None,
              progress=lambda text: None, **search_options) -> CalibrationResult:
    """A Profile for X (T, L) at frame interval dt; ``search_options`` go to ``calibrate_movements``
    (max_segment_s, mean_segment_s, noise_grid, coef_var_grid, per_channel)."""
    if granularity not in GRANULARITIES:
        raise ValueError(f"granularity must be one of {', '.join(GRANULARITIES)}, not {granularity!r}")
    X = np.asarray(X, dtype=float)
    if X.ndim != 2 or X.shape[0] < 2 or X.shape[1] < 1:
        raise ValueError(f"need frames of shape (T >= 2, L >= 1), got {X.shape}")
    if max_seconds is not None:
        X = X[:max(2, int(round(max_seconds / dt)))]
    Xa, dta, k = decimate(X, dt, analysis_fps)
    if Xa.shape[0] < 2:
        raise ValueError("too few frames after decimation")
    if not np.isfinite(Xa).any(axis=1).any():
        raise ValueError("no observed frames")
    t0 = time.perf_counter()
    if granularity == "movements":
        res = calibrate_movements(Xa, dta, orders=orders, fit_hazard=fit_hazard, velocity_prec=velocity_prec, nu=nu,
                                  refine_orders=refine_orders, max_refine_evals=max_refine_evals,
                                  channels=channels, progress=progress, **search_options)
    else:
        res = _calibrate_activities(Xa, dta, nu=nu, channels=channels, progress=progress)
    res.decimation = k
    res.seconds = time.perf_counter() - t0
    prof = res.profile
    prof.provenance = {
        "input": source, "created": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
        "input_fps": 1.0 / dt, "analysis_fps": 1.0 / dta, "decimation": k, "frames": int(Xa.shape[0]),
        "seconds_of_data": float(Xa.shape[0] * dta), "log_evidence": float(res.best.log_evidence),
        "evaluations": int(res.evaluations), "calibration_s": round(float(res.seconds), 3),
        "method": ("type-II maximum likelihood: renewal-prior log evidence (exact, banded at max_segment_s)"
                   if granularity == "movements" else
                   "recipe: order 0, noise_sd = factor x per-channel s.d. of the data"),
    }
    prof.evidence = res.evidence_dict()
    return res


def _calibrate_activities(X, dt, *, nu, channels, progress) -> CalibrationResult:

    prof = activities_profile(X, dt, nu=nu, channels=channels)
    progress("activity level: evidence of the noise factors (for information)")
    T = X.shape[0]
    Lmax = min(prior_band(prof.hazard(dt), T), budget_band(T))      # see actseg.service.offline.band
    prof.max_segment_s = float(Lmax * dt)
    ev = RenewalEvidence(X, dt, max_segment_len=Lmax, nu=nu)
    scale = data_scale(X)
    h = prof.hazard(dt)
    values = [ev(ACTIVITY_ORDER, f * scale, ACTIVITY_COEF_VAR, h) for f in ACTIVITY_REPORT_FACTORS]
    chosen = ev(ACTIVITY_ORDER, np.asarray(prof.noise_sd), ACTIVITY_COEF_VAR, h)
    fit = OrderFit(ACTIVITY_ORDER, np.asarray(prof.noise_sd), ACTIVITY_COEF_VAR, h, chosen, chosen, ev.evaluations,
                   False)
    surface = {"noise_factors": list(ACTIVITY_REPORT_FACTORS), "data_sd": [float(v) for v in scale],
               "log_evidence": values, "hazard": h}
    return CalibrationResult(prof, [fit], surface, ev.evaluations, 0.0, X.shape[0], dt,
                             extra={"band": {"chosen_by": "prior tail", "start_frames": int(Lmax), "frames": int(Lmax),
                                             "s": float(Lmax * dt), "limit_frames": int(budget_band(T))}})


def summary_rows(res: CalibrationResult) -> list[dict]:
    """Per-order optima as table rows (the best order first marked)."""
    best = res.best
    return [{"order": f.order, "log_evidence": f.log_evidence, "grid_log_evidence": f.grid_log_evidence,
             "noise_sd": [float(v) for v in f.noise_sd], "coef_var": f.coef_var,
             "mean_segment_s": res.dt / f.hazard if f.hazard > 0 else math.inf, "refined": f.refined,
             "evaluations": f.evaluations, "best": f is best} for f in res.fits]
