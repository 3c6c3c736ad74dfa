"""Expected hit rate and false positives per second when machine and/or human boundaries are posteriors.

Both sides of the paper's comparison are densities (a machine posterior over segmentations, a human
segmentation density from key presses), and the hit/miss/false-positive counts are not linear in either, so
expectations are taken by sampling: draw a machine segmentation and a human segmentation (independently, each
from its own posterior), match them (:mod:`.matching`), repeat. Per joint sample i we record

    hit rate_i = hits_i / (hits_i + misses_i)      FP/s_i = false positives_i / duration

and report their means with standard errors s.d. / sqrt(n). Sampling continues in batches until both standard
errors are <= ``tol`` (default 1e-3, as in the paper), with at least ``min_samples`` and at most
``max_samples`` joint samples (the cap; ``converged`` says whether the target was met). Samples whose human
segmentation has no boundary have no hit rate: they count for FP/s but not for the hit-rate mean (reported as
``n_no_human``). A side given as a fixed array of times is simply reused for every sample; if both are fixed the
result is the exact point-set score (n = 1, standard errors 0).

A *source* is either an array of boundary times (seconds) or any object with
``sample_times(n, rng) -> list of arrays of times``: :class:`PosteriorBoundaries` wraps an offline result
(``BayesianBinning(...).fit(X)`` or ``RenewalSmoother(...).fit(X)``, which sample boundary *frames*), and
:class:`actseg.service.evaluation.human.HumanSegmentation` samples (thresholded) human boundaries.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .matching import TIME_TOLERANCE, as_sorted_times, count_hits_sorted


class BoundarySampler(Protocol):
    def sample_times(self, n: int, rng: np.random.Generator) -> list[np.ndarray]: ...


class PosteriorBoundaries:
    """Boundary-time sampler over an offline segmentation result (anything with ``.sample(n, rng)`` in frames)."""

    def __init__(self, result, dt: float):
        self.result = result
        self.dt = float(dt)

    def sample_times(self, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        out = []
        for frames in self.result.sample(n, rng):
            frames = np.asarray(frames, dtype=np.int64)
            out.append(np.sort(frames[frames > 0]) * self.dt)  # frame 0 always starts a segment: no boundary
        return out

    @property
    def boundary_prob(self) -> np.ndarray:
        return np.asarray(self.result.boundary_prob)


class SampleList:
    """A finite set of pre-drawn samples (e.g. the ``samples`` of ``actseg segment --samples N``), used in order.

    It never repeats a sample: ``expected_scores`` caps the number of joint samples at ``size``.
    """

    def __init__(self, samples, dt: float | None = None):
        """``samples``: arrays of boundary times in seconds, or of frames if ``dt`` is given (frame 0 dropped)."""
        out = []
        for s in samples:
            s = np.asarray(s, dtype=np.float64).ravel()
            if dt is not None:
                s = s[s > 0] * float(dt)
            out.append(as_sorted_times(s))
        if not out:
            raise ValueError("no samples")
        self.samples = out
        self._next = 0

    @property
    def size(self) -> int:
        return len(self.samples)

    def sample_times(self, n: int, rng: np.random.Generator) -> list[np.ndarray]:
        out = self.samples[self._next:self._next + n]
        self._next += len(out)
        return out


@dataclass(frozen=True)
class ExpectedScore:
    hit_rate: float
    hit_rate_se: float
    fp_per_s: float
    fp_per_s_se: float
    n_samples: int
    max_samples: int
    converged: bool
    tol: float
    mean_machine: float   # expected number of machine boundaries
    mean_human: float     # expected number of human boundaries
    n_no_human: int       # samples without any human boundary (no hit rate)
    duration: float
    window: float

    @property
    def machine_rate(self) -> float:
        return self.mean_machine / self.duration

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def _is_fixed(source) -> bool:
    return not hasattr(source, "sample_times")


def expected_scores(machine, human, duration: float, window: float = 0.25, tol: float = 1e-3,
                    min_samples: int = 200, batch: int = 200, max_samples: int = 20000,
                    rng: np.random.Generator | int | None = None) -> ExpectedScore:
    """Expected hit rate and FP/s of ``machine`` against ``human`` (each an array of times or a sampler)."""
    if not duration > 0:
        raise ValueError("duration must be > 0")
    rng = np.random.default_rng(rng)
    reach = float(window) + TIME_TOLERANCE
    for source in (machine, human):                 # a finite sample list caps the number of joint samples
        if hasattr(source, "size") and hasattr(source, "sample_times"):
            max_samples = min(max_samples, int(source.size))
    fixed_m = as_sorted_times(machine) if _is_fixed(machine) else None
    fixed_h = as_sorted_times(human) if _is_fixed(human) else None
    if fixed_m is not None and fixed_h is not None:
        min_samples = max_samples = batch = 1

    hr, fp, n_m, n_h = [], [], [], []
    n_no_human = 0
    converged = False
    while len(fp) < max_samples:
        k = min(batch, max_samples - len(fp))
        if k <= 0:
            break
        ms = [fixed_m] * k if fixed_m is not None else machine.sample_times(k, rng)
        hs = [fixed_h] * k if fixed_h is not None else human.sample_times(k, rng)
        for m, h in zip(ms, hs):
            m = np.ascontiguousarray(m, dtype=np.float64)
            h = np.ascontiguousarray(h, dtype=np.float64)
            hits = count_hits_sorted(m, h, reach)
            fp.append((m.size - hits) / duration)
            n_m.append(m.size)
            n_h.append(h.size)
            if h.size:
                hr.append(hits / h.size)
            else:
                n_no_human += 1
        n = len(fp)
        hr_se = _se(hr)
        fp_se = _se(fp)
        if fixed_m is not None and fixed_h is not None:
            converged = True
            break
        hr_ok = hr_se <= tol if len(hr) >= 2 else not hr  # no human boundary at all: hit rate undefined
        if n >= min_samples and hr_ok and fp_se <= tol:
            converged = True
            break
    return ExpectedScore(hit_rate=float(np.mean(hr)) if hr else float("nan"), hit_rate_se=hr_se,
                         fp_per_s=float(np.mean(fp)), fp_per_s_se=fp_se, n_samples=len(fp),
                         max_samples=max_samples, converged=converged, tol=tol,
                         mean_machine=float(np.mean(n_m)), mean_human=float(np.mean(n_h)),
                         n_no_human=n_no_human, duration=float(duration), window=float(window))


def _se(values) -> float:
    n = len(values)
    if n < 2:
        return 0.0 if n == 1 else float("nan")
    return float(np.std(values, ddof=1) / np.sqrt(n))
