"""Boundary events: when the service announces a boundary, where, and how it revises and settles it.

After every frame t the engine gives the bounded-lag marginals q_t(d) = P(frame t-d starts a segment | x_0..x_t),
d = 0..D. Thresholding q_t(D) frame by frame (the daemon's first rule) has two faults on real data: the
marginal of a clear boundary is often spread over two or three neighbouring frames, none of them reaching 0.5
(missed however long the lag), and nothing is said before D frames have passed. ``BoundaryEventDetector``
announces as soon as the evidence is there, locates, revises and settles instead.

Notation. latest(f) is the newest marginal of frame f: q_t(t - f) while t - f <= D, afterwards the value it had
at lag D. An event owns a span S of at most W consecutive frames (spans of different events never overlap, so two
events never count the same boundary mass); its frame is argmax_{f in S} latest(f) (ties: the earliest) and its
probability p = min(1, sum_{f in S} latest(f)), the expected number of boundaries in S, which is P(a boundary in
S) when S holds at most one (W is shorter than a segment).

Opening (trigger="scan", the default). Among the frames f in [t - D, t] owned by no event, take the window
  [f - (W-1)//2, f + W//2] with the largest mass of unowned frames (ties: the centre with the largest marginal,
  then the earliest); if that mass reaches ``on_threshold``, its unowned frames around f become a candidate span.
  Repeat while a candidate is found.
  Owned frames are never announced again: that is the hysteresis of this trigger. A boundary is announced at the
  first lag at which the data make it probable, anywhere up to D.
Opening (trigger="recent", the rule suggested in issue 7). m_t = P(r_t < W) = P(a boundary in the last W frames);
  when armed and m_t >= ``on_threshold`` the unowned frames of [t - W + 1, t] become a candidate span, and the
  detector disarms until m_t < ``off_threshold``. Kept for comparison: a boundary found later than W frames after
  it is lost (on real data the evidence takes 0.2-0.5 s to build up), and where boundaries come faster than one
  per W, m_t never falls below off_threshold and the detector stops re-arming (bench/results/latency_curve*.md).
Moving. If the span an open event opened with lies within W frames of a candidate span and the event's p has
  fallen below ``on_threshold`` (the mass has moved next door), the event moves to the candidate span (a revision
  of the same id: frame and p change); otherwise the candidate opens a new event. Measuring "near" from the
  opening span keeps an event from wandering: its frame stays within about 2W of where it was first announced.
Revisions. An open event is re-published under its id with revision + 1 when its frame has moved by
  ``revise_shift`` frames or more, or p by ``revise_delta`` or more, since it was last published, when p crosses
  ``confirm_threshold``, and when it moves to another span.
Final. When the last frame of the span reaches lag D, every value is a lag-D marginal: the event is published once
  more with final=True, confirmed = p >= ``confirm_threshold`` (a final event that is not confirmed retracts it).
  With D = 0 the first publication is final. ``flush()`` (end of stream) finalises the open events as they are.
Frame 0 starts a segment by convention and is never announced.

Settings (per stream, ``EventSettings``; in frames, or ``EventSettings.from_seconds``) and defaults:
    lag D                 use q_t(0..D); events are final D frames after their span           1.5 s
                          (the engine's lag must be >= D)
    window W              1 <= W <= D + 1: span width; boundaries within about +-W/2 of an     0.5 s
                          event's frame share it (+-0.25 s: the paper's matching window)
    on_threshold          open (or move) an event when a span's mass reaches this              0.5
    off_threshold         trigger="recent" only: re-arm below this                             0.2
    confirm_threshold     final p at least this confirms the event                             0.5
    revise_delta          re-publish an open event when p moves by at least this               0.1
    revise_shift          ... or when its frame moves by at least this many frames             0.05 s
    trigger               "scan" or "recent"                                                   "scan"
``DEFAULT_LAG_S`` and ``DEFAULT_WINDOW_S`` were chosen from bench/bench_latency.py on the CMU subjects 13/14 arms
recordings: against the offline exact (MAP) segmentation, final events at 1.5 s agree with F1 0.91 (30 Hz) and
0.93 (120 Hz) with the engine's default priors, 0.96 / 0.99 with calibrated priors, against 0.65 / 0.16 for
q_t(D) >= 0.5; the first publication comes a median 0.1-0.25 s after the boundary whatever the lag
(bench/results/latency_curve.md and latency_curve_calibrated.md have the numbers and what shorter lags cost).

Input: ``feed(frame, q, run_length_probs=None)`` per frame, ``feed_update(BoundaryUpdate)``, or
``feed_block(first_frame, Q)`` with the q vectors ``OnlineSegmenter.run`` returns (the engine's lag may exceed D:
only q_t(0..D) is used). trigger="scan" needs only q. trigger="recent" uses the run-length probabilities when given,
otherwise recovers P(r_t = r), r < W, from the q vectors by the engine's lag recursion solved for P(r_t = r)
(exact up to rounding). Cost per frame: O(D + W) array work for the scan (O(W) for "recent", O(W^2) when it
recovers the run-length probabilities), plus O(W) per open event. Deterministic: the same input gives the same
events; ``get_state``/``from_state`` continue exactly.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

#: Defaults in seconds, chosen from bench/bench_latency.py (bench/results/latency_curve.md).
DEFAULT_LAG_S = 1.5
DEFAULT_WINDOW_S = 0.5
DEFAULT_REVISE_SHIFT_S = 0.05

TRIGGERS = ("scan", "recent")
_FREE = -1      # owner value of a frame no event owns
_FRAME0 = -2    # owner value of frame 0 (starts a segment by convention, never announced)


@dataclass(frozen=True, slots=True)
class BoundaryEvent:
    """One publication of an event; a later one with the same ``id`` and a higher ``revision`` replaces it.

    id          stable per stream: 0, 1, 2, ... in the order the events open
    frame       the most probable boundary frame of the event's span (may move between revisions)
    time        t0 + frame * dt seconds
    p           expected number of boundaries in the event's span (P(a boundary there) with at most one), <= 1
    revision    0 at the first publication, then 1, 2, ...
    final       the last publication of this event (a lag-D value unless produced by ``flush``)
    confirmed   p >= confirm_threshold; a final event that is not confirmed is a retraction
    emitted_at  the frame whose update produced this publication (latency of the announcement: emitted_at - frame)
    """
    id: int
    frame: int
    time: float
    p: float
    revision: int
    final: bool
    confirmed: bool
    emitted_at: int


@dataclass(frozen=True)
class EventSettings:
    lag: int
    window: int
    on_threshold: float = 0.5
    off_threshold: float = 0.2
    confirm_threshold: float = 0.5
    revise_delta: float = 0.1
    revise_shift: int = 1
    trigger: str = "scan"
    dt: float = 1 / 120
    t0: float = 0.0

    def __post_init__(self):
        if self.lag < 0:
            raise ValueError(f"lag must be >= 0 frames, got {self.lag}")
        if not 1 <= self.window <= self.lag + 1:
            raise ValueError(f"window must be in 1..lag+1 = 1..{self.lag + 1} frames, got {self.window}")
        if not 0.0 < self.on_threshold <= 1.0:
            raise ValueError(f"on_threshold must be in (0, 1], got {self.on_threshold}")
        if not 0.0 <= self.off_threshold <= self.on_threshold:
            raise ValueError(f"off_threshold must be in [0, on_threshold], got {self.off_threshold}")
        if not 0.0 < self.confirm_threshold <= 1.0:
            raise ValueError(f"confirm_threshold must be in (0, 1], got {self.confirm_threshold}")
        if not self.revise_delta > 0.0:
            raise ValueError(f"revise_delta must be > 0, got {self.revise_delta}")
        if self.revise_shift < 1:
            raise ValueError(f"revise_shift must be >= 1 frame, got {self.revise_shift}")
        if self.trigger not in TRIGGERS:
            raise ValueError(f"trigger must be one of {TRIGGERS}, got {self.trigger!r}")
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")

    @classmethod
    def from_seconds(cls, dt: float, lag_s: float = DEFAULT_LAG_S, window_s: float = DEFAULT_WINDOW_S,
                     revise_shift_s: float = DEFAULT_REVISE_SHIFT_S, **kw) -> "EventSettings":
        """Lag, window and revise_shift in seconds, rounded to frames; the window is at least 1 frame and at
        most lag + 1, the shift at least 1 frame."""
        lag = int(round(lag_s / dt))
        window = min(max(1, int(round(window_s / dt))), lag + 1)
        shift = max(1, int(round(revise_shift_s / dt)))
        return cls(lag=lag, window=window, revise_shift=shift, dt=dt, **kw)

    @classmethod
    def for_stream(cls, lag: int, dt: float, window_s: float = DEFAULT_WINDOW_S,
                   revise_shift_s: float = DEFAULT_REVISE_SHIFT_S, **kw) -> "EventSettings":
        """For a stream whose engine runs at ``lag`` frames (the daemon's per-stream setting): the window and
        shift from seconds, the window capped at lag + 1."""
        window = min(max(1, int(round(window_s / dt))), int(lag) + 1)
        shift = max(1, int(round(revise_shift_s / dt)))
        return cls(lag=int(lag), window=window, revise_shift=shift, dt=dt, **kw)


class _OpenEvent:
    __slots__ = ("id", "start", "end", "anchor_start", "anchor_end", "frame", "p", "revision", "confirmed")

    def __init__(self, id_: int, start: int, end: int):
        self.id, self.start, self.end = id_, start, end
        self.anchor_start, self.anchor_end = start, end     # the span it opened with: it moves only near it
        self.frame, self.p, self.revision, self.confirmed = start, 0.0, -1, False


@njit(cache=True, nogil=True)
def free_mass(owner: np.ndarray, latest: np.ndarray, i0: int, i1: int) -> float:
    """sum of latest[i] over the unowned frames i0 <= i < i1, added in order (bitwise np.cumsum's last value)."""
    total = 0.0
    for i in range(i0, i1):
        if owner[i] == _FREE:
            total += latest[i]
    return total


@njit(cache=True)
def run_length_head(q: np.ndarray, history: np.ndarray, t: int, W: int) -> np.ndarray:
    """P(r_t = r) for r = 0..W-1 from q_t and earlier q vectors, by the engine's lag recursion
        q_t(d) = P(r_t = d) + sum_{r<d} P(r_t = r) q_{t-r-1}(d-r-1)
    solved for P(r_t = d) in increasing d; ``history[s % (W-1)]`` holds q_s(0..W-2) for s = t-W+1..t-1."""
    p = np.zeros(W)
    for d in range(min(W - 1, t) + 1):
        acc = q[d]
        for r in range(d):
            acc -= p[r] * history[(t - r - 1) % (W - 1), d - r - 1]
        p[d] = acc
    return p


class BoundaryEventDetector:
    """The boundary-event policy of one stream (module docstring). ``feed*`` return the publications
    (``BoundaryEvent``) the frames produced, in order."""

    def __init__(self, settings: EventSettings):
        self.settings = s = settings
        self.t = 0                      # next frame expected
        self.armed = False              # trigger="recent": frame 0's boundary holds P(r_t < W) up at the start
        self.next_id = 0
        self.open: list[_OpenEvent] = []
        # latest marginal and owning event id of the recent frames, frame g at index g - base, in buffers of 2N
        # frames that shift by N when full (so every access is a slice). N covers the scan range
        # [t - D - (W-1)//2, t] and every open span (its end >= t - D, its start > end - W).
        self._n = s.lag + s.window + 1
        self._base = 0
        self._latest = np.zeros(2 * self._n)
        self._owner = np.full(2 * self._n, _FREE, dtype=np.int64)
        self._hist = np.zeros((max(s.window - 1, 1), max(s.window - 1, 1)))  # trigger="recent" without P(r_t)

    # ---- input --------------------------------------------------------------------------------------------
    def feed_update(self, u) -> list[BoundaryEvent]:
        """One ``BoundaryUpdate`` from ``OnlineSegmenter.update``."""
        return self.feed(u.frame, u.lag_probs, u.run_length_probs)

    def feed_block(self, first_frame: int, Q: np.ndarray) -> list[BoundaryEvent]:
        """Q[i] = q_t(0..D') for t = first_frame + i, D' >= lag (``OnlineSegmenter.run``)."""
        out: list[BoundaryEvent] = []
        for i in range(Q.shape[0]):
            out.extend(self.feed(first_frame + i, Q[i]))
        return out

    def feed(self, frame: int, q, run_length_probs=None) -> list[BoundaryEvent]:
        s = self.settings
        D, W, N = s.lag, s.window, self._n
        if frame != self.t:
            raise ValueError(f"expected frame {self.t}, got {frame} (feed every frame once, in order)")
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 1 or q.shape[0] < D + 1:
            raise ValueError(f"q must hold q_t(0..{D}) at least, got shape {q.shape}")
        t = frame
        if t - self._base >= 2 * N:          # keep the last N frames (all that is still needed), shift them down
            self._latest[:N] = self._latest[N:]
            self._owner[:N] = self._owner[N:]
            self._owner[N:] = _FREE
            self._base += N
        # frame t enters; frames t-D..t get their newest marginal (older frames keep their lag-D value)
        i = t - self._base
        self._owner[i] = _FRAME0 if t == 0 else _FREE
        lo = max(0, t - D)
        self._latest[lo - self._base:i + 1] = q[t - lo::-1]
        changed = set()
        if s.trigger == "scan":
            while True:
                span = self._scan_candidate(t)
                if span is None:
                    break
                changed.add(self._open_or_move(*span, t))
        else:
            if run_length_probs is not None:
                mass = float(np.sum(np.asarray(run_length_probs)[:W]))
            else:
                mass = float(np.sum(run_length_head(q, self._hist, t, W)))
            if W > 1:
                self._hist[t % (W - 1)] = q[:W - 1]
            if not self.armed and mass < s.off_threshold:
                self.armed = True
            if self.armed and mass >= s.on_threshold:
                self.armed = False
                span = self._free_run(t, max(1, t - W + 1), t)
                if span is not None:
                    changed.add(self._open_or_move(*span, t))
        out: list[BoundaryEvent] = []
        still_open = []
        for e in self.open:
            final = t >= e.end + D
            ev = self._publish(e, t, final, force=e.id in changed)
            if ev is not None:
                out.append(ev)
            if not final:
                still_open.append(e)
        self.open = still_open
        self.t = t + 1
        return out

    def flush(self) -> list[BoundaryEvent]:
        """End of stream: finalise the open events with the marginals they have (lags below D)."""
        out = [self._publish(e, self.t - 1, final=True, force=True) for e in self.open]
        self.open = []
        return out

    # ---- internals ----------------------------------------------------------------------------------------

    def _scan_candidate(self, t: int) -> tuple[int, int] | None:
        """The heaviest candidate span centred in [t - D, t], if its mass reaches on_threshold.

        The candidate span of a free centre f is the run of free frames around f inside [f - (W-1)//2, f + W//2]
        (cut at owned frames, frame 0 and t), so its mass is exactly what the opened or moved event will have."""
        s = self.settings
        h0, h1 = (s.window - 1) // 2, s.window // 2
        g0 = max(0, t - s.lag - h0)
        i0, i1 = g0 - self._base, t + 1 - self._base
        # no window can reach the threshold (most frames): one compiled pass, the same sum as csum[-1] below
        if free_mass(self._owner, self._latest, i0, i1) < s.on_threshold:
            return None
        free = self._owner[i0:i1] == _FREE           # (frame 0 is owned by _FRAME0)
        csum = np.concatenate(([0.0], np.cumsum(np.where(free, self._latest[i0:i1], 0.0))))
        n = free.size
        idx = np.arange(n)
        last_owned = np.maximum.accumulate(np.where(free, -1, idx))                 # <= i, or -1
        next_owned = np.minimum.accumulate(np.where(free, n, idx)[::-1])[::-1]      # >= i, or n
        c = np.flatnonzero(free[max(1, t - s.lag) - g0:]) + (max(1, t - s.lag) - g0)  # free centres
        if c.size == 0:
            return None
        a = np.maximum(c - h0, last_owned[c] + 1)
        b = np.minimum(c + h1, next_owned[c] - 1)
        mass = csum[b + 1] - csum[a]
        best = mass.max()
        if best < s.on_threshold:
            return None
        # ties (a single heavy frame lies in several windows): the centre with the largest own marginal, then
        # the earliest, so that the span is centred on the mass
        tied = np.flatnonzero(mass == best)
        k = int(tied[np.argmax(self._latest[i0 + c[tied]])])
        return g0 + int(a[k]), g0 + int(b[k])

    def _free_run(self, f: int, lo: int, hi: int) -> tuple[int, int] | None:
        """The run of unowned frames in [lo, hi] that contains f."""
        owner, base = self._owner, self._base
        if f < 1 or owner[f - base] != _FREE:
            return None
        a = f
        while a - 1 >= lo and owner[a - 1 - base] == _FREE:
            a -= 1
        b = f
        while b + 1 <= hi and owner[b + 1 - base] == _FREE:
            b += 1
        return a, b

    def _claim(self, a: int, b: int, owner: int) -> None:
        self._owner[a - self._base:b + 1 - self._base] = owner

    def _open_or_move(self, a: int, b: int, t: int) -> int:
        s = self.settings
        for e in self.open:
            near = e.anchor_start - s.window <= b and a <= e.anchor_end + s.window
            if near and self._mass(e) < s.on_threshold:
                self._claim(e.start, e.end, _FREE)
                self._claim(a, b, e.id)
                e.start, e.end = a, b
                return e.id
        e = _OpenEvent(self.next_id, a, b)
        self.next_id += 1
        self._claim(a, b, e.id)
        self.open.append(e)
        return e.id

    def _values(self, e: _OpenEvent) -> np.ndarray:
        return self._latest[e.start - self._base:e.end + 1 - self._base]

    def _mass(self, e: _OpenEvent) -> float:
        return min(1.0, max(0.0, float(self._values(e).sum())))

    def _publish(self, e: _OpenEvent, t: int, final: bool, force: bool = False) -> BoundaryEvent | None:
        s = self.settings
        vals = self._values(e)
        frame = e.start + int(np.argmax(vals))
        p = min(1.0, max(0.0, float(vals.sum())))
        confirmed = p >= s.confirm_threshold
        if not (final or force or e.revision < 0 or abs(frame - e.frame) >= s.revise_shift
                or confirmed != e.confirmed or abs(p - e.p) >= s.revise_delta):
            return None
        e.frame, e.p, e.confirmed = frame, p, confirmed
        e.revision += 1
        return BoundaryEvent(e.id, frame, s.t0 + frame * s.dt, p, e.revision, final, confirmed, t)

    # ---- checkpoints --------------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to continue exactly (ints and numpy arrays)."""
        return {
            "t": self.t, "armed": int(self.armed), "next_id": self.next_id, "base": self._base,
            "latest": self._latest.copy(), "owner": self._owner.copy(), "history": self._hist.copy(),
            "open_ints": np.array([[e.id, e.start, e.end, e.anchor_start, e.anchor_end, e.frame, e.revision,
                                    int(e.confirmed)] for e in self.open], dtype=np.int64).reshape(len(self.open), 8),
            "open_p": np.array([e.p for e in self.open], dtype=np.float64),
        }

    @classmethod
    def from_state(cls, settings: EventSettings, state: dict) -> "BoundaryEventDetector":
        det = cls(settings)
        det.t, det.armed, det.next_id = int(state["t"]), bool(state["armed"]), int(state["next_id"])
        det._base = int(state["base"])
        det._latest[...] = state["latest"]
        det._owner[...] = state["owner"]
        det._hist[...] = state["history"]
        for row, p in zip(state["open_ints"], state["open_p"]):
            id_, start, end, anchor_start, anchor_end, frame, revision, confirmed = (int(v) for v in row)
            e = _OpenEvent(id_, start, end)
            e.anchor_start, e.anchor_end = anchor_start, anchor_end
            e.frame, e.p, e.revision, e.confirmed = frame, float(p), revision, bool(confirmed)
            det.open.append(e)
        return det
