"""The human segmentation density: Bayesian binning of observers' key presses (Endres et al. 2011, Fig. 1C).

Input: key presses of several observers (one 0/1 channel per observer trial on the frame grid, see
:func:`actseg.service.evaluation.annotations.presses_to_events`). Model: the engine's ``BernoulliBeta`` (within
a segment every channel-frame entry is an event with the same probability p, p ~ Beta(gamma, delta)) under the
paper's binning prior, fitted exactly by ``actseg.service.offline.BayesianBinning``.

What we derive from the posterior (all per observer trial, in events per second):

* ``rate[t]`` -- the **human segmentation density**: E[p_t | D] / dt, the posterior-mean key-press rate at frame
  t (p_t = the event probability of the segment containing t), averaged over all segmentations exactly
  (``res.predictive_trajectory``).
* ``rate_sd[t]`` -- the **+-1 s.d. band**: the posterior standard deviation of p_t / dt, i.e. sqrt(E[p_t^2|D] -
  E[p_t|D]^2) / dt, exact by the same sum over segments (E[p^2 | segment] = a(a+1) / ((a+b)(a+b+1)) for the
  segment's Beta(a, b) posterior). It is the uncertainty of the rate given all observers' presses -- not the
  spread across observers.
* ``boundary_prob[t]`` -- the plain change-point density of the binning (a burst of presses has two change
  points: where the rate jumps up and where it falls back).

**Human boundaries and the threshold.** A human "boundary event" is a burst of key presses. From one sampled
segmentation (exact sample of the binning posterior) we give each segment its rate (posterior mean of p given
that segmentation, / dt) and call a maximal run of consecutive segments whose rate is >= ``threshold``
(default 2 events/s per observer trial) one burst; each burst contributes ONE human boundary, at its onset
(``anchor="onset"``: the first frame of the run, the sampled change point where the rate crosses the threshold
upwards -- i.e. we keep a sampled boundary only where the density it starts exceeds the threshold and the one
before did not) or at the run's centre (``anchor="centre"``). Change points between sub-threshold segments
(background chatter) and the downward crossings at the end of a burst are dropped. ``threshold=None`` keeps
every sampled change point unchanged.
"""
from __future__ import annotations

import math

import numpy as np

from actseg.service.models import BernoulliBeta
from actseg.service.offline import BayesianBinning

from .annotations import KeyPresses, presses_to_events

ANCHORS = ("onset", "centre")


class HumanSegmentation:
    """Human segmentation density and sampler of human boundaries (seconds); build with :meth:`fit`."""

    def __init__(self, result, events: np.ndarray, dt: float, gamma: float = 1.0, delta: float = 1.0,
                 threshold: float | None = 2.0, anchor: str = "onset"):
        if anchor not in ANCHORS:
            raise ValueError(f"anchor must be one of {ANCHORS}")
        self.result = result
        self.events = np.asarray(events, dtype=float)
        self.dt = float(dt)
        self.gamma = float(gamma)
        self.delta = float(delta)
        self.threshold = threshold
        self.anchor = anchor
        T, L = self.events.shape
        self.T, self.L = T, L
        observed = ~np.isnan(self.events)
        self._K = np.concatenate([[0.0], np.cumsum(np.where(observed, self.events, 0.0).sum(axis=1))])
        self._N = np.concatenate([[0.0], np.cumsum(observed.sum(axis=1))])
        self._rate = None
        self._rate_sd = None

    @classmethod
    def fit(cls, presses, dt: float, T: int, gamma: float = 1.0, delta: float = 1.0,
            max_boundaries: int | None = None, max_segment_s: float | None = 10.0,
            threshold: float | None = 2.0, anchor: str = "onset") -> "HumanSegmentation":
        """Bin key presses (KeyPresses, list of per-trial time lists, or a (T, L) 0/1 array) on a grid of ``dt``.

        ``max_boundaries`` defaults to 4 per second of recording (two bursts of presses per second);
        ``max_segment_s`` bounds segment length for speed (None: exact unbounded binning, O(M T^2)).
        """

        if isinstance(presses, np.ndarray) and presses.ndim == 2:
            events = np.asarray(presses, dtype=float)
        else:
            events = presses_to_events(presses if isinstance(presses, KeyPresses) else list(presses), dt, T)
        T = events.shape[0]
        if max_boundaries is None:
            max_boundaries = int(math.ceil(4.0 * T * dt))
        max_boundaries = max(1, min(int(max_boundaries), T - 1))
        max_len = None if max_segment_s is None else max(1, int(round(max_segment_s / dt)))
        model = BernoulliBeta(dims=events.shape[1], gamma=gamma, delta=delta)
        res = BayesianBinning(model, max_boundaries=max_boundaries, max_segment_len=max_len).fit(events)
        return cls(res, events, dt, gamma, delta, threshold, anchor)

    # ---- densities -------------------------------------------------------------------------------------------
    @property
    def boundary_prob(self) -> np.ndarray:
        return np.asarray(self.result.boundary_prob)

    @property
    def duration(self) -> float:
        return self.T * self.dt

    def _moments(self):
        seg = np.exp(self.result.segment_logpost())  # (T, Lmax) P(frames c..c+j are one segment | D)
        T, Lmax = seg.shape
        m1 = np.zeros(T)
        m2 = np.zeros(T)
        for c in range(T):
            n = min(Lmax, T - c)
            p = seg[c, :n]
            if not np.any(p > 0.0):
                continue
            k = self._K[c + 1:c + n + 1] - self._K[c]
            nn = self._N[c + 1:c + n + 1] - self._N[c]
            a = self.gamma + k
            ab = self.gamma + self.delta + nn
            mean = a / ab
            second = a * (a + 1.0) / (ab * (ab + 1.0))
            # a segment c..c+j covers frames c..c+j: frame c+i gets sum over j >= i
            m1[c:c + n] += np.cumsum((p * mean)[::-1])[::-1]
            m2[c:c + n] += np.cumsum((p * second)[::-1])[::-1]
        return m1, m2

    def _ensure_rates(self):
        if self._rate is None:
            m1, m2 = self._moments()
            self._rate = m1 / self.dt
            self._rate_sd = np.sqrt(np.maximum(m2 - m1 ** 2, 0.0)) / self.dt

    @property
    def rate(self) -> np.ndarray:
        """(T,) posterior-mean key-press rate per observer trial, events/s (the human segmentation density)."""
        self._ensure_rates()
        return self._rate

    @property
    def rate_sd(self) -> np.ndarray:
        """(T,) posterior s.d. of that rate, events/s (the +-1 s.d. band)."""
        self._ensure_rates()
        return self._rate_sd

    # ---- sampled human boundaries ---------------------------------------------------------------------------
    def segment_rates(self, boundaries) -> np.ndarray:
        """Rate (events/s per trial, posterior mean) of each segment of a segmentation given by its boundaries."""
        edges = np.concatenate([[0], np.asarray(boundaries, dtype=np.int64), [self.T]])
        k = self._K[edges[1:]] - self._K[edges[:-1]]
        n = self._N[edges[1:]] - self._N[edges[:-1]]
        return (self.gamma + k) / (self.gamma + self.delta + n) / self.dt

    def boundaries_from_segmentation(self, boundaries) -> np.ndarray:
        """Human boundary frames of one sampled segmentation after thresholding (see the module docstring)."""
        b = np.sort(np.asarray(boundaries, dtype=np.int64))
        b = b[b > 0]
        if self.threshold is None:
            return b
        starts = np.concatenate([[0], b])
        ends = np.concatenate([b, [self.T]])
        above = self.segment_rates(b) >= self.threshold
        rising = above & ~np.concatenate([[False], above[:-1]])  # first segment of each supra-threshold run
        rising[0] = False                                         # a run from frame 0 has no boundary
        run_start = np.flatnonzero(rising)
        if self.anchor == "onset":
            return starts[run_start]
        falling = above & ~np.concatenate([above[1:], [False]])   # last segment of each run
        run_end = np.flatnonzero(falling)
        run_end = run_end[np.searchsorted(run_end, run_start)]    # the end of the run each rising edge opens
        return (starts[run_start] + ends[run_end] - 1) // 2

    def sample_times(self, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        """``n`` independent posterior samples of human boundary times (seconds), thresholded."""
        return [self.boundaries_from_segmentation(s) * self.dt for s in self.result.sample(n, rng)]

    def boundary_density(self, n: int = 2000, rng=None) -> np.ndarray:
        """(T,) density of thresholded human boundaries, events/s, estimated from ``n`` samples."""
        rng = np.random.default_rng(rng)
        counts = np.zeros(self.T)
        for s in self.result.sample(n, rng):
            np.add.at(counts, self.boundaries_from_segmentation(s), 1.0)
        return counts / n / self.dt

    def summary(self) -> dict:
        return {"T": self.T, "dt": self.dt, "channels": self.L, "presses": float(np.nansum(self.events)),
                "threshold": self.threshold, "anchor": self.anchor, "gamma": self.gamma, "delta": self.delta,
                "map_boundaries": [int(b) for b in self.result.map_boundaries],
                "expected_change_points": float(self.boundary_prob.sum())}


def simulate_keypresses(boundary_times, n_trials: int, duration: float, rng, delay: float = 0.3,
                        jitter: float = 0.1, p_press: float = 0.8, false_rate: float = 0.02) -> KeyPresses:
    """Synthetic observers for tests and demos: each trial presses at boundary + delay + N(0, jitter^2) with
    probability ``p_press``, plus Poisson false presses at ``false_rate`` per second."""
    rng = np.random.default_rng(rng)
    bt = np.asarray(boundary_times, dtype=float)
    trials = []
    for _ in range(n_trials):
        hit = bt[rng.random(bt.size) < p_press]
        presses = hit + delay + rng.normal(0.0, jitter, hit.size)
        extra = rng.uniform(0.0, duration, rng.poisson(false_rate * duration))
        t = np.sort(np.concatenate([presses, extra]))
        trials.append(t[(t >= 0) & (t < duration)])
    return KeyPresses(trials=trials, names=[f"sim{k + 1}" for k in range(n_trials)], duration=duration)
