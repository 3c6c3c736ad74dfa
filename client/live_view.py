"""The live terminal view of `actseg watch`: one row per stream with the current boundary probability, a
sparkline of the recent ones, the latest boundaries and any sequence gaps."""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from rich.table import Table

from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update

BARS = " ▁▂▃▄▅▆▇█"
HISTORY = 20            # frames in the sparkline (1/6 s at 120 Hz)


def sparkline(values) -> str:
    return "".join(BARS[min(len(BARS) - 1, max(0, int(round(v * (len(BARS) - 1)))))] for v in values)


@dataclass
class StreamView:
    stream: str
    state: str = "open"
    frames: int = 0
    last_frame: int = -1
    lag: int = 0
    p: float = 0.0
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY))
    boundaries: deque = field(default_factory=lambda: deque(maxlen=6))
    gaps: int = 0
    dt: float | None = None


class LiveView:
    def __init__(self):
        self.streams: dict[str, StreamView] = {}

    def _view(self, stream: str) -> StreamView:
        if stream not in self.streams:
            self.streams[stream] = StreamView(stream)
        return self.streams[stream]

    def apply(self, msg) -> None:
        stream = getattr(msg, "stream", None)
        if stream is None:
            return
        v = self._view(stream)
        if isinstance(msg, Update):
            col = msg.p if msg.p.ndim == 1 else msg.p[:, msg.lag]
            v.history.extend(col.tolist()[-HISTORY:])
            v.frames += col.shape[0]
            v.last_frame = msg.frame + col.shape[0] - 1
            v.lag, v.p = msg.lag, float(col[-1])
        elif isinstance(msg, Boundary):
            v.boundaries.append(f"{msg.time:.2f}s ({msg.p:.2f})")
        elif isinstance(msg, StreamOpened):
            v.state, v.dt, v.lag = "open", msg.dt, msg.lag
        elif isinstance(msg, StreamClosed):
            v.state = "closed" if msg.reason == "close" else msg.reason
        elif getattr(msg, "TYPE", "") == "gap":
            v.gaps += msg.lost

    def render(self, title: str) -> Table:
        table = Table(title=title, expand=True)
        table.add_column("stream", no_wrap=True, min_width=6)
        table.add_column("state", no_wrap=True, min_width=6)
        table.add_column("frame", justify="right", no_wrap=True, min_width=5)
        table.add_column("q_t(D)", justify="right", no_wrap=True, min_width=6)
        table.add_column("recent q_t(D)", no_wrap=True, min_width=HISTORY, max_width=HISTORY)
        table.add_column("latest boundaries", overflow="fold", ratio=1)
        table.add_column("lost", justify="right", no_wrap=True, min_width=4)
        for v in self.streams.values():
            table.add_row(v.stream, v.state, str(v.last_frame), f"{v.p:.3f}", sparkline(v.history),
                          ", ".join(reversed(v.boundaries)), str(v.gaps))
        return table
