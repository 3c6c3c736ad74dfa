"""The live terminal view of `actseg watch`: one row per stream with the settings it runs on (stream_profile),
the current boundary probability, a sparkline of the recent ones, its standing boundaries and any sequence gaps.

An event is published at each revision (same id) and finally confirmed or retracted; the view keeps the latest
publication of every id and shows the events that stand (client/boundary_events.standing), in time order, with
their count. An event not final yet is provisional: it is marked with "?" and may still move or be retracted.
A stream's row shows its latest incarnation: a stream closed and opened again starts a fresh row under its name
(its event ids start again), and messages of an older incarnation are left out.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from rich.table import Table

from actseg.client.boundary_events import standing
from actseg.protocol import Boundary, StreamClosed, StreamOpened, StreamProfile, Update

BARS = " ▁▂▃▄▅▆▇█"
HISTORY = 20            # frames in the sparkline (1/6 s at 120 Hz)
SHOWN = 6               # standing events listed per stream (the latest ones in time)
PROVISIONAL = "?"       # appended to an event that is not final yet


def sparkline(values) -> str:
    return "".join(BARS[min(len(BARS) - 1, max(0, int(round(v * (len(BARS) - 1)))))] for v in values)


def profile_text(msg: StreamProfile | None) -> str:
    """Short: which settings the stream runs on ("movements preset", "calibrated 10 s", "fixed", "failed")."""
    if msg is None:
        return "-"
    if msg.status == "preset":
        return f"{msg.granularity or ''} preset".strip()
    if msg.status == "calibrated":
        return f"calibrated {msg.seconds:.0f} s"
    return msg.status


@dataclass
class StreamView:
    stream: str
    state: str = "open"
    frames: int = 0
    last_frame: int = -1
    lag: int = 0
    p: float = 0.0
    history: deque = field(default_factory=lambda: deque(maxlen=HISTORY))
    events: dict = field(default_factory=dict)       # event id -> latest publication (Boundary)
    profile: StreamProfile | None = None
    gaps: int = 0
    dt: float | None = None
    incarnation: int | None = None

    def apply_boundary(self, msg: Boundary) -> None:
        old = self.events.get(msg.id)
        if old is None or msg.revision >= old.revision:
            self.events[msg.id] = msg

    def standing(self) -> list:
        """The events that stand now (latest revision of each id, retracted ones dropped), in time order."""
        return standing(self.events.values())

    def boundary_text(self, shown: int = SHOWN) -> str:
        """"N standing (k provisional): ..., t s (p)" with the latest `shown` events in time order."""
        events = self.standing()
        if not events:
            return "none yet"
        provisional = sum(1 for e in events if not e.final)
        head = f"{len(events)} standing" + (f" ({provisional} provisional{PROVISIONAL})" if provisional else "")
        items = [f"{e.time:.2f}s ({e.p:.2f}){'' if e.final else PROVISIONAL}" for e in events[-shown:]]
        return head + ": " + ("…, " if len(events) > shown else "") + ", ".join(items)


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
        incarnation = getattr(msg, "incarnation", None)
        if incarnation is not None and incarnation != v.incarnation:
            if v.incarnation is not None and incarnation < v.incarnation:
                return                               # an incarnation that is over
            if v.incarnation is not None:            # re-opened: nothing of the old one carries over
                v = self.streams[stream] = StreamView(stream)
            v.incarnation = incarnation
        if isinstance(msg, Update):
            col = msg.p if msg.p.ndim == 1 else msg.p[:, msg.lag]
            v.history.extend(col.tolist()[-HISTORY:])
            v.frames += col.shape[0]
            v.last_frame = msg.frame + col.shape[0] - 1
            v.lag, v.p = msg.lag, float(col[-1])
        elif isinstance(msg, Boundary):
            v.apply_boundary(msg)
        elif isinstance(msg, StreamProfile):
            if v.profile is None or msg.revision >= v.profile.revision:
                v.profile = msg
        elif isinstance(msg, StreamOpened):
            v.state, v.dt, v.lag = "open", msg.dt, msg.lag
        elif isinstance(msg, StreamClosed):
            v.state = "closed" if msg.reason == "close" else msg.reason
        elif getattr(msg, "TYPE", "") == "gap":
            v.gaps += msg.lost

    def render(self, title: str) -> Table:
        table = Table(title=title, expand=True,
                      caption=f"boundaries: the events that stand, in time order; {PROVISIONAL} = provisional "
                              "(not final yet)")
        table.add_column("stream", no_wrap=True, min_width=6)
        table.add_column("state", no_wrap=True, min_width=6)
        table.add_column("profile", no_wrap=True, min_width=7)
        table.add_column("frame", justify="right", no_wrap=True, min_width=5)
        table.add_column("q_t(D)", justify="right", no_wrap=True, min_width=6)
        table.add_column("recent q_t(D)", no_wrap=True, min_width=HISTORY, max_width=HISTORY)
        table.add_column("boundaries", overflow="fold", ratio=1)
        table.add_column("lost", justify="right", no_wrap=True, min_width=4)
        for v in self.streams.values():
            table.add_row(v.stream, v.state, profile_text(v.profile), str(v.last_frame), f"{v.p:.3f}",
                          sparkline(v.history), v.boundary_text(), str(v.gaps))
        return table
