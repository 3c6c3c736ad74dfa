"""A plain numpy implementation of the Gauss-Wishart polynomial model, for the tests.

It keeps W, B_hat and Y as full matrices and uses batched solves and log-determinants (O(L^3) per hypothesis):
slow, but written independently of the compiled rank-one kernel that `GaussWishartPoly` uses, so the tests
can compare the two.
"""
from __future__ import annotations

import numpy as np

from .base import Stats
from .gauss_wishart_poly import GaussWishartPoly
from scipy.special import gammaln


class GaussWishartPolyReference(GaussWishartPoly):
    name = "gauss_wishart_poly_reference"
    filter_block = None   # always the generic (Python-orchestrated) path (and so no lane kernel either)

    def new_stats(self, capacity: int) -> Stats:
        H = int(capacity)
        Vinv = self.nu * np.diag(self.noise_sd ** 2)
        return {"W": np.repeat(Vinv[None], H, 0), "B": np.repeat(self.coef_prec[None], H, 0),
                "Y": np.repeat(self._Y0[None], H, 0), "n": np.zeros(H)}

    def reset(self, stats: Stats, slot: int) -> None:
        stats["W"][slot] = self.nu * np.diag(self.noise_sd ** 2)
        stats["B"][slot] = self.coef_prec
        stats["Y"][slot] = self._Y0
        stats["n"][slot] = 0.0

    def copy_slot(self, stats: Stats, src: int, dst: int) -> None:
        for a in stats.values():
            a[dst] = a[src]

    def grow_stats(self, stats: Stats, capacity: int) -> Stats:
        fresh = self.new_stats(capacity)
        old = stats["n"].shape[0]
        for k, a in stats.items():
            fresh[k][:old] = a
        return fresh

    def step(self, stats, n, frames, rel, out):
        L, S = self.dims, self.S
        X = np.broadcast_to(frames, (n, L)) if frames.ndim == 1 else frames[:n]
        obs = ~np.isnan(X[:, 0])
        tau = (rel[:n, None] * self.dt) ** np.arange(S)[None, :]           # n x S
        W, B, Y, N = stats["W"][:n], stats["B"][:n], stats["Y"][:n], stats["n"][:n]
        g = np.linalg.solve(B, tau[..., None])[..., 0]
        c = 1.0 + np.einsum("hs,hs->h", tau, g)
        e = np.where(obs[:, None], X, 0.0) - np.einsum("hsl,hs->hl", Y, g)
        quad = np.einsum("hl,hl->h", e, np.linalg.solve(W, e[..., None])[..., 0])
        nh = self.nu + N
        dof = nh - L + 1
        logdet = np.linalg.slogdet(W)[1]
        # multivariate Student-t with dof, location Y^T g, shape c W / dof
        lp = (gammaln((dof + L) / 2) - gammaln(dof / 2) - L / 2 * np.log(dof * np.pi)
              - 0.5 * (L * np.log(c / dof) + logdet) - (dof + L) / 2 * np.log1p(quad / c))
        out[:n] = np.where(obs, lp, 0.0)
        o = obs[:, None, None]
        W += np.where(o, e[:, :, None] * e[:, None, :] / c[:, None, None], 0.0)
        B += np.where(o, tau[:, :, None] * tau[:, None, :], 0.0)
        Y += np.where(o, tau[:, :, None] * np.where(obs[:, None], X, 0.0)[:, None, :], 0.0)
        N += obs
