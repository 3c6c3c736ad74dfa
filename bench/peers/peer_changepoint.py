"""Peer: PyPI `changepoint` (Redpoll; Python bindings of the Rust crate `changepoint`, BOCPD of Adams & MacKay).

Model: `Bocpd(prior=NormalInvWishart(mu, k, df, scale), lam)`: multivariate Gaussian segments with a constant
mean and full covariance, conjugate Normal-inverse-Wishart prior, constant hazard 1/lam. The closest match to
actseg's GaussWishartPoly with order 0: Sigma ~ IW(df = L + 2, scale = (L + 2) s^2 I) is P = Sigma^-1 ~
Wishart(L + 2, I / ((L + 2) s^2)) (actseg's V), and mu | Sigma ~ N(0, Sigma / k) with k = 1 / coef_var (actseg's
B = I / coef_var, A = 0).

Unbounded: it keeps one sufficient statistic per run length since the stream began and updates every one of
them each frame (O(t L^2) a frame, memory O(t L^2)); it only skips evaluating the predictive of the least
probable run lengths once 99.9 % of the mass is seen (its `cdf_threshold`, 1e-3, not settable from Python), and
`step` returns the whole run-length distribution as a Python list (O(t) a frame). No bounded-lag output.
"""
from __future__ import annotations

from importlib.metadata import version as _dist_version

import numpy as np

MODEL = "NIW, const. mean, full cov; every run length kept"


def version() -> str:
    return _dist_version("changepoint")


class Peer:
    bounded = False

    def __init__(self, L, hazard, noise_sd, coef_var, max_run):
        import changepoint as cpt

        df = L + 2
        prior = cpt.NormalInvWishart(np.zeros(L), 1.0 / coef_var, df, df * noise_sd ** 2 * np.eye(L))
        self._bocpd = cpt.Bocpd(prior, 1.0 / hazard)
        self._last = [1.0]

    def prepare(self, X):
        return [np.ascontiguousarray(x) for x in X]

    def step(self, x):
        self._last = self._bocpd.step(x)

    def hypotheses(self) -> int:
        return len(self._last)

    def run_length_posterior(self):
        """P(r_t = k | x_0..x_t) in actseg's convention (r_t = 0: frame t starts a segment). Its entry 0 is the mass
        of a run that has not seen x_t yet (Adams & MacKay's order), so actseg's r_t = k is its entry k + 1."""
        r = np.asarray(self._last, dtype=float)[1:]
        return r / r.sum()

    def check(self):
        r = np.asarray(self._last)
        if not np.all(np.isfinite(r)):
            return False, "run-length distribution not finite"
        return True, ""
