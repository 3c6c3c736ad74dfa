"""Peer: PyPI `bayesian-changepoint` (torch; `OnlineChangepointDetector` + `MultivariateT`, Adams & MacKay).

Model: multivariate Student-t predictive of a Normal-Wishart prior (constant mean, full covariance), constant
hazard. Matched to actseg's GaussWishartPoly with order 0: dof = L + 2, Wishart scale W = I / ((L + 2) s^2)
(actseg's V, E[P] = I / s^2), kappa = 1 / coef_var, mu = 0.

Bounded by run length, not by probability: `max_run_length = H - 1` keeps run lengths 0..H-1 (H hypotheses) and
drops the longer ones, whatever their probability (actseg keeps the H most probable). Per frame it re-factors
every hypothesis' L x L scale (batched Cholesky, O(H L^3)) instead of a rank-one update, in float32, and the
recursion runs in linear space (exp of the log predictive), which can overflow or underflow for many channels or
small noise; the adapter reports a non-finite posterior. Output: the run-length posterior only (P(r_t = d), no
bounded-lag smoothing). One torch thread.
"""
from __future__ import annotations

from functools import partial
from importlib.metadata import version as _dist_version

MODEL = "NW Student-t, const. mean, full cov, float32; run length < H"


def version() -> str:
    return _dist_version("bayesian-changepoint")


class Peer:
    bounded = True

    def __init__(self, L, hazard, noise_sd, coef_var, max_run):
        import torch

        torch.set_num_threads(1)
        from bayesian_changepoint_detection import MultivariateT, OnlineChangepointDetector, constant_hazard

        self._torch = torch
        dof = L + 2
        lik = MultivariateT(dims=L, dof=dof, kappa=1.0 / coef_var, mu=torch.zeros(L, dtype=torch.float32),
                            scale=torch.eye(L, dtype=torch.float32) / (dof * noise_sd ** 2), device="cpu")
        self._det = OnlineChangepointDetector(partial(constant_hazard, 1.0 / hazard), lik,
                                              max_run_length=int(max_run) - 1, device="cpu")
        self._bad_at = None
        self._t = 0

    def prepare(self, X):
        t = self._torch.as_tensor(X, dtype=self._torch.float32)
        return [t[i] for i in range(t.shape[0])]

    def step(self, x):
        post = self._det.update(x)
        self._t += 1
        if self._bad_at is None and not bool(self._torch.isfinite(post).all()):
            self._bad_at = self._t

    def hypotheses(self) -> int:
        return int(self._det.run_length_posterior.numel())

    def run_length_posterior(self):
        """P(r_t = k | x_0..x_t) in actseg's convention: its entry k + 1 (entry 0 is the run not yet started)."""
        r = self._det.run_length_posterior.double().numpy()[1:]
        return r / r.sum()

    def check(self):
        if self._bad_at is not None:
            return False, f"posterior not finite from frame {self._bad_at} (float32 linear-space densities)"
        post = self._det.run_length_posterior
        if float(post.sum()) == 0.0:
            return False, "posterior all zero (float32 linear-space densities underflowed)"
        return True, ""
