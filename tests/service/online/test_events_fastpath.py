"""The compiled BoundaryEventDetector publishes bitwise what the plain-numpy implementation it replaced did.

``ReferenceDetector`` below is that implementation (service/online/boundary_detector.py before the compiled path), kept
verbatim apart from its two compiled helpers, here in plain Python. Random and realistic q sequences (engine
output, boundaries whose mass builds up, spreads and moves, dense noise that opens an event every few frames),
random settings and both triggers go through both, fed as a block, in chunks or frame by frame (with and without
the engine's run-length probabilities); ids, frames, times, p (to the bit), revisions, flags and order must agree.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.online.boundary_detector import (TRIGGERS, BoundaryEvent, BoundaryEventDetector, EventSettings,
                                          _pairwise_sum)

_FREE, _FRAME0 = -1, -2


# ---- the reference: the implementation before the compiled path ----------------------------------------------
def ref_free_mass(owner, latest, i0, i1):
    total = 0.0
    for i in range(i0, i1):
        if owner[i] == _FREE:
            total += float(latest[i])
    return total


def ref_run_length_head(q, history, t, W):
    p = np.zeros(W)
    for d in range(min(W - 1, t) + 1):
        acc = float(q[d])
        for r in range(d):
            acc -= float(p[r]) * float(history[(t - r - 1) % (W - 1), d - r - 1])
        p[d] = acc
    return p


class RefOpenEvent:
    __slots__ = ("id", "start", "end", "anchor_start", "anchor_end", "frame", "p", "revision", "confirmed")

    def __init__(self, id_, start, end):
        self.id, self.start, self.end = id_, start, end
        self.anchor_start, self.anchor_end = start, end
        self.frame, self.p, self.revision, self.confirmed = start, 0.0, -1, False


class ReferenceDetector:
    def __init__(self, settings: EventSettings):
        self.settings = s = settings
        self.t = 0
        self.armed = False
        self.next_id = 0
        self.open: list[RefOpenEvent] = []
        self._n = s.lag + s.window + 1
        self._base = 0
        self._latest = np.zeros(2 * self._n)
        self._owner = np.full(2 * self._n, _FREE, dtype=np.int64)
        self._hist = np.zeros((max(s.window - 1, 1), max(s.window - 1, 1)))

    def feed_block(self, first_frame, Q):
        out = []
        for i in range(Q.shape[0]):
            out.extend(self.feed(first_frame + i, Q[i]))
        return out

    def feed(self, frame, q, run_length_probs=None):
        s = self.settings
        D, W, N = s.lag, s.window, self._n
        if frame != self.t:
            raise ValueError(f"expected frame {self.t}, got {frame} (feed every frame once, in order)")
        q = np.asarray(q, dtype=np.float64)
        if q.ndim != 1 or q.shape[0] < D + 1:
            raise ValueError(f"q must hold q_t(0..{D}) at least, got shape {q.shape}")
        t = frame
        if t - self._base >= 2 * N:
            self._latest[:N] = self._latest[N:]
            self._owner[:N] = self._owner[N:]
            self._owner[N:] = _FREE
            self._base += N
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
                mass = float(np.sum(ref_run_length_head(q, self._hist, t, W)))
            if W > 1:
                self._hist[t % (W - 1)] = q[:W - 1]
            if not self.armed and mass < s.off_threshold:
                self.armed = True
            if self.armed and mass >= s.on_threshold:
                self.armed = False
                span = self._free_run(t, max(1, t - W + 1), t)
                if span is not None:
                    changed.add(self._open_or_move(*span, t))
        out = []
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

    def flush(self):
        out = [self._publish(e, self.t - 1, final=True, force=True) for e in self.open]
        self.open = []
        return out

    def _scan_candidate(self, t):
        s = self.settings
        h0, h1 = (s.window - 1) // 2, s.window // 2
        g0 = max(0, t - s.lag - h0)
        i0, i1 = g0 - self._base, t + 1 - self._base
        if ref_free_mass(self._owner, self._latest, i0, i1) < s.on_threshold:
            return None
        free = self._owner[i0:i1] == _FREE
        csum = np.concatenate(([0.0], np.cumsum(np.where(free, self._latest[i0:i1], 0.0))))
        n = free.size
        idx = np.arange(n)
        last_owned = np.maximum.accumulate(np.where(free, -1, idx))
        next_owned = np.minimum.accumulate(np.where(free, n, idx)[::-1])[::-1]
        c = np.flatnonzero(free[max(1, t - s.lag) - g0:]) + (max(1, t - s.lag) - g0)
        if c.size == 0:
            return None
        a = np.maximum(c - h0, last_owned[c] + 1)
        b = np.minimum(c + h1, next_owned[c] - 1)
        mass = csum[b + 1] - csum[a]
        best = mass.max()
        if best < s.on_threshold:
            return None
        tied = np.flatnonzero(mass == best)
        k = int(tied[np.argmax(self._latest[i0 + c[tied]])])
        return g0 + int(a[k]), g0 + int(b[k])

    def _free_run(self, f, lo, hi):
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

    def _claim(self, a, b, owner):
        self._owner[a - self._base:b + 1 - self._base] = owner

    def _open_or_move(self, a, b, t):
        s = self.settings
        for e in self.open:
            near = e.anchor_start - s.window <= b and a <= e.anchor_end + s.window
            if near and self._mass(e) < s.on_threshold:
                self._claim(e.start, e.end, _FREE)
                self._claim(a, b, e.id)
                e.start, e.end = a, b
                return e.id
        e = RefOpenEvent(self.next_id, a, b)
        self.next_id += 1
        self._claim(a, b, e.id)
        self.open.append(e)
        return e.id

    def _values(self, e):
        return self._latest[e.start - self._base:e.end + 1 - self._base]

    def _mass(self, e):
        return min(1.0, max(0.0, float(self._values(e).sum())))

    def _publish(self, e, t, final, force=False):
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

    def get_state(self):
        return {
            "t": self.t, "armed": int(self.armed), "next_id": self.next_id, "base": self._base,
            "latest": self._latest.copy(), "owner": self._owner.copy(), "history": self._hist.copy(),
            "open_ints": np.array([[e.id, e.start, e.end, e.anchor_start, e.anchor_end, e.frame, e.revision,
                                    int(e.confirmed)] for e in self.open], dtype=np.int64).reshape(len(self.open), 8),
            "open_p": np.array([e.p for e in self.open], dtype=np.float64),
        }

    @classmethod
    def from_state(cls, settings, state):
        det = cls(settings)
        det.t, det.armed, det.next_id = int(state["t"]), bool(state["armed"]), int(state["next_id"])
        det._base = int(state["base"])
        det._latest[...] = state["latest"]
        det._owner[...] = state["owner"]
        det._hist[...] = state["history"]
        for row, p in zip(state["open_ints"], state["open_p"]):
            id_, start, end, anchor_start, anchor_end, frame, revision, confirmed = (int(v) for v in row)
            e = RefOpenEvent(id_, start, end)
            e.anchor_start, e.anchor_end = anchor_start, anchor_end
            e.frame, e.p, e.revision, e.confirmed = frame, float(p), revision, bool(confirmed)
            det.open.append(e)
        return det


# ---- inputs --------------------------------------------------------------------------------------------------
def exact(pubs):
    """Publications with their floats to the bit and the field types (a numpy int where an int was is a change)."""
    return [(e.id, e.frame, e.time.hex(), e.p.hex(), e.revision, e.final, e.confirmed, e.emitted_at,
             tuple(type(v).__name__ for v in (e.id, e.frame, e.time, e.p, e.revision, e.final, e.confirmed,
                                              e.emitted_at))) for e in pubs]


ENGINE_DT, ENGINE_LAG = 1 / 30, 43


@lru_cache(maxsize=1)
def engine_q() -> np.ndarray:
    """The engine's q_t(0..43) on a piecewise-cubic stream (a new random cubic every 0.3-1.2 s), 900 frames."""
    rng = np.random.default_rng(11)
    T, L = 900, 3
    X = np.empty((T, L))
    a = 0
    while a < T:
        n = int(rng.uniform(0.3, 1.2) / ENGINE_DT)
        t = np.arange(n)[:, None] * ENGINE_DT
        c = rng.normal(0, 1, (4, L)) * np.array([0.5, 1.0, 2.0, 2.0])[:, None]
        X[a:a + n] = (c[0] + c[1] * t + c[2] * t ** 2 + c[3] * t ** 3)[:T - a]
        a += n
    X += rng.normal(0, 0.02, X.shape)
    seg = OnlineSegmenter(GaussWishartPoly(dims=L, order=3, dt=ENGINE_DT), hazard=ENGINE_DT, lag=ENGINE_LAG,
                          max_hypotheses=64)
    return seg.run(X)


def moving_boundaries(rng, T: int, cols: int) -> np.ndarray:
    """q_t(d) of boundaries whose mass builds up with the lag, spreads over neighbours, sometimes moves a few
    frames or fades (moves and retractions), on a background of small marginals."""
    marg = rng.random((T, cols)) ** 4 * rng.uniform(0.0, 0.05)        # marg[t, d]: frame t - d seen at t
    b = int(rng.integers(1, 20))
    while b < T:
        final = rng.uniform(0.2, 1.0)
        spread = rng.dirichlet(np.ones(3) * rng.uniform(0.3, 3))      # frames b-1, b, b+1
        tau = rng.uniform(0.5, 8)
        move_at, shift = int(rng.integers(1, cols + 5)), int(rng.integers(-3, 4))
        fade_at = int(rng.integers(1, 3 * cols)) if rng.random() < 0.3 else cols + 1
        for d in range(cols):
            for j, w in zip((-1, 0, 1), spread):
                f = b + j + (shift if d >= move_at else 0)
                t = f + d
                if 0 < f < T and t < T:
                    m = final * (1 - np.exp(-(d + 1) / tau)) * (0.2 if d >= fade_at else 1.0)
                    marg[t, d] += w * m
        b += int(rng.integers(3, 45))
    return np.minimum(marg, 1.0)


def q_sequence(kind: str, rng, T: int, cols: int) -> np.ndarray:
    if kind == "engine":
        Q = engine_q()
        start = int(rng.integers(0, Q.shape[0] - T + 1))
        return Q[start:start + T, :cols]          # a column slice: not C-ordered, like a wider engine lag
    if kind == "boundaries":
        return moving_boundaries(rng, T, cols)
    if kind == "dense":                          # an event every few frames, many moves
        return rng.random((T, cols)) ** rng.uniform(1, 6) * rng.uniform(0.05, 1.0)
    Q = np.zeros((T, cols))                      # "spikes": isolated single-frame masses, exact ties
    hit = rng.random(Q.shape) < rng.uniform(0.01, 0.1)
    Q[hit] = rng.choice([0.25, 0.5, 0.6, 1.0], size=int(hit.sum()))
    return Q


@st.composite
def cases(draw):
    trigger = draw(st.sampled_from(TRIGGERS))
    lag = draw(st.integers(0, 40))
    window = draw(st.integers(1, lag + 1))
    on = draw(st.floats(0.05, 1.0))
    s = EventSettings(lag=lag, window=window, on_threshold=on, off_threshold=on * draw(st.floats(0.0, 1.0)),
                      confirm_threshold=draw(st.floats(0.05, 1.0)), revise_delta=draw(st.floats(0.01, 0.6)),
                      revise_shift=draw(st.integers(1, 6)), trigger=trigger, dt=ENGINE_DT,
                      t0=draw(st.sampled_from([0.0, 12.5])))
    kind = draw(st.sampled_from(["engine", "boundaries", "dense", "spikes"]))
    T = draw(st.integers(1, 260))
    cols = lag + 1 + draw(st.integers(0, 3))
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    return s, q_sequence(kind, rng, T, cols), rng


# ---- the property --------------------------------------------------------------------------------------------
@settings(max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(cases(), st.sampled_from(["block", "chunks", "frames", "frames+rl"]))
def test_compiled_path_publishes_bitwise_what_the_reference_does(case, feeding):
    s, Q, rng = case
    T = Q.shape[0]
    rl = [rng.random(int(rng.integers(0, s.window + 3))) ** 3 for _ in range(T)] if feeding == "frames+rl" else None
    ref = ReferenceDetector(s)
    want = [e for t in range(T) for e in ref.feed(t, Q[t], None if rl is None else rl[t])] + ref.flush()
    det = BoundaryEventDetector(s)
    if feeding == "block":
        got = det.feed_block(0, Q)
    elif feeding == "chunks":
        got, t = [], 0
        while t < T:
            n = int(rng.integers(1, 40))
            got += det.feed_block(t, Q[t:t + n])
            t += n
    else:
        got = [e for t in range(T) for e in det.feed(t, Q[t], None if rl is None else rl[t])]
    got += det.flush()
    assert exact(got) == exact(want)
    assert det.t == ref.t == T


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(cases(), st.floats(0.0, 1.0))
def test_checkpoints_cross_between_the_implementations(case, where):
    """The state is the same as before: a checkpoint written by either continues exactly in the other."""
    s, Q, _ = case
    T = Q.shape[0]
    cut = int(where * T)
    ref = ReferenceDetector(s)
    want = ref.feed_block(0, Q) + ref.flush()
    first = BoundaryEventDetector(s)
    got = first.feed_block(0, Q[:cut])
    middle = ReferenceDetector.from_state(s, first.get_state())
    mid = min(T, cut + 9)
    got += middle.feed_block(cut, Q[cut:mid])
    last = BoundaryEventDetector.from_state(s, middle.get_state())
    got += last.feed_block(mid, Q[mid:]) + last.flush()
    assert exact(got) == exact(want)


# ---- the corners the random cases reach rarely ---------------------------------------------------------------
@pytest.mark.parametrize("trigger", TRIGGERS)
def test_windows_over_128_frames_sum_as_numpy_does(trigger):
    """Spans longer than numpy's 128-value pairwise block: p and the masses keep numpy's summation tree."""
    rng = np.random.default_rng(3)
    s = EventSettings(lag=300, window=250, trigger=trigger, on_threshold=0.8, revise_delta=0.01)
    Q = rng.random((900, 301)) * 0.008
    # trigger="recent": run-length probabilities whose P(r_t < W) (a 250-value sum) rises above on_threshold
    # and falls below off_threshold in turn
    rl = [rng.random(260) * (0.01 if (t // 40) % 2 else 1e-4) for t in range(900)]
    ref = ReferenceDetector(s)
    want = [e for t in range(900) for e in ref.feed(t, Q[t], rl[t])] + ref.flush()
    det = BoundaryEventDetector(s)
    got, longest = [], 0
    for t in range(900):
        got += det.feed(t, Q[t], rl[t])
        longest = max([longest] + [e.end - e.start + 1 for e in det.open])
    got += det.flush()
    assert exact(got) == exact(want)
    assert len(want) >= 5
    if trigger == "scan":       # (the recent trigger's long sum is P(r_t < W) over 250 values)
        assert longest > 128


def test_pairwise_sum_is_numpys_sum():
    rng = np.random.default_rng(5)
    for n in [0, 1, 7, 8, 9, 15, 16, 17, 127, 128, 129, 135, 136, 255, 256, 257, 1000, 1031, 4099]:
        x = rng.random(n + 3) * 10.0 ** rng.integers(-6, 3, n + 3)
        assert _pairwise_sum(x, 3, n).hex() == float(x[3:].sum()).hex(), n


def test_a_block_that_publishes_more_than_the_table_holds():
    """One feed_block call publishing far more than the 4N-row publication table: the table is emptied and
    the call resumed where it stopped, with the same publications as frame by frame."""
    rng = np.random.default_rng(8)
    s = EventSettings(lag=2, window=1, revise_delta=0.01)         # N = 4: 16 rows
    Q = rng.random((500, 3))
    got = BoundaryEventDetector(s).feed_block(0, Q)
    frame_by_frame = BoundaryEventDetector(s)
    want = [e for t in range(Q.shape[0]) for e in frame_by_frame.feed(t, Q[t])]
    assert len(got) > 300
    assert exact(got) == exact(want)
    ref = ReferenceDetector(s)
    assert exact(got) == exact(ref.feed_block(0, Q))


def test_inputs_of_other_types_and_layouts_give_the_same_events():
    rng = np.random.default_rng(9)
    s = EventSettings(lag=6, window=4)
    Q = moving_boundaries(rng, 200, 10)
    want = BoundaryEventDetector(s).feed_block(0, Q)
    assert len(want) > 10
    fortran = BoundaryEventDetector(s).feed_block(0, np.asfortranarray(Q))
    as_lists = BoundaryEventDetector(s).feed_block(0, Q.tolist())
    det = BoundaryEventDetector(s)
    strided = [e for t in range(200) for e in det.feed(t, Q[t, ::-1][::-1])]
    det = BoundaryEventDetector(s)
    listed = [e for t in range(200) for e in det.feed(t, list(Q[t]))]
    assert exact(fortran) == exact(as_lists) == exact(strided) == exact(listed) == exact(want)
    ref = ReferenceDetector(s)
    Q32 = Q.astype(np.float32)
    assert exact(BoundaryEventDetector(s).feed_block(0, Q32)) == exact(ref.feed_block(0, Q32))


def test_checks_and_views_are_unchanged():
    s = EventSettings(lag=3, window=2)
    det = BoundaryEventDetector(s)
    with pytest.raises(ValueError, match="expected frame 0, got 1"):
        det.feed_block(1, np.zeros((2, 4)))
    with pytest.raises(ValueError, match=r"q must hold q_t\(0..3\) at least, got shape \(3,\)"):
        det.feed_block(0, np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"got shape \(3,\)"):
        det.feed(0, np.zeros(3))
    assert det.feed_block(5, np.zeros((0, 4))) == []                  # an empty block is no frame at all
    Q = np.zeros((6, 4))
    Q[3:, :] = 0.9
    det.feed_block(0, Q)
    assert det.t == 6 and det.next_id >= 1 and not det.armed
    (e,) = det.open[:1]
    assert (e.id, e.revision, e.start <= e.frame <= e.end) == (0, 0, True)
