"""Type-II maximum likelihood for the movement-level model: the prior scales that maximise the exact evidence.

    res = calibrate_movements(X, dt)            # X (T, L) joint angles, dt seconds per frame
    res.profile                                 # a Profile: order, noise_sd per channel, coef_var, ...
    res.surface                                 # the coarse evidence grid, res.refined: per-order optima

What is tuned: the Wishart noise scale of every channel (noise_sd, V = diag(1/(nu sd^2))), the coefficient
variance coef_var (B = I / coef_var), and the polynomial order, all by the renewal prior's log evidence
(actseg.service.calibration.evidence, which explains why that evidence); optionally the hazard too.

How, within a bounded number of evaluations (each one segment table + one forward pass):
1. coarse log grid, per candidate order: one noise scale shared by all channels x coef_var
   (NOISE_GRID x COEF_VAR_GRID, half-decade / decade steps: 7 x 6 = 42 evaluations per order), extended by a
   step past any edge that holds an order's maximum;
2. local refinement of the `refine_orders` best orders from their best grid point: L-BFGS-B on
   (log noise_sd per channel, log coef_var[, logit hazard]) with finite-difference gradients, box-bounded,
   at most `max_refine_evals` evaluations each;
3. the order with the highest refined evidence wins (ties in favour of the lower order);
4. the band check: the evidence is banded at Lmax frames (segments longer are impossible), so the band must not
   decide the answer. Lmax starts at the shortest band whose prior tail at the search's hazard is negligible
   (actseg.service.offline.band.prior_band; max_segment_s fixes it instead); then the renewal fit at every
   order's optimum is checked for segments at the cap (band.cap_report), and if any reaches it the band is
   doubled (up to the recording and band.MAX_BAND_CELLS) and the search repeated. The result's
   ``extra["band"]`` (and the profile's [evidence] band table) says what was chosen and what reached it.
The evidence is smooth and unimodal along every axis we have looked at on real data (the printed surface
shows it), so the grid's half-decade cell plus a local optimiser is enough; the grid also stops the optimiser
from starting on the flat far side of a scale.

Speed: a full calibration of orders 0..4 is ~210 grid + 2 x <=150 refinement evaluations (~450-550 in all);
the cost per evaluation is proportional to T * Lmax: `analysis_fps`
decimates first (see profile.py for why the profile then belongs to that rate), `max_seconds` calibrates on the
first part only.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from actseg.service.offline.band import budget_band, cap_report, expected_at_cap, prior_band
from actseg.service.offline.renewal import RenewalSmoother
from actseg.service.online.decimation import block_means, decimation_for

from .evidence import RenewalEvidence
from .profile import Profile

DEFAULT_ORDERS = (0, 1, 2, 3, 4)
NOISE_GRID = tuple(float(v) for v in np.round(10.0 ** np.arange(-3.0, 0.01, 0.5), 6))   # 0.001 .. 1 rad
COEF_VAR_GRID = (10.0, 1e2, 1e3, 1e4, 1e5, 1e6)
LOG_SD_BOUNDS = (math.log(1e-5), math.log(10.0))
LOG_CV_BOUNDS = (math.log(1e-2), math.log(1e9))
MOVEMENT_MEAN_SEGMENT_S = 1.0     # the hazard the movement evidence is computed under (dt / 1 s per frame)


@dataclass
class OrderFit:
    order: int
    noise_sd: np.ndarray
    coef_var: float
    hazard: float
    log_evidence: float
    grid_log_evidence: float
    evaluations: int
    refined: bool

    def to_dict(self) -> dict:
        return {"order": self.order, "noise_sd": [float(v) for v in self.noise_sd], "coef_var": float(self.coef_var),
                "hazard": float(self.hazard), "log_evidence": float(self.log_evidence),
                "grid_log_evidence": float(self.grid_log_evidence), "evaluations": int(self.evaluations),
                "refined": bool(self.refined)}


@dataclass
class CalibrationResult:
    profile: Profile
    fits: list[OrderFit]                    # one per candidate order
    surface: dict                           # orders, noise_grid, coef_var_grid, log_evidence[o][i][j]
    evaluations: int
    seconds: float
    T: int
    dt: float
    decimation: int = 1
    extra: dict = field(default_factory=dict)

    @property
    def best(self) -> OrderFit:
        return max(self.fits, key=lambda f: (f.log_evidence, -f.order))

    def evidence_dict(self) -> dict:
        """The evidence surface and per-order optima, as stored in the profile's [evidence] table."""
        return {"objective": "renewal log evidence (banded), nats", "T": self.T, "dt": self.dt,
                "orders": [f.order for f in self.fits],
                "order_log_evidence": [f.log_evidence for f in self.fits],
                "order_grid_log_evidence": [f.grid_log_evidence for f in self.fits],
                "order_coef_var": [f.coef_var for f in self.fits],
                "order_noise_sd": [[float(v) for v in f.noise_sd] for f in self.fits],
                "grid": self.surface, **self.extra}


def decimate(X: np.ndarray, dt: float, analysis_fps: float | None) -> tuple[np.ndarray, float, int]:
    """NaN-aware block means of k frames, k = round(fps / analysis_fps) (>= 1), the same decimation a live
    stream's analysis rate uses (actseg.service.online.decimation), so that a profile calibrated offline
    belongs to the frames a live stream analyses."""
    k = decimation_for(dt, analysis_fps)
    return block_means(X, k), dt * k, k


def calibrate_movements(X: np.ndarray, dt: float, *, orders=DEFAULT_ORDERS, mean_segment_s: float = MOVEMENT_MEAN_SEGMENT_S,
                        max_segment_s: float | None = None, fit_hazard: bool = False,
                        per_channel: bool = True, refine_orders: int = 2, max_refine_evals: int = 150,
                        noise_grid=NOISE_GRID, coef_var_grid=COEF_VAR_GRID, nu: float | None = None,
                        velocity_prec: float = 1.0, channels=(), progress=lambda text: None) -> CalibrationResult:
    """Evidence-maximising movement-level settings for X (T, L) at frame interval dt (see the module doc)."""
    X = np.asarray(X, dtype=float)
    T, L = X.shape
    if T < 2:
        raise ValueError("calibration needs at least 2 frames")
    t0 = time.perf_counter()
    h0 = min(0.5, dt / mean_segment_s)
    orders = sorted({int(o) for o in orders})
    if max_segment_s is not None:
        Lmax = max(1, min(T, int(round(max_segment_s / dt))))
        band = {"chosen_by": "option", "start_frames": Lmax}
    else:
        Lmax = min(prior_band(h0, T), budget_band(T))
        band = {"chosen_by": "prior tail", "start_frames": Lmax}
    evaluations = 0
    while True:
        res = _calibrate_banded(X, dt, Lmax, h0, orders=orders, fit_hazard=fit_hazard, per_channel=per_channel,
                                refine_orders=refine_orders, max_refine_evals=max_refine_evals,
                                noise_grid=noise_grid, coef_var_grid=coef_var_grid, nu=nu,
                                velocity_prec=velocity_prec, progress=progress)
        evaluations += res.evaluations
        check = evidence_band_check(res.extra.pop("_ev"), res.fits, res.best)
        if band["chosen_by"] == "option" or not check["reached"] or Lmax >= budget_band(T):
            break
        Lmax = min(budget_band(T), 2 * Lmax)     # the data reach the band: it must not decide the answer
        progress(f"evidence band reached: recalibrating with segments up to {Lmax} frames")
    best = res.best
    band.update(frames=int(Lmax), s=float(Lmax * dt), limit_frames=int(budget_band(T)), **check)
    res.extra["band"] = band
    res.evaluations = evaluations
    res.seconds = time.perf_counter() - t0
    res.profile = Profile(granularity="movements", order=best.order, noise_sd=[float(v) for v in best.noise_sd],
                          coef_var=float(best.coef_var), nu=nu, velocity_prec=float(velocity_prec), fps=1.0 / dt,
                          mean_segment_s=float(dt / best.hazard), max_segment_s=float(Lmax * dt),
                          channels=list(channels))
    return res


def evidence_band_check(ev: RenewalEvidence, fits, best: OrderFit) -> dict:
    """Does the band decide the answer? The renewal fit at each order's optimum: a MAP segment of exactly Lmax
    frames, or a posterior expectation of such segments above band.CAP_TOLERANCE (band.cap_report), at any
    order's optimum (a capped order could otherwise lose to an uncapped one). Reported for the chosen one."""

    reached, out = [], {}
    for fit in fits:
        model = ev.model(fit.order, np.asarray(fit.noise_sd, dtype=float), fit.coef_var)
        res = RenewalSmoother(model, hazard=fit.hazard, max_segment_len=ev.max_segment_len).fit(ev.X)
        cap = cap_report(res, ev.dt)
        if cap is not None:
            reached.append(fit.order)
        if fit is best:
            out = {"expected_segments_at_cap": expected_at_cap(res),
                   "map_segments_at_cap": [] if cap is None else cap["map_segments"]}
    return {"reached": bool(reached), "orders_at_cap": reached, **out}


def _calibrate_banded(X, dt, Lmax, h0, *, orders, fit_hazard, per_channel, refine_orders, max_refine_evals,
                      noise_grid, coef_var_grid, nu, velocity_prec, progress) -> CalibrationResult:
    """The search of the module doc with the evidence banded at Lmax frames."""
    T, L = X.shape
    ev = RenewalEvidence(X, dt, max_segment_len=Lmax, nu=nu, velocity_prec=velocity_prec)
    noise_grid, coef_var_grid, grid = _grid(ev, orders, list(noise_grid), list(coef_var_grid), h0, progress)
    fits = []
    for a, order in enumerate(orders):
        i, j = np.unravel_index(np.argmax(grid[a]), grid[a].shape)
        fits.append(OrderFit(order, np.full(L, noise_grid[i]), float(coef_var_grid[j]), h0, float(grid[a, i, j]),
                             float(grid[a, i, j]), 0, False))
    ranked = sorted(range(len(orders)), key=lambda a: -fits[a].grid_log_evidence)[:max(0, refine_orders)]
    for a in ranked:
        progress(f"refining order {orders[a]}")
        fits[a] = _refine(ev, fits[a], fit_hazard, per_channel, max_refine_evals, T)
    surface = {"orders": orders, "noise_grid": list(noise_grid), "coef_var_grid": list(coef_var_grid),
               "hazard": h0, "log_evidence": grid.tolist()}
    return CalibrationResult(None, fits, surface, ev.evaluations, 0.0, T, dt, extra={"_ev": ev})


def _grid(ev, orders, noise_grid, cv_grid, h0, progress, max_extensions: int = 6):
    """The coarse grid, extended by one step (the neighbouring grid spacing, in log scale) past any edge that
    holds an order's maximum, so that the refinement never starts against the grid's wall: e.g. at 120 Hz the
    noise optimum (~0.0008 rad on CMU arms) lies below the default grid's 0.001."""
    lo_sd, hi_sd = (math.exp(b) for b in LOG_SD_BOUNDS)
    lo_cv, hi_cv = (math.exp(b) for b in LOG_CV_BOUNDS)
    for _ in range(max_extensions + 1):
        grid = np.array([[[ev(o, sd, cv, h0) for cv in cv_grid] for sd in noise_grid] for o in orders])
        grew = False
        for a in range(len(orders)):
            i, j = np.unravel_index(np.argmax(grid[a]), grid[a].shape)
            if i == 0 and len(noise_grid) > 1 and noise_grid[0] ** 2 / noise_grid[1] >= lo_sd:
                noise_grid.insert(0, noise_grid[0] ** 2 / noise_grid[1]); grew = True
            elif i == len(noise_grid) - 1 and len(noise_grid) > 1 and noise_grid[-1] ** 2 / noise_grid[-2] <= hi_sd:
                noise_grid.append(noise_grid[-1] ** 2 / noise_grid[-2]); grew = True
            if j == 0 and len(cv_grid) > 1 and cv_grid[0] ** 2 / cv_grid[1] >= lo_cv:
                cv_grid.insert(0, cv_grid[0] ** 2 / cv_grid[1]); grew = True
            elif j == len(cv_grid) - 1 and len(cv_grid) > 1 and cv_grid[-1] ** 2 / cv_grid[-2] <= hi_cv:
                cv_grid.append(cv_grid[-1] ** 2 / cv_grid[-2]); grew = True
            if grew:
                break
        if not grew:
            break
        progress(f"evidence grid: extending to noise {noise_grid[0]:.2g}..{noise_grid[-1]:.2g}, "
                 f"coef_var {cv_grid[0]:.2g}..{cv_grid[-1]:.2g}")
    return noise_grid, cv_grid, grid


def _refine(ev: RenewalEvidence, fit: OrderFit, fit_hazard: bool, per_channel: bool, max_evals: int,
            T: int) -> OrderFit:
    L = ev.dims
    n_sd = L if per_channel else 1
    before = ev.evaluations

    def unpack(z):
        sd = np.exp(z[:n_sd]) if per_channel else np.full(L, math.exp(z[0]))
        cv = math.exp(z[n_sd])
        h = 1.0 / (1.0 + math.exp(-z[n_sd + 1])) if fit_hazard else fit.hazard
        return sd, cv, h

    def objective(z):
        sd, cv, h = unpack(z)
        value = ev(fit.order, sd, cv, h)
        return 1e30 if not math.isfinite(value) else -value / T      # per frame: well-scaled for L-BFGS-B

    z0 = list(np.log(fit.noise_sd[:n_sd])) + [math.log(fit.coef_var)]
    bounds = [LOG_SD_BOUNDS] * n_sd + [LOG_CV_BOUNDS]
    if fit_hazard:
        z0.append(math.log(fit.hazard / (1 - fit.hazard)))
        bounds.append((math.log(1e-4), math.log(1.0)))           # hazard in (1e-4, 0.5)
    res = minimize(objective, np.array(z0), method="L-BFGS-B", bounds=bounds,
                   # L-BFGS-B checks maxfun between iterations (a gradient costs len(z0) + 1 evaluations)
                   options={"maxfun": max(1, int(max_evals) - len(z0) - 1), "eps": 1e-4, "ftol": 1e-10,
                            "gtol": 1e-7})
    sd, cv, h = unpack(res.x)
    value = ev(fit.order, sd, cv, h)
    if not value >= fit.log_evidence:          # never worse than the grid point
        return OrderFit(fit.order, fit.noise_sd, fit.coef_var, fit.hazard, fit.log_evidence, fit.grid_log_evidence,
                        ev.evaluations - before, True)
    return OrderFit(fit.order, sd, cv, h, value, fit.grid_log_evidence, ev.evaluations - before, True)
