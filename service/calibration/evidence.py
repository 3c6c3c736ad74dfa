"""The objective of calibration: the exact log evidence log p(x_0..x_{T-1} | settings) under the renewal prior.

Why this evidence. Three exact evidences exist in the engine: the online filter's running log evidence
(max_hypotheses=None), the renewal smoother's and Bayesian binning's. The first two are the same number (the
online engine's prior *is* the renewal prior; tests/service/offline/ checks it), but the smoother gets it from
a banded table (segments of at most `max_segment_len` frames) in O(T * Lmax) segment updates plus a linear
DP, where the exact online filter keeps every hypothesis, O(T^2). Binning's evidence integrates over the
number of boundaries with a uniform prior and costs M_max times more; it is also not the prior the online
service runs. So calibration maximises the renewal smoother's log evidence: the settings it picks are tuned
for the very filter a stream will run. With the band it is log p(D, no segment longer than max_segment_len),
which is what the banded offline commands compute too.

One evaluation builds the (T, Lmax) segment table (`GaussWishartPoly.segment_loglik_table`, the engine's own
compiled rank-one recursion) and runs the forward pass; at 30 Hz a 40 s, 8-channel recording with 4 s
segments takes ~20 ms (order 3, one 2.6 GHz core). Results are cached by their rounded settings.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from actseg.service.hazards import ConstantHazard
from actseg.service.models import GaussWishartPoly
from actseg.service.offline.chain_dp import renewal_forward
from actseg.service.offline.renewal import length_prior_tables


def coefficient_precision(order: int, coef_var: float, velocity_prec: float = 1.0) -> np.ndarray:
    """The S x S prior precision B of the polynomial coefficients: I / coef_var (the paper's), with the linear
    (velocity) coefficient's precision multiplied by `velocity_prec` (the zero-velocity prior: > 1 pulls the
    velocity at the start of a segment, t = 0, toward zero)."""
    S = int(order) + 1
    d = np.full(S, 1.0 / float(coef_var))
    if S > 1:
        d[1] *= float(velocity_prec)
    return np.diag(d)


def make_model(dims: int, dt: float, order: int, noise_sd, coef_var: float, nu: float | None = None,
               velocity_prec: float = 1.0) -> GaussWishartPoly:
    """GaussWishartPoly from calibration settings (coef_prec only when the zero-velocity prior is on, so that a
    paper-style model stays exactly the engine's default construction)."""
    prec = None if velocity_prec == 1.0 else coefficient_precision(order, coef_var, velocity_prec)
    return GaussWishartPoly(dims=dims, order=order, dt=dt, coef_var=coef_var, nu=nu, noise_sd=noise_sd,
                            coef_prec=prec)


@dataclass
class RenewalEvidence:
    """``ev(order, noise_sd, coef_var, hazard) -> log p(X)`` under the renewal prior, banded at max_segment_len.

    ``noise_sd``: a scalar or one value per channel. ``hazard``: per frame. Every call is counted
    (``evaluations``) and cached.
    """
    X: np.ndarray
    dt: float
    max_segment_len: int
    nu: float | None = None
    velocity_prec: float = 1.0
    evaluations: int = 0
    _cache: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.X = np.ascontiguousarray(self.X, dtype=np.float64)
        self.max_segment_len = int(max(1, min(self.max_segment_len, self.X.shape[0])))
        self.n_observed = int((~np.isnan(self.X).any(axis=1)).sum())
        self._prior_tables: dict = {}
        self._models: dict = {}

    @property
    def dims(self) -> int:
        return self.X.shape[1]

    def model(self, order: int, noise_sd, coef_var: float) -> GaussWishartPoly:
        return make_model(self.dims, self.dt, order, noise_sd, coef_var, self.nu, self.velocity_prec)

    def __call__(self, order: int, noise_sd, coef_var: float, hazard: float) -> float:
        """log p(X | order, noise_sd, coef_var, hazard), exactly.

        The noise scales enter by rescaling the data, not the model: with D = diag(1 / noise_sd), y = D x has
        precision D^-1 P D^-1 ~ Wishart(nu, D^-1 V D^-1) = Wishart(nu, I / nu) (noise_sd 1), coefficients D a with
        the same prior structure B^-1 (x) (D P^-1 D), so p_x(X) = p_y(X D) |D|^N over the N observed frames. One
        model per (order, coef_var) then serves every noise setting (building a model is not free), and the
        Jacobian is the same for every segmentation, so posteriors are untouched."""
        sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), (self.dims,))
        key = (int(order), tuple(np.round(np.log(sd), 9)), round(math.log(coef_var), 9), round(hazard, 12))
        if key in self._cache:
            return self._cache[key]
        self.evaluations += 1
        mkey = (int(order), float(coef_var))
        if mkey not in self._models:
            self._models[mkey] = self.model(order, 1.0, coef_var)
        S = self._models[mkey].segment_loglik_table(self.X / sd, self.max_segment_len)
        S[np.isnan(S)] = -np.inf
        log_end, log_surv = self._tables(hazard)
        F = renewal_forward(np.ascontiguousarray(S), log_end, log_surv)[0]
        value = float(F[-1]) - self.n_observed * float(np.sum(np.log(sd)))
        if not math.isfinite(value):
            value = -math.inf
        self._cache[key] = value
        return value

    def _tables(self, hazard: float):
        key = round(hazard, 12)
        if key not in self._prior_tables:
            self._prior_tables[key] = length_prior_tables(ConstantHazard(hazard), self.max_segment_len)
        return self._prior_tables[key]
