"""What the demo keeps of the daemon's published messages: q_t(D) for every frame, the boundary events and the
settings the stream actually ran with (from stream_opened)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update


@dataclass
class BoundaryRecord:
    frame: int
    time: float      # seconds from the first frame
    p: float
    revision: int = 0
    confirmed: bool = True


@dataclass
class StreamResults:
    n_frames: int
    q_lag: np.ndarray = None            # q_lag[t] = q_t(D) = P(frame t - D starts a segment | x_0..x_t)
    frames_published: int = 0           # frames covered by updates so far
    events: dict = field(default_factory=dict)   # event id -> latest BoundaryRecord (revisions replace)
    opened: StreamOpened | None = None
    closed: StreamClosed | None = None
    lag: int | None = None

    def __post_init__(self):
        if self.q_lag is None:
            self.q_lag = np.full(self.n_frames, np.nan)

    def apply(self, msg) -> None:
        if isinstance(msg, Update):
            col = msg.p if msg.p.ndim == 1 else msg.p[:, msg.lag]
            end = min(self.n_frames, msg.frame + col.shape[0])
            if end > msg.frame:
                self.q_lag[msg.frame:end] = col[:end - msg.frame]
            self.frames_published = max(self.frames_published, msg.frame + col.shape[0])
            self.lag = msg.lag
        elif isinstance(msg, Boundary):
            old = self.events.get(msg.id)
            if old is None or msg.revision >= old.revision:
                self.events[msg.id] = BoundaryRecord(msg.frame, msg.time, msg.p, msg.revision, msg.confirmed)
        elif isinstance(msg, StreamOpened):
            self.opened, self.lag = msg, msg.lag
        elif isinstance(msg, StreamClosed):
            self.closed = msg

    @property
    def boundaries(self) -> list[BoundaryRecord]:
        """The events that stand (a later unconfirmed revision retracts one), in frame order."""
        return sorted((b for b in self.events.values() if b.confirmed), key=lambda b: b.frame)

    def boundary_probability(self) -> np.ndarray:
        """P(frame b starts a segment) as published, per frame b: q_{b+D}(D); NaN for the last D frames (they
        never reach lag D; the daemon decides their events from the final probabilities when the stream closes)."""
        D = self.lag or 0
        prob = np.full(self.n_frames, np.nan)
        if self.n_frames > D:
            prob[:self.n_frames - D] = self.q_lag[D:]
        return prob
