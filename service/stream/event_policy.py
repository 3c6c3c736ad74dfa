"""Boundary-event policy: which frames the daemon announces as boundaries, from the lagged probabilities.

The daemon and `actseg replay --local` both use `make_policy`, so whatever this module decides is what both emit.
Two policies, chosen by the daemon's `[events] policy`:

"detector" (the default): actseg.service.online.boundary_detector.BoundaryEventDetector — an event opens as soon as the
boundary mass of a 0.5 s window within the last D frames reaches the threshold, is located at its most probable
frame, is revised under the same id ("<stream>:e<n>") and is settled at lag D (final; confirmed or retracted).
It agrees far better with the offline exact segmentation than thresholding single frames, whose probability is
often spread over neighbours (docs/decisions/event-detector.md).

"threshold" (ThresholdAtLag): once frame t is absorbed, frame b = t - D is announced with p = q_t(D) if
p >= threshold. Each frame is decided once, at lag D exactly, so events are final (revision 0). Frame 0
always starts a segment by convention and is never announced. When a stream closes, the last D frames never
reach lag D: `flush` decides them with the probabilities available at the last frame T-1, i.e. q_{T-1}(T-1-b).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from actseg.service.online.boundary_detector import BoundaryEventDetector, EventSettings

DEFAULT_POLICY = "detector"    # the daemon's [events] policy: BoundaryEventDetector; "threshold": q_t(D) alone
DEFAULT_THRESHOLD = 0.5        # detector: open/confirm at this window mass; threshold: q_t(D) at least this


@dataclass(frozen=True, slots=True)
class BoundaryEvent:
    frame: int
    p: float
    revision: int = 0
    final: bool = True       # ThresholdAtLag never revises
    confirmed: bool = True
    key: str | None = None   # the event's identity within its stream; None: the frame

    def event_key(self) -> str:
        return str(self.frame) if self.key is None else self.key


def event_id(stream: str, key) -> str:
    """Stable across re-sends and revisions: the same event of the same stream always has the same id."""
    return f"{stream}:{key}"


class ThresholdAtLag:
    def __init__(self, lag: int, threshold: float = 0.5):
        self.lag = int(lag)
        self.threshold = float(threshold)
        self.decided_through = -1   # every frame <= this has been decided (announced or not)
        self.floor = 1              # frames below this are never announced (frame 0; a restart's past)

    def feed(self, first_frame: int, Q: np.ndarray) -> list[BoundaryEvent]:
        """Q[i] = q_t(0..D) for t = first_frame + i; returns the events these frames decide."""
        D, n = self.lag, Q.shape[0]
        if n == 0:
            return []
        base = first_frame - D
        self.decided_through = max(self.decided_through, base + n - 1)
        if n <= 16:   # the live case (one frame per message): plain floats beat numpy's per-call overhead
            thr = self.threshold
            floor = self.floor
            return [BoundaryEvent(base + i, p) for i, p in enumerate(Q[:, D].tolist())
                    if p >= thr and base + i >= floor]
        col = Q[:, D]
        hits = np.flatnonzero(col >= self.threshold)
        return [BoundaryEvent(base + int(i), float(col[i])) for i in hits if base + int(i) >= self.floor]

    def flush(self, last_frame: int, last_q: np.ndarray | None) -> list[BoundaryEvent]:
        """Decide the frames after decided_through with the final probabilities q_{last}(last - b)."""
        if last_q is None:
            return []
        out = []
        for b in range(max(self.decided_through + 1, self.floor), last_frame + 1):
            p = float(last_q[last_frame - b])
            if p >= self.threshold:
                out.append(BoundaryEvent(b, p))
        self.decided_through = last_frame
        return out

    def restart_at(self, frame: int, last_q: np.ndarray | None) -> list[BoundaryEvent]:
        """A new model takes over at ``frame``: the frames before it are decided now (as at the end of a
        stream), the later ones by what the new model's filter says."""
        events = self.flush(frame - 1, last_q) if frame >= 1 else []
        self.floor = max(self.floor, frame)
        return events

    def get_state(self) -> dict:
        return {"decided_through": self.decided_through, "floor": self.floor}

    def set_state(self, state: dict) -> None:
        self.decided_through = int(state["decided_through"])
        self.floor = int(state.get("floor", 1))


class DetectorPolicy:
    """BoundaryEventDetector behind the daemon's policy interface (feed / flush / JSON-able state)."""

    def __init__(self, lag: int, dt: float, threshold: float = 0.5):
        self.settings = EventSettings.for_stream(lag, dt, on_threshold=threshold, confirm_threshold=threshold)
        self.detector = BoundaryEventDetector(self.settings)

    @staticmethod
    def _convert(events) -> list[BoundaryEvent]:
        return [BoundaryEvent(e.frame, e.p, e.revision, e.final, e.confirmed, f"e{e.id}") for e in events]

    def feed(self, first_frame: int, Q: np.ndarray) -> list[BoundaryEvent]:
        return self._convert(self.detector.feed_block(first_frame, Q))

    def flush(self, last_frame: int, last_q: np.ndarray | None) -> list[BoundaryEvent]:
        return self._convert(self.detector.flush())

    def restart_at(self, frame: int, last_q: np.ndarray | None) -> list[BoundaryEvent]:
        """A new model takes over at ``frame``: the open events settle with the marginals they have (as at the
        end of a stream) and a detector that never announces frames before ``frame`` continues, numbering its
        events on from the old one's."""
        events = self.flush(frame - 1, last_q)
        self.detector = BoundaryEventDetector.starting_at(self.settings, frame, self.detector.next_id)
        return events

    def get_state(self) -> dict:
        state = self.detector.get_state()
        return {k: ({"array": v.tolist(), "dtype": str(v.dtype)} if isinstance(v, np.ndarray) else v)
                for k, v in state.items()}

    def set_state(self, state: dict) -> None:
        arrays = {k: (np.asarray(v["array"], dtype=v["dtype"]) if isinstance(v, dict) else v)
                  for k, v in state.items()}
        arrays["open_ints"] = np.asarray(arrays["open_ints"], dtype=np.int64).reshape(-1, 8)
        self.detector = BoundaryEventDetector.from_state(self.settings, arrays)


POLICIES = ("detector", "threshold")


def make_policy(lag: int, threshold: float = DEFAULT_THRESHOLD, dt: float = 1 / 120, kind: str = DEFAULT_POLICY):
    if kind == "threshold":
        return ThresholdAtLag(lag, threshold)
    if kind == "detector":
        return DetectorPolicy(lag, dt, threshold)
    raise ValueError(f"unknown event policy {kind!r}; known: {POLICIES}")
