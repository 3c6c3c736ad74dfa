"""A segment-length prior with a minimum and a typical duration: N = min_frames + E, E ~ NegBin(shape, p).

    P(E = e) = C(e + shape - 1, e) p^shape (1 - p)^e,   p = shape / (shape + mean_frames - min_frames)
so E[N] = mean_frames. shape = 1 is a geometric tail after the minimum (a constant hazard from then on);
larger shapes concentrate the lengths around the mean (shape -> infinity: a fixed length).
Hazard by run length r (the running segment holds r + 1 frames): H(r) = P(N = r + 1 | N >= r + 1), 0 below the
minimum. It is tabulated until it has settled to its limit p (relative change < 1e-12, at most 50 means long);
longer runs use the last entry.
"""
from __future__ import annotations


import numpy as np
from scipy.special import betainc, gammaln, xlog1py

# scipy.special, not scipy.stats: importing scipy.stats costs every daemon and command start most of a second.

from .base import Hazard


class NegativeBinomialHazard(Hazard):
    name = "negative_binomial"

    def __init__(self, mean_frames: float, shape: float = 2.0, min_frames: int = 1):
        if not (min_frames >= 1 and mean_frames > min_frames and shape > 0):
            raise ValueError("need min_frames >= 1, mean_frames > min_frames and shape > 0 "
                             f"(got {min_frames}, {mean_frames}, {shape})")
        self.mean_frames = float(mean_frames)
        self.shape = float(shape)
        self.min_frames = int(min_frames)
        self.p = self.shape / (self.shape + self.mean_frames - self.min_frames)
        self._table = self._tabulate()

    @classmethod
    def from_seconds(cls, mean_s: float, dt: float, shape: float = 2.0, min_s: float = 0.0):
        return cls(mean_frames=mean_s / dt, shape=shape, min_frames=max(1, int(round(min_s / dt))))

    def _tabulate(self) -> np.ndarray:
        limit = int(self.min_frames + 50 * self.mean_frames) + 2
        e = np.arange(limit) + 1 - self.min_frames        # extra frames if the segment ends with r + 1 frames
        n, p = self.shape, self.p
        k = np.maximum(e, 0).astype(float)
        with np.errstate(divide="ignore", invalid="ignore"):
            # log P(E = e), and log P(E >= e) = log I_{1-p}(e, n) (the regularised incomplete beta), 0 at e = 0
            log_pmf = gammaln(k + n) - gammaln(n) - gammaln(k + 1) + n * np.log(p) + xlog1py(k, -p)
            log_sf = np.where(k > 0, np.log(betainc(np.maximum(k, 1.0), n, 1.0 - p)), 0.0)
            log_h = log_pmf - log_sf
        h = np.where(e >= 0, np.exp(log_h), 0.0)
        h = np.clip(h, 0.0, 1.0)
        settled = np.nonzero((e > 0) & (np.abs(h - self.p) <= 1e-12 * self.p))[0]
        end = int(settled[0]) + 1 if settled.size else limit
        return h[:end]

    @property
    def table_size(self) -> int:
        return self._table.shape[0]

    def hazard(self, run_length: np.ndarray) -> np.ndarray:
        r = np.minimum(np.asarray(run_length, dtype=np.int64), self.table_size - 1)
        return self._table[r]

    def _settings(self):
        return {"mean_frames": self.mean_frames, "shape": self.shape, "min_frames": self.min_frames}


