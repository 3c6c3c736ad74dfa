"""actseg -> LSL: the daemon's published results for one stream, pushed into two LSL outlets.

  <prefix>-boundary-prob   1 channel, double, nominal rate 1/(dt*m) (m: the stream's decimation; frames b are
                           the input frames analysis frames start at): sample for frame b = q_{b+D}(D), the
                           probability that frame b starts a segment given the frames up to b + D (what the
                           daemon publishes at lag D), stamped with frame b's time. Frames b < 0 do not exist,
                           and the last D frames never reach lag D, so frame b's sample arrives D frames late.
  <prefix>-boundaries      type Markers, strings, irregular: one JSON object per event, stamped with the
                           boundary frame's time: {"type": "boundary", "stream", "incarnation", "id", "frame",
                           "time", "p", "revision", "final", "confirmed"}; also "stream_opened", "stream_closed"
                           and "gap" (lost published messages) objects, stamped on arrival.

Incarnations. A stream closed and opened again (same id, any settings) is a new incarnation: the outlets follow
it (frame numbers start again, so the frame times of the old one are forgotten; the probability outlet is made
anew when its dt, lag or decimation differ), and messages of an older incarnation are dropped.

Stamps. With stamps='source' a frame's time is the timestamp its update echoes: for a stream fed by
`actseg bridge lsl --name`, the capture's LSL time mapped to this machine's clock, so LabRecorder lines the
probabilities up with the capture. Streams whose timestamps are not LSL clock readings (a replay's i*dt)
are stamped on arrival instead ('arrival': now minus D frames for a sample about a frame D frames back).
'auto' (default) takes 'source' when the first echoed timestamp is within a minute of local_clock().
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update

RING = 2048            # frames whose time is remembered (> the protocol's maximum lag of 1024)
SOURCE_CLOCK_WINDOW = 60.0


class FrameClock:
    """The time of each recent frame of one stream (ring buffer), extrapolated by dt where it is unknown."""

    def __init__(self, dt: float | None = None):
        self.dt = dt
        self.frames = np.full(RING, -1, dtype=np.int64)
        self.times = np.full(RING, np.nan)
        self.anchor: tuple[int, float] | None = None   # the newest frame with a known time

    def observe(self, first_frame: int, ts: np.ndarray, step: int = 1) -> None:
        """Times of update rows: row i stamps the last input frame of its block, first_frame + i*step + step-1."""
        frames = first_frame + np.arange(ts.shape[0], dtype=np.int64) * step + (step - 1)
        if frames.size > RING:
            frames, ts = frames[-RING:], ts[-RING:]
        idx = frames % RING
        self.frames[idx], self.times[idx] = frames, ts
        finite = np.flatnonzero(np.isfinite(ts))
        if finite.size:
            self.anchor = (int(frames[finite[-1]]), float(ts[finite[-1]]))

    def time_of(self, frames: np.ndarray, fallback: float) -> np.ndarray:
        frames = np.asarray(frames, dtype=np.int64)
        idx = frames % RING
        out = np.where(self.frames[idx] == frames, self.times[idx], np.nan)
        missing = ~np.isfinite(out)
        if missing.any():
            if self.anchor is None:
                out[missing] = fallback
            else:
                f, t = self.anchor
                out[missing] = t + (frames[missing] - f) * (self.dt or 0.0)
        return out


class LslResultsPublisher:
    def __init__(self, pylsl, stream: str, prefix: str | None = None, stamps: str = "auto",
                 dt: float | None = None, log=None):
        if stamps not in ("auto", "source", "arrival"):
            raise ValueError(f"stamps must be auto, source or arrival, not {stamps!r}")
        self.pylsl, self.stream, self.stamps = pylsl, stream, stamps
        self.step = 1                   # the stream's decimation: one probability sample per analysis frame
        self.prefix = prefix or stream
        self.log = log or (lambda text: print(f"actseg bridge: {text}", file=sys.stderr, flush=True))
        self.clock = FrameClock(dt)
        self.lag: int | None = None
        self.q_outlet = None
        self.q_name = f"{self.prefix}-boundary-prob"
        self.events_name = f"{self.prefix}-boundaries"
        self.events_outlet = self._events_outlet()
        self.samples_pushed = 0
        self.events_pushed = 0
        self.incarnation: int | None = None     # the incarnation followed

    # -- outlets ----------------------------------------------------------------------------------------------
    def _events_outlet(self):
        pylsl = self.pylsl
        info = pylsl.StreamInfo(self.events_name, "Markers", 1, pylsl.IRREGULAR_RATE, pylsl.cf_string,
                                f"actseg/{self.stream}/boundaries")
        ch = info.desc().append_child("channels").append_child("channel")
        ch.append_child_value("label", "event")
        ch.append_child_value("type", "Marker")
        meta = info.desc().append_child("actseg")
        meta.append_child_value("stream", self.stream)
        meta.append_child_value("format", "JSON: boundary events {type, stream, id, frame, time, p, revision, "
                                          "final, confirmed}, stamped at the boundary frame's time")
        return pylsl.StreamOutlet(info)

    def learn(self, dt: float | None = None, lag: int | None = None, step: int | None = None) -> None:
        """The stream's frame interval, lag and decimation (from stream_opened, a snapshot, the capture side or an
        update); the probability outlet is (re)made once the lag is known and whenever one changes."""
        changed = False
        if step is not None and step != self.step:
            self.step, changed = int(step), True
        if dt is not None and dt != self.clock.dt:
            self.clock.dt, changed = float(dt), True
        if lag is not None and lag != self.lag:
            self.lag, changed = int(lag), True
        if self.lag is not None and (changed or self.q_outlet is None):
            self._q_outlet()

    def _q_outlet(self) -> None:
        """(Re)create the probability outlet for the current dt and lag."""
        pylsl = self.pylsl
        dt = self.clock.dt
        info = pylsl.StreamInfo(self.q_name, "BoundaryProbability", 1,
                                1.0 / (dt * self.step) if dt else pylsl.IRREGULAR_RATE, pylsl.cf_double64,
                                f"actseg/{self.stream}/boundary-prob")
        ch = info.desc().append_child("channels").append_child("channel")
        ch.append_child_value("label", f"q_t({self.lag})")
        ch.append_child_value("unit", "probability")
        ch.append_child_value("type", "BoundaryProbability")
        meta = info.desc().append_child("actseg")
        meta.append_child_value("stream", self.stream)
        meta.append_child_value("lag_frames", str(self.lag))
        meta.append_child_value("dt", repr(dt) if dt else "unknown")
        meta.append_child_value("decimation", str(self.step))
        meta.append_child_value("meaning", "P(this frame starts a segment | frames up to lag frames later); "
                                           "stamped with this frame's time")
        self.q_outlet = pylsl.StreamOutlet(info)

    # -- messages -----------------------------------------------------------------------------------------------
    def handle(self, msg) -> None:
        if getattr(msg, "stream", None) != self.stream or not self.follow(getattr(msg, "incarnation", None)):
            return
        if isinstance(msg, Update):
            self._update(msg)
        elif isinstance(msg, Boundary):
            t = float(self.clock.time_of([msg.frame], self.pylsl.local_clock())[0])
            self._marker({"type": "boundary", "stream": msg.stream, "incarnation": msg.incarnation, "id": msg.id,
                          "frame": msg.frame,
                          "time": msg.time, "p": msg.p, "revision": msg.revision, "final": msg.final,
                          "confirmed": msg.confirmed}, t)
        elif isinstance(msg, StreamOpened):
            self.learn(msg.dt, msg.lag, msg.decimation)
            self._marker({"type": "stream_opened", "stream": msg.stream, "incarnation": msg.incarnation,
                          "dims": msg.dims, "dt": msg.dt, "lag": msg.lag, "channels": list(msg.channels)},
                         self.pylsl.local_clock())
        elif isinstance(msg, StreamClosed):
            self._marker({"type": "stream_closed", "stream": msg.stream, "incarnation": msg.incarnation,
                          "frames": msg.frames, "reason": msg.reason}, self.pylsl.local_clock())
        elif getattr(msg, "TYPE", "") == "gap":
            self._marker({"type": "gap", "stream": msg.stream, "lost": msg.lost}, self.pylsl.local_clock())

    def follow(self, incarnation: int | None) -> bool:
        """Whether a message of `incarnation` is to be pushed: the one followed, or a newer one (which is then
        followed: the frame times of the old one no longer apply). None (a message without one): yes."""
        if incarnation is None or incarnation == self.incarnation:
            return True
        if self.incarnation is not None and incarnation < self.incarnation:
            return False
        if self.incarnation is not None:
            self.clock = FrameClock(self.clock.dt)
            self.log(f"stream {self.stream} re-opened (incarnation {incarnation}): following it")
        self.incarnation = incarnation
        return True

    def _decide_stamps(self, ts: np.ndarray) -> None:
        finite = ts[np.isfinite(ts)]
        if not finite.size:
            return
        near = abs(float(finite[-1]) - self.pylsl.local_clock()) < SOURCE_CLOCK_WINDOW
        self.stamps = "source" if near else "arrival"
        self.log(f"stamping results with {'the stream' if near else 'arrival'} times "
                 f"({'they are' if near else 'the stream timestamps are not'} LSL clock readings)")

    def _update(self, msg: Update) -> None:
        col = msg.p if msg.p.ndim == 1 else msg.p[:, msg.lag]
        n = col.shape[0]
        self.learn(lag=msg.lag, step=msg.step)
        ts = np.asarray(msg.ts, dtype=np.float64)
        if self.stamps == "auto":
            self._decide_stamps(ts)
        now = self.pylsl.local_clock()
        if self.stamps == "arrival" or (self.stamps == "auto" and not np.isfinite(ts).any()):
            back = (n - 1 - np.arange(n)) * (self.clock.dt or 0.0) * self.step
            ts = now - back
        self.clock.observe(msg.frame, ts, self.step)
        b = msg.frame + (np.arange(n, dtype=np.int64) - msg.lag) * self.step    # the input frame each q(D) is about
        ok = b >= 0
        if not ok.any():
            return
        stamps = self.clock.time_of(b[ok], now)
        self.q_outlet.push_chunk(np.ascontiguousarray(col[ok], dtype=np.float64).reshape(-1, 1), stamps.tolist())
        self.samples_pushed += int(ok.sum())

    def _marker(self, obj: dict, stamp: float) -> None:
        if not math.isfinite(stamp):
            stamp = self.pylsl.local_clock()
        self.events_outlet.push_sample([json.dumps(obj)], stamp)
        if obj["type"] == "boundary":
            self.events_pushed += 1

    def close(self, linger: float = 0.5) -> None:
        """Destroy the outlets (their inlets learn the stream is gone); connected inlets first get `linger`
        seconds to take the last samples, as liblsl drops what it has not sent when an outlet goes."""
        outlets = [o for o in (self.q_outlet, self.events_outlet) if o is not None]
        if linger > 0 and any(o.have_consumers() for o in outlets):
            time.sleep(linger)
        self.q_outlet = self.events_outlet = None
