"""Streams that calibrate themselves: when a stream recalibrates, on which frames, and what a calibration returns.

A stream opened without model settings starts on its granularity's preset and, at fixed points of its own
analysis time, fits its priors on the frames it has seen (the same fit as `actseg calibrate`). Everything about
*when* is counted in analysis frames, never in wall-clock time, so a replay, a resumed checkpoint and a live
stream switch at the same frames and publish the same numbers:

  calibration k is due once the stream has analysed N_k = round(at_s[k] / dt) frames; it is fitted on the
  frames [N_k - W, N_k) (W = window_s, movements) or on the per-channel statistics of every frame so far
  (activities), off the event loop;
  it takes effect at analysis frame S_k = N_k + G (G = grace_s): frames before S_k are analysed with the
  settings in use before, frames from S_k on with the new ones. A stream whose calibration has not returned when
  frame S_k arrives holds its frames (in its own state, acknowledged and checkpointed) until it has.

``run_calibration`` is a plain function of plain values (a worker process runs it) and is deterministic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from actseg.service.calibration import calibrate
from actseg.service.calibration.granularity import activities_profile

#: Seconds of analysis time at which a stream calibrates (movements: on the last window_s seconds; activities:
#: on every frame so far, so each refinement sees more activities).
MOVEMENT_SCHEDULE_S = (10.0, 30.0, 90.0)
ACTIVITY_SCHEDULE_S = (20.0, 60.0, 180.0, 540.0)
WINDOW_S = 60.0          # movements: the calibration window (the history a stream keeps: its memory bound)
REPLAY_S = 20.0          # a switch replays this much of the history: at a 1-s mean segment a run length beyond it
                         # has prior probability e^-20, and the 192 hypotheses kept cover less anyway
GRACE_S = 3.0            # a calibration takes effect at least this much analysis time after it was due ...
GRACE_PER_WINDOW = 0.1   # ... and at least this fraction of its window, times dims / 8 (a fit's cost grows with
                         # both; the stream keeps its old settings meanwhile, so a long grace only delays the switch)
MIN_OBSERVED_FRACTION = 0.5
MIN_FRAMES = 10

# The online fit (calibrate()'s options): one order and a small grid, so that a fit of a minute of 30 Hz data
# stays well inside GRACE_S on one core; offline `actseg calibrate` also chooses the order on the full grid.
ONLINE_FIT = {"orders": (3,), "refine_orders": 1, "max_refine_evals": 40,
              "noise_grid": (0.001, 0.00316, 0.01, 0.0316), "coef_var_grid": (1e3, 1e4, 1e5, 1e6)}


@dataclass(frozen=True)
class Schedule:
    """When a stream calibrates, in analysis frames: calibration k is due at at[k] and takes effect at
    at[k] + graces[k], always before the next one is due."""
    at: tuple[int, ...]
    window: int
    graces: tuple[int, ...]

    @classmethod
    def for_stream(cls, granularity: str, dt: float, dims: int = 8, at_s=None, window_s: float = WINDOW_S,
                   grace_s: float = GRACE_S) -> "Schedule":
        at_s = at_s if at_s is not None else (ACTIVITY_SCHEDULE_S if granularity == "activities"
                                              else MOVEMENT_SCHEDULE_S)
        at = tuple(sorted({max(MIN_FRAMES, int(round(s / dt))) for s in at_s}))
        window = max(MIN_FRAMES, int(round(window_s / dt)))
        nxt = at[1:] + (None,)
        graces = tuple(min(max(int(round(grace_s / dt)),
                               int(round(GRACE_PER_WINDOW * min(N, window) * max(1.0, dims / 8.0)))),
                           (M - N - 1) if M is not None else 2**62) for N, M in zip(at, nxt))
        return cls(at, window, graces)

    def switch_frame(self, k: int) -> int:
        return self.at[k] + self.graces[k]


@dataclass
class Outcome:
    """What a calibration returned: status "calibrated" with the new model settings, or "failed" and why."""
    status: str
    settings: dict = field(default_factory=dict)    # order, noise_sd (list), coef_var, nu, velocity_prec, hazard
    seconds: float = 0.0                            # seconds of analysis data it was fitted on
    message: str = ""

    def to_state(self) -> dict:
        return {"status": self.status, "settings": self.settings, "seconds": self.seconds, "message": self.message}

    @classmethod
    def from_state(cls, d: dict) -> "Outcome":
        return cls(d["status"], dict(d["settings"]), float(d["seconds"]), str(d["message"]))


def _failed(message: str, seconds: float) -> Outcome:
    return Outcome("failed", {}, seconds, message)


def constant_channels(X: np.ndarray) -> np.ndarray:
    """Indices of channels that do not change over the fully observed frames of X."""
    obs = X[~np.isnan(X).any(axis=1)]
    if not obs.shape[0]:
        return np.arange(X.shape[1])
    sd = obs.std(axis=0)
    return np.flatnonzero(~(sd > 1e-9 * np.maximum(1.0, np.abs(obs).max(axis=0))))


def check_window(X: np.ndarray, channels) -> str | None:
    """Why these frames cannot be calibrated on (None: they can)."""
    T = X.shape[0]
    observed = ~np.isnan(X).any(axis=1)
    n = int(observed.sum())
    if n < max(MIN_FRAMES, math.ceil(MIN_OBSERVED_FRACTION * T)):
        return f"{n} of {T} frames are fully observed (at least {MIN_OBSERVED_FRACTION:.0%} are needed)"
    if constant_channels(X).size == X.shape[1]:
        return "every channel is constant over the window"
    return None


def _names(channels, idx) -> str:
    names = [str(channels[i]) if i < len(channels) else str(i) for i in idx[:5]]
    return ", ".join(names) + (f" and {idx.size - 5} more" if idx.size > 5 else "")


def run_calibration(granularity: str, X: np.ndarray, dt: float, channels=(), sd=None) -> Outcome:
    """Fit a stream's priors on its analysis frames X (T, L) at interval dt (seconds).

    movements: type-II maximum likelihood (actseg.service.calibration.calibrate, ONLINE_FIT) on the channels
    that move; a constant channel (a locked joint, an unused DOF) carries no evidence about the scales and gets
    the median noise scale of the others. activities: the data-scaled recipe with ``sd``, the per-channel s.d. of
    every frame so far (X is then only checked). Never raises for bad data: the reason is in the outcome."""
    X = np.asarray(X, dtype=np.float64)
    L = X.shape[1]
    channels = list(channels)
    seconds = float(X.shape[0] * dt)
    why = check_window(X, channels)
    if why is not None:
        return _failed(f"cannot calibrate: {why}; the stream goes on with the settings in use", seconds)
    flat = constant_channels(X)
    moving = np.setdiff1d(np.arange(L), flat)
    try:
        if granularity == "activities":
            profile = activities_profile(X, dt, channels=channels)
            if sd is not None:
                profile.noise_sd = [float(v) for v in np.maximum(np.asarray(sd, dtype=float), 1e-6)]
            s = profile.stream_settings(L, dt)
            noise = np.broadcast_to(np.atleast_1d(np.asarray(s.noise_sd, dtype=float)), (L,)).copy()
        else:
            profile = calibrate(X[:, moving], dt, granularity="movements", analysis_fps=None,
                                channels=[channels[i] for i in moving] if len(channels) == L else (),
                                **ONLINE_FIT).profile
            s = profile.stream_settings(moving.size, dt)
            noise = np.empty(L)
            noise[moving] = np.broadcast_to(np.atleast_1d(np.asarray(s.noise_sd, dtype=float)), (moving.size,))
            noise[flat] = float(np.median(noise[moving]))
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        return _failed(f"calibration failed: {exc}; the stream goes on with the settings in use", seconds)
    settings = {"order": int(s.order), "noise_sd": [float(v) for v in noise], "coef_var": float(s.coef_var),
                "nu": None if s.nu is None else float(s.nu), "velocity_prec": float(s.velocity_prec),
                "hazard": float(s.hazard)}
    message = f"calibrated on {seconds:.1f} s of this stream"
    if flat.size and granularity != "activities":
        message += f"; channel{'s' if flat.size > 1 else ''} {_names(channels, flat)} constant: the median noise scale"
    return Outcome("calibrated", settings, seconds, message)


class RunningMoments:
    """Per-channel count, mean and sum of squared deviations of the fully observed rows (Chan's update)."""

    def __init__(self, dims: int):
        self.n = 0
        self.mean = np.zeros(dims)
        self.m2 = np.zeros(dims)

    def add(self, X: np.ndarray) -> None:
        X = X[~np.isnan(X).any(axis=1)]
        k = X.shape[0]
        if not k:
            return
        mean_b = X.mean(axis=0)
        m2_b = ((X - mean_b) ** 2).sum(axis=0)
        n = self.n + k
        delta = mean_b - self.mean
        self.mean = self.mean + delta * (k / n)
        self.m2 = self.m2 + m2_b + delta ** 2 * (self.n * k / n)
        self.n = n

    def sd(self) -> np.ndarray:
        return np.sqrt(self.m2 / max(self.n, 1))

    def get_state(self) -> dict:
        return {"n": self.n, "mean": self.mean.tolist(), "m2": self.m2.tolist()}

    def set_state(self, d: dict) -> None:
        self.n, self.mean, self.m2 = int(d["n"]), np.asarray(d["mean"], float), np.asarray(d["m2"], float)
