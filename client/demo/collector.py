"""What the demo keeps of the daemon's published messages: q_t(D) for every analysis frame, every publication of
the boundary events (the latest per id) and the settings the stream ran with (stream_opened, stream_profile).

A stream may be analysed at a lower rate than its input (decimation k: analysis frame j is the block of input
frames [j*k, (j+1)*k)); everything here is kept on that analysis grid and given back in seconds from the first
input frame, the time base of the events' `time`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from actseg.protocol import Boundary, StreamClosed, StreamOpened, StreamProfile, Update


@dataclass
class BoundaryRecord:
    frame: int
    time: float      # seconds from the first frame
    p: float
    revision: int = 0
    confirmed: bool = True
    final: bool = True


@dataclass
class StreamResults:
    n_frames: int                       # input frames
    dt: float | None = None             # input frame interval (s)
    q_lag: np.ndarray = None            # per analysis frame a: q_a(D) = P(analysis frame a - D starts a segment)
    frames_published: int = 0           # input frames covered by updates so far
    events: dict = field(default_factory=dict)   # event id -> latest BoundaryRecord (revisions replace)
    opened: StreamOpened | None = None
    profiles: list = field(default_factory=list)
    closed: StreamClosed | None = None
    lag: int | None = None              # D, in analysis frames
    step: int = 1                       # input frames per analysis frame

    def __post_init__(self):
        if self.q_lag is None:
            self.q_lag = np.full(self.n_frames, np.nan)

    @property
    def n_analysis(self) -> int:
        return -(-self.n_frames // self.step)

    def apply(self, msg) -> None:
        if isinstance(msg, Update):
            col = msg.p if msg.p.ndim == 1 else msg.p[:, msg.lag]
            step = int(getattr(msg, "step", 1) or 1)
            if step != self.step:   # first update: the stream's analysis grid
                self.step = step
                self.q_lag = np.full(self.n_analysis, np.nan)
            a0 = msg.frame // step
            end = min(self.n_analysis, a0 + col.shape[0])
            if end > a0:
                self.q_lag[a0:end] = col[:end - a0]
            self.frames_published = max(self.frames_published, min(self.n_frames, (a0 + col.shape[0]) * step))
            self.lag = msg.lag
        elif isinstance(msg, Boundary):
            old = self.events.get(msg.id)
            if old is None or msg.revision >= old.revision:
                self.events[msg.id] = BoundaryRecord(msg.frame, msg.time, msg.p, msg.revision, msg.confirmed,
                                                     msg.final)
        elif isinstance(msg, StreamProfile):
            self.profiles.append(msg)
        elif isinstance(msg, StreamOpened):
            self.opened, self.lag, self.dt = msg, msg.lag, msg.dt
            if msg.decimation and msg.decimation != self.step:
                self.step = int(msg.decimation)
                self.q_lag = np.full(self.n_analysis, np.nan)
        elif isinstance(msg, StreamClosed):
            self.closed = msg

    @property
    def boundaries(self) -> list[BoundaryRecord]:
        """The events that stand (a later unconfirmed revision retracts one), in frame order."""
        return sorted((b for b in self.events.values() if b.confirmed), key=lambda b: b.frame)

    def q_now(self) -> float:
        """The latest published q_t(D) (NaN before the first update)."""
        a = -(-self.frames_published // self.step) - 1
        return float(self.q_lag[a]) if 0 <= a < self.q_lag.size else float("nan")

    def boundary_probability(self) -> np.ndarray:
        """P(analysis frame a starts a segment) as published at lag D, per analysis frame a: q_{a+D}(D); NaN for
        the last D (they never reach lag D; the daemon decides their events from the final probabilities when
        the stream closes)."""
        D = self.lag or 0
        n = self.q_lag.size
        prob = np.full(n, np.nan)
        if n > D:
            prob[:n - D] = self.q_lag[D:]
        return prob

    def analysis_times(self, dt: float) -> np.ndarray:
        """Seconds from the first input frame at which each analysis frame starts (the events' time base)."""
        return np.arange(self.q_lag.size) * self.step * dt


def window_frames(window_s: float, dt_analysis: float, lag: int) -> int:
    """The event detector's span width W in analysis frames (service/online/boundary_detector.py, EventSettings)."""
    return min(max(1, int(round(window_s / dt_analysis))), int(lag) + 1)


def windowed_probability(prob, window: int) -> np.ndarray:
    """min(1, sum of prob over [a - (W-1)//2, a + W//2]): the expected number of boundaries in an event's span
    centred at a, which is what an event's p is (NaN frames count as 0; NaN where the whole window is NaN)."""
    prob = np.asarray(prob, dtype=float)
    h0, h1 = (window - 1) // 2, window // 2
    filled = np.nan_to_num(prob)
    c = np.concatenate([[0.0], np.cumsum(filled)])
    n = prob.size
    lo = np.clip(np.arange(n) - h0, 0, n)
    hi = np.clip(np.arange(n) + h1 + 1, 0, n)
    out = np.minimum(1.0, c[hi] - c[lo])
    seen = np.concatenate([[0], np.cumsum(np.isfinite(prob))])
    out[(seen[hi] - seen[lo]) == 0] = np.nan
    return out
