"""Peer: PyPI `multivariate-bocd` (torch; `BOCD` + `MultivariateGaussianWishartModel`).

Model as implemented (mbocd.py 0.1.0): a multivariate *Gaussian* predictive per run length whose precision is the
Wishart-style matrix T_n = T0 + scatter + ... (no Student-t, the scatter is added to the precision), constant
mean, full covariance, constant hazard. The closest settings to actseg's order-0 model: mu0 = 0,
kappa0 = 1 / coef_var, nu0 = L + 2, T0 = I / s^2 (actseg's E[P]).

Not a filter over all run lengths: whenever P(r_t = 0) exceeds P(longest run) it declares a change point and
resets to one hypothesis (a hard MAP decision), so the number of hypotheses is the frames since its last
declared change. Unbounded memory all the same: it keeps every frame and every past run-length vector, and
re-computes the run's scatter matrix from the stored frames each frame (O(n L^2)), plus one slogdet per
hypothesis (O(n L^3)). float64.
"""
from __future__ import annotations

from importlib.metadata import version as _dist_version

MODEL = "Gaussian plug-in, const. mean, full cov; hard reset at MAP change"


def version() -> str:
    return _dist_version("multivariate-bocd")


class Peer:
    bounded = False

    def __init__(self, L, hazard, noise_sd, coef_var, max_run):
        import torch

        torch.set_num_threads(1)
        from multivariate_bocd import BOCD, MultivariateGaussianWishartModel

        self._torch = torch
        model = MultivariateGaussianWishartModel(
            mu0=torch.zeros(L, dtype=torch.float64), kappa0=1.0 / coef_var, nu0=float(L + 2),
            T0=torch.eye(L, dtype=torch.float64) / noise_sd ** 2, dtype=torch.float64)
        self._det = BOCD(model, hazard)
        self._last = None

    def prepare(self, X):
        t = self._torch.as_tensor(X, dtype=self._torch.float64)
        return [t[i] for i in range(t.shape[0])]

    def step(self, x):
        self._last = self._det.add_observation(x)

    def hypotheses(self) -> int:
        log_r = self._det._log_R[-1]       # the current run-length vector (no public accessor)
        return int(log_r.numel())

    def run_length_posterior(self):
        """Not comparable: after each hard reset its vector covers only the runs since that reset."""
        return None

    def check(self):
        if self._last is None:
            return True, ""
        if not bool(self._torch.isfinite(self._last.cp_prob)):
            return False, "change-point probability not finite"
        return True, ""
