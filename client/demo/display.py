"""The demo's terminal output: on a terminal a rich progress bar over the live view of `actseg watch`; otherwise
(a pipe, a CI log) plain lines every couple of seconds. Boundary events get a line of their own either way."""
from __future__ import annotations

import sys
import time

from actseg.protocol import Boundary


def boundary_line(msg: Boundary) -> str:
    """One publication of an event: times in seconds from the start of the recording."""
    if not msg.confirmed:
        return f"boundary at {msg.time:6.2f} s (frame {msg.frame}) retracted (p = {msg.p:.2f})"
    state = "final" if msg.final else "provisional"
    revised = f", revision {msg.revision}" if msg.revision else ""
    return f"boundary at {msg.time:6.2f} s (frame {msg.frame}, p = {msg.p:.2f}; {state}{revised})"


class PlainDisplay:
    """Line-oriented output for logs: nothing is redrawn."""

    def __init__(self, total_frames: int, dt: float, every_s: float = 2.0, file=None):
        self.total, self.dt = total_frames, dt
        self.every = every_s
        self.file = file or sys.stdout
        self.sent = 0
        self.last_line = 0.0
        self.results = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def note(self, text: str) -> None:
        print(text, file=self.file, flush=True)

    def status(self, text: str) -> None:
        self.note(text)

    def message(self, msg) -> None:
        if isinstance(msg, Boundary):
            self.note(boundary_line(msg))

    def progress(self, sent: int, force: bool = False) -> None:
        self.sent = sent
        now = time.monotonic()
        if not force and now - self.last_line < self.every:
            return
        self.last_line = now
        r = self.results
        frame = (r.frames_published - 1) if r is not None else -1
        q = r.q_now() if r is not None else float("nan")
        n_b = len(r.boundaries) if r is not None else 0
        where = (f"daemon at frame {frame}, q_t(D) = {q:.3f}, {n_b} standing events so far" if frame >= 0
                 else "waiting for the daemon's first update")
        self.note(f"replayed {sent * self.dt:5.1f} s of {self.total * self.dt:.1f} s ({sent}/{self.total} frames); "
                  f"{where}")


class RichDisplay(PlainDisplay):
    """A progress bar (frames sent) above the live table of `actseg watch` (probability, sparkline, events)."""

    def __init__(self, total_frames: int, dt: float, console, title: str):
        super().__init__(total_frames, dt, file=console.file)
        from rich.live import Live
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from actseg.client.cli.live_view import LiveView

        self.console, self.title = console, title
        self.view = LiveView()
        self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                            TextColumn("frames  {task.fields[replayed]}"), TimeElapsedColumn(), console=console,
                            auto_refresh=False)
        self.task = self.bar.add_task("replaying", total=total_frames, replayed="")
        # Redrawn by us only (auto_refresh off): the view's deques must not change while a refresh thread reads.
        self.live = Live(self._renderable(), console=console, auto_refresh=False, transient=False)
        self.last_draw = 0.0

    def _renderable(self):
        from rich.console import Group
        return Group(self.bar.get_renderable(), self._compact_view())

    def _recent_sparkline(self, bins: int = 60, seconds: float = 5.0) -> str:
        """The largest q_t(D) in each of `bins` slices of the last `seconds` (per-frame values would show only
        half a second at 120 Hz)."""
        import numpy as np

        from actseg.client.cli.live_view import sparkline

        r = self.results
        if r is None or r.frames_published == 0:
            return ""
        per_bin = max(1, int(round(seconds / (self.dt * r.step) / bins)))
        end = -(-r.frames_published // r.step)
        start = max(0, end - per_bin * bins)
        q = np.nan_to_num(r.q_lag[start:end])
        q = np.pad(q, (0, (-q.size) % per_bin))
        return sparkline(q.reshape(-1, per_bin).max(axis=1))

    def _compact_view(self):
        """One stream, so a small key/value panel fits an 80-column terminal (the watch table needs more)."""
        from rich.panel import Panel
        from rich.table import Table

        from actseg.client.cli.live_view import profile_text

        grid = Table.grid(padding=(0, 2))
        grid.add_column(style="bold", no_wrap=True)
        grid.add_column(overflow="fold")
        for v in self.view.streams.values():
            when = f"{v.last_frame * self.dt:.2f} s" if v.last_frame >= 0 else "-"
            grid.add_row("stream", f"{v.stream} ({v.state})")
            grid.add_row("q_t(D)", f"{v.p:.3f} at frame {v.last_frame} ({when}), lag D = {v.lag} frames")
            grid.add_row("last 5 s", self._recent_sparkline() or "-")
            grid.add_row("profile", profile_text(v.profile))
            grid.add_row("boundaries", v.boundary_text())
        if not self.view.streams:
            grid.add_row("stream", "waiting for the daemon")
        return Panel(grid, title=self.title, title_align="left", expand=False)

    def __enter__(self):
        self.live.start()
        return self

    def __exit__(self, *exc):
        self._draw()
        self.live.stop()
        return False

    def _draw(self) -> None:
        self.last_draw = time.monotonic()
        self.live.update(self._renderable(), refresh=True)

    def note(self, text: str) -> None:
        self.live.console.print(text, highlight=False)

    def status(self, text: str) -> None:
        self.bar.update(self.task, description=text)
        self._draw()

    def message(self, msg) -> None:
        self.view.apply(msg)
        super().message(msg)

    def progress(self, sent: int, force: bool = False) -> None:
        self.sent = sent
        self.bar.update(self.task, completed=sent,
                        replayed=f"{sent * self.dt:.1f} / {self.total * self.dt:.1f} s")
        if force or time.monotonic() - self.last_draw >= 0.1:
            self._draw()
