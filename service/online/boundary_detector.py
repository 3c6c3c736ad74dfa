"""Boundary events: when the service announces a boundary, where, and how it revises and settles it.

After every frame t the engine gives the bounded-lag marginals q_t(d) = P(frame t-d starts a segment | x_0..x_t),
d = 0..D. The marginal of a clear boundary is often spread over two or three neighbouring frames, none of them
reaching 0.5, and nothing is known before D frames have passed; ``BoundaryEventDetector`` announces as soon as
the evidence is there, locates, revises and settles instead. The rules (opening, moving, revisions, final
events) are specified in docs/algorithms.md, "Boundary events: the rules"; this module implements them exactly.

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
``DEFAULT_LAG_S`` and ``DEFAULT_WINDOW_S`` are where the final events agree closely with the offline exact
segmentation while the first publication still comes soon after the boundary; the measurements behind them,
and what shorter lags cost, are in docs/decisions/event-detector.md.

Input: ``feed(frame, q, run_length_probs=None)`` per frame, ``feed_update(BoundaryUpdate)``, or
``feed_block(first_frame, Q)`` with the q vectors ``OnlineSegmenter.run`` returns (the engine's lag may exceed D:
only q_t(0..D) is used). trigger="scan" needs only q. trigger="recent" uses the run-length probabilities when given,
otherwise recovers P(r_t = r), r < W, from the q vectors by the engine's lag recursion solved for P(r_t = r)
(exact up to rounding). Cost per frame: O(D + W) for the scan (O(W) for "recent", O(W^2) when it recovers the
run-length probabilities), plus O(W) per open event, all in one compiled call per ``feed`` or ``feed_block``
(feeding a block amortises the call). Deterministic: the same input gives the same events;
``get_state``/``from_state`` continue exactly; the state's layout is part of the checkpoint format.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, types

#: Defaults in seconds (why: docs/decisions/event-detector.md).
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
    """A snapshot of one open event (``BoundaryEventDetector.open``); the detector keeps them as array rows."""
    __slots__ = ("id", "start", "end", "anchor_start", "anchor_end", "frame", "p", "revision", "confirmed")

    def __init__(self, id_: int, start: int, end: int):
        self.id, self.start, self.end = id_, start, end
        self.anchor_start, self.anchor_end = start, end     # the span it opened with: it moves only near it
        self.frame, self.p, self.revision, self.confirmed = start, 0.0, -1, False


@njit(cache=True)
def free_mass(owner: np.ndarray, latest: np.ndarray, i0: int, i1: int) -> float:
    """sum of latest[i] over the unowned frames i0 <= i < i1, added in order (bitwise np.cumsum's last value)."""
    total = 0.0
    for i in range(i0, i1):
        if owner[i] == _FREE:
            total += latest[i]
    return total


@njit(cache=True)
def _run_length_head_into(q, history, row_len, t, W, p) -> None:
    """``run_length_head`` into p[:W], history flat (row s at [s * row_len, (s + 1) * row_len)): no allocation,
    the compiled path calls it every frame."""
    for d in range(W):
        p[d] = 0.0
    for d in range(min(W - 1, t) + 1):
        acc = q[d]
        for r in range(d):
            acc -= p[r] * history[((t - r - 1) % (W - 1)) * row_len + d - r - 1]
        p[d] = acc


@njit(cache=True)
def run_length_head(q: np.ndarray, history: np.ndarray, t: int, W: int) -> np.ndarray:
    """P(r_t = r) for r = 0..W-1 from q_t and earlier q vectors, by the engine's lag recursion
        q_t(d) = P(r_t = d) + sum_{r<d} P(r_t = r) q_{t-r-1}(d-r-1)
    solved for P(r_t = d) in increasing d; ``history[s % (W-1)]`` holds q_s(0..W-2) for s = t-W+1..t-1."""
    p = np.empty(W)
    h = np.ascontiguousarray(history)
    _run_length_head_into(q, h.reshape(h.size), h.shape[1], t, W, p)
    return p


# ---- the compiled per-frame path ----------------------------------------------------------------------------
# Every frame is one compiled call (``_feed_rows`` for a block, ``_feed_frame`` for one q vector) that does all
# of it: the buffer shift, the newest marginals, the trigger, the moves, the publication decisions of the open
# events. Python only checks the input and turns the publications the call wrote into ``BoundaryEvent`` values,
# so a frame that publishes nothing (most) costs the call, a few checks and no allocation. A call to a numba
# function pays ~50 ns per argument, so the whole state is one int64 buffer (the float arrays live in it too,
# read through ``state.view(np.float64)``), cut into named 1-D views by ``_carve``: inlined, because slices made
# in another function and returned (or a reshape) cost ~100 ns a frame. Tables (events, publications) are flat,
# row k read through ``_row``.
#
# Bitwise parity with the plain-numpy implementation this replaced (tests/service/online/test_events_fastpath.py
# keeps it as the reference): every sum is formed in the order numpy formed it. Span sums (p, an event's mass, the "recent"
# trigger's P(r_t < W)) were ``ndarray.sum()``: numpy's pairwise summation, reproduced by ``_pairwise_sum``; the
# scan's running sums were ``np.cumsum``: left to right. Ties resolve as np.argmax and mass.max() did.

# State header: settings and counters (ints), then settings (floats, in the float view).
_I_LAG, _I_WINDOW, _I_SHIFT, _I_SCAN, _I_BASE, _I_NEXT_ID, _I_ARMED, _I_N_OPEN, _I_N_PUBS, _I_ROWS_DONE = range(10)
_F_ON, _F_OFF, _F_CONFIRM, _F_DELTA = range(10, 14)
_HEADER = 14
# columns of an open event's row; the first 8 are the checkpoint's "open_ints" row, FORCED is scratch: the event
# opened or moved during this frame and is published whatever its change
_E_ID, _E_START, _E_END, _E_ANCHOR_START, _E_ANCHOR_END, _E_FRAME, _E_REVISION, _E_CONFIRMED, _E_FORCED = range(9)
_E_COLS = 9
# columns of a publication's row (its p goes to pub_p)
_P_ID, _P_FRAME, _P_REVISION, _P_FINAL, _P_CONFIRMED, _P_EMITTED_AT = range(6)
_P_COLS = 6
# publication rows per buffer frame N: a frame publishes at most N - 1 (one per open event), so a block call
# runs frames while N rows are left, then Python empties the table and calls again
_PUBS_PER_N = 4


def _layout(lag: int, window: int) -> tuple[int, int, int]:
    """(N, rows of the publication table, history row length) of a detector's state."""
    n = lag + window + 1
    return n, _PUBS_PER_N * n, max(window - 1, 1)


def _state_size(lag: int, window: int) -> int:
    """Slots of the state buffer: the header and the arrays ``_carve_state`` cuts, in its order."""
    n, m, w1 = _layout(lag, window)
    return _HEADER + 2 * n + n + m + w1 * w1 + (n + 1) + 2 * n + n * _E_COLS + m * _P_COLS


def _carve_state(state: np.ndarray):
    """The named arrays inside the state buffer, as 1-D views (compiled and inlined as ``_carve``):
    floats: latest (2N): frame g at index g - base; event_p (N); pub_p (M); history (W-1 rows of W-1):
    trigger="recent"'s q rows; scratch (N + 1): the scan's running sums, P(r_t = r) for r < W.
    ints: owner (2N): like latest; events (N rows of _E_COLS): the open events, rows 0..n_open-1 in the order
    they opened; pubs (M rows of _P_COLS): the publications of the current call."""
    fl = state.view(np.float64)
    n = state[_I_LAG] + state[_I_WINDOW] + 1
    m = _PUBS_PER_N * n
    w1 = max(state[_I_WINDOW] - 1, 1)
    i = _HEADER
    latest = fl[i:i + 2 * n]
    i += 2 * n
    event_p = fl[i:i + n]
    i += n
    pub_p = fl[i:i + m]
    i += m
    history = fl[i:i + w1 * w1]
    i += w1 * w1
    scratch = fl[i:i + n + 1]
    i += n + 1
    owner = state[i:i + 2 * n]
    i += 2 * n
    events = state[i:i + n * _E_COLS]
    i += n * _E_COLS
    pubs = state[i:i + m * _P_COLS]
    return fl, latest, owner, events, event_p, pubs, pub_p, history, scratch


_carve = njit(inline="always")(_carve_state)

# Explicit signatures for the helpers called from several places: a constant argument (0, True, _FREE) would
# otherwise compile one more specialization of the function (numba types a constant as a literal), and each
# costs ~0.5 s of cold start. The arrays are the 1-D contiguous views of ``_carve``.
_F1, _I1 = types.float64[::1], types.int64[::1]


@njit(inline="always")
def _row(table, k, cols):
    """Row k of a flat table with ``cols`` columns (a view)."""
    return table[k * cols:(k + 1) * cols]


@njit(types.float64(_F1, types.int64, types.int64), cache=True)
def _pairwise_block(x: np.ndarray, i0: int, n: int) -> float:
    """numpy's float64 sum of a contiguous run of n <= 128 values (below 8 in order, else 8 accumulators)."""
    if n < 8:
        res = 0.0
        for i in range(i0, i0 + n):
            res += x[i]
        return res
    r0, r1, r2, r3 = x[i0], x[i0 + 1], x[i0 + 2], x[i0 + 3]
    r4, r5, r6, r7 = x[i0 + 4], x[i0 + 5], x[i0 + 6], x[i0 + 7]
    i = 8
    while i < n - n % 8:
        j = i0 + i
        r0 += x[j]
        r1 += x[j + 1]
        r2 += x[j + 2]
        r3 += x[j + 3]
        r4 += x[j + 4]
        r5 += x[j + 5]
        r6 += x[j + 6]
        r7 += x[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += x[i0 + i]
        i += 1
    return res


@njit(types.float64(_F1, types.int64, types.int64), cache=True)
def _pairwise_sum(x: np.ndarray, i0: int, n: int) -> float:
    """sum of x[i0:i0+n] exactly as numpy's float64 ``sum`` adds a contiguous run (pairwise summation,
    numpy/_core/src/umath/loops_utils.h.src): a run of <= 128 is one block (``_pairwise_block``), a longer one
    is sum(first n2) + sum(rest), n2 = n // 2 rounded down to a multiple of 8. numpy recurses; this walks the
    same tree with an explicit stack, because numba cannot link a recursive function into cached callers."""
    if n <= 128:
        return _pairwise_block(x, i0, n)
    start = np.empty(64, dtype=np.int64)      # the tree is at most log2(n) deep
    length = np.empty(64, dtype=np.int64)
    left_sum = np.empty(64)
    left_done = np.zeros(64, dtype=np.bool_)
    top = 0
    start[0], length[0], left_done[0] = i0, n, False
    while True:
        # stack[top] is a node not visited yet: descend through left halves down to a block
        while length[top] > 128:
            n2 = length[top] // 2
            n2 -= n2 % 8
            start[top + 1], length[top + 1], left_done[top + 1] = start[top], n2, False
            top += 1
        value = _pairwise_block(x, start[top], length[top])
        # hand the value up: a parent waiting for its left half stores it and visits its right half next;
        # a parent with both halves is summed and handed up in turn
        while True:
            if top == 0:
                return value
            top -= 1
            if not left_done[top]:
                n2 = length[top] // 2
                n2 -= n2 % 8
                left_sum[top], left_done[top] = value, True
                start[top + 1], length[top + 1], left_done[top + 1] = start[top] + n2, length[top] - n2, False
                top += 1
                break
            value = left_sum[top] + value


@njit(cache=True)
def _clamp01(x: float) -> float:
    """min(1.0, max(0.0, x)) with Python's argument order (NaN handling included), compiled."""
    x = x if x > 0.0 else 0.0
    return x if x < 1.0 else 1.0


@njit(cache=True)
def _argmax(x: np.ndarray, i0: int, i1: int) -> int:
    """np.argmax(x[i0:i1]): the first largest value (the first NaN if any)."""
    k, best = 0, x[i0]
    if best != best:
        return 0
    for i in range(i0 + 1, i1):
        v = x[i]
        if v != v:
            return i - i0
        if v > best:
            k, best = i - i0, v
    return k


@njit(cache=True)
def _scan_candidate(t, lag, window, on, base, latest, owner, csum):
    """The heaviest candidate span (a, b) centred in [t - D, t] if its mass reaches on_threshold, else (-1, -1).

    The candidate span of a free centre f is the run of free frames around f inside [f - (W-1)//2, f + W//2]
    (cut at owned frames, frame 0 and t), so its mass is exactly what the opened or moved event will have. Ties
    (a single heavy frame lies in several windows): the centre with the largest own marginal, then the earliest,
    so that the span is centred on the mass."""
    h0, h1 = (window - 1) // 2, window // 2
    g0 = max(0, t - lag - h0)
    i0, i1 = g0 - base, t + 1 - base
    # no window can reach the threshold (most frames): one pass, the same sum as csum[n] below
    if free_mass(owner, latest, i0, i1) < on:
        return -1, -1
    n = i1 - i0
    # csum[j] = mass of the free frames among the first j of the range (frame 0 is owned by _FRAME0)
    csum[0] = 0.0
    for j in range(n):
        v = latest[i0 + j] if owner[i0 + j] == _FREE else 0.0
        csum[j + 1] = v if j == 0 else csum[j] + v
    best, best_own, ka, kb = -np.inf, 0.0, -1, -1
    run_start, run_end = 0, -1          # the run of free frames holding the current centre
    for c in range(max(1, t - lag) - g0, n):
        if owner[i0 + c] != _FREE:
            continue
        if c > run_end:                 # a new run of free frames: find its ends once
            run_start = c
            while run_start > 0 and owner[i0 + run_start - 1] == _FREE:
                run_start -= 1
            run_end = c
            while run_end + 1 < n and owner[i0 + run_end + 1] == _FREE:
                run_end += 1
        a, b = max(c - h0, run_start), min(c + h1, run_end)
        mass = csum[b + 1] - csum[a]
        own = latest[i0 + c]
        if ka < 0 or mass > best or (mass == best and own > best_own):
            best, best_own, ka, kb = mass, own, a, b
    if ka < 0 or best < on:
        return -1, -1
    return g0 + ka, g0 + kb


@njit(cache=True)
def _free_run(f, lo, hi, base, owner):
    """The run (a, b) of unowned frames in [lo, hi] that contains f, else (-1, -1)."""
    if f < 1 or owner[f - base] != _FREE:
        return -1, -1
    a = f
    while a - 1 >= lo and owner[a - 1 - base] == _FREE:
        a -= 1
    b = f
    while b + 1 <= hi and owner[b + 1 - base] == _FREE:
        b += 1
    return a, b


@njit(inline="always")
def _claim(owner, base, a, b, who):
    for g in range(a - base, b + 1 - base):
        owner[g] = who


@njit(cache=True)
def _open_or_move(a, b, window, on, state, latest, owner, events, event_p):
    """The first open event that opened within W frames of span [a, b] and whose mass has fallen below
    on_threshold moves there; otherwise [a, b] opens a new event (appended: rows stay in opening order)."""
    base = state[_I_BASE]
    for k in range(state[_I_N_OPEN]):
        e = _row(events, k, _E_COLS)
        near = e[_E_ANCHOR_START] - window <= b and a <= e[_E_ANCHOR_END] + window
        if near and _clamp01(_pairwise_sum(latest, e[_E_START] - base, e[_E_END] - e[_E_START] + 1)) < on:
            _claim(owner, base, e[_E_START], e[_E_END], _FREE)
            _claim(owner, base, a, b, e[_E_ID])
            e[_E_START], e[_E_END], e[_E_FORCED] = a, b, 1
            return
    k = state[_I_N_OPEN]
    e = _row(events, k, _E_COLS)
    e[_E_ID], e[_E_START], e[_E_END], e[_E_ANCHOR_START], e[_E_ANCHOR_END] = state[_I_NEXT_ID], a, b, a, b
    e[_E_FRAME], e[_E_REVISION], e[_E_CONFIRMED], e[_E_FORCED] = a, -1, 0, 1
    event_p[k] = 0.0
    _claim(owner, base, a, b, e[_E_ID])
    state[_I_NEXT_ID] += 1
    state[_I_N_OPEN] = k + 1


@njit(types.void(types.int64, types.int64, types.boolean, types.boolean, _I1, _F1, _F1, _I1, _F1, _I1, _F1),
      cache=True)
def _publish(k, t, final, force, state, fl, latest, events, event_p, pubs, pub_p):
    """Appends open event k's publication to pubs if it is due: final, forced (opened or moved now), its first,
    or its frame / p / confirmation changed enough since it was last published."""
    e = _row(events, k, _E_COLS)
    i0 = e[_E_START] - state[_I_BASE]
    n = e[_E_END] - e[_E_START] + 1
    frame = e[_E_START] + _argmax(latest, i0, i0 + n)
    p = _clamp01(_pairwise_sum(latest, i0, n))
    confirmed = p >= fl[_F_CONFIRM]
    if not (final or force or e[_E_REVISION] < 0 or abs(frame - e[_E_FRAME]) >= state[_I_SHIFT]
            or confirmed != (e[_E_CONFIRMED] != 0) or abs(p - event_p[k]) >= fl[_F_DELTA]):
        return
    e[_E_FRAME], e[_E_CONFIRMED] = frame, confirmed
    e[_E_REVISION] += 1
    event_p[k] = p
    j = state[_I_N_PUBS]
    r = _row(pubs, j, _P_COLS)
    r[_P_ID], r[_P_FRAME], r[_P_REVISION], r[_P_FINAL], r[_P_CONFIRMED], r[_P_EMITTED_AT] = (
        e[_E_ID], frame, e[_E_REVISION], final, confirmed, t)
    pub_p[j] = p
    state[_I_N_PUBS] = j + 1


@njit(cache=True)
def _step(q, rl, t, state):
    """Frame t (the body of ``BoundaryEventDetector.feed``): its publications are appended to pubs.
    rl: trigger="recent"'s P(r_t = r) from the engine; empty: recover them from q (a flag would be a constant
    argument, compiling _step twice)."""
    fl, latest, owner, events, event_p, pubs, pub_p, history, scratch = _carve(state)
    D, W = state[_I_LAG], state[_I_WINDOW]
    N = D + W + 1
    on = fl[_F_ON]
    if t - state[_I_BASE] >= 2 * N:     # keep the last N frames (all that is still needed), shift them down
        for g in range(N):
            latest[g] = latest[g + N]
            owner[g] = owner[g + N]
            owner[g + N] = _FREE
        state[_I_BASE] += N
    base = state[_I_BASE]
    # frame t enters; frames t-D..t get their newest marginal (older frames keep their lag-D value)
    owner[t - base] = _FRAME0 if t == 0 else _FREE
    for g in range(max(0, t - D), t + 1):
        latest[g - base] = q[t - g]
    if state[_I_SCAN]:
        # most frames: no window can reach the threshold, as the free mass of the whole scan range is below it
        # (this test is also _scan_candidate's first, but a call to it costs as much as the test itself)
        if free_mass(owner, latest, max(0, t - D - (W - 1) // 2) - base, t + 1 - base) >= on:
            while True:
                a, b = _scan_candidate(t, D, W, on, base, latest, owner, scratch)
                if a < 0:
                    break
                _open_or_move(a, b, W, on, state, latest, owner, events, event_p)
    else:
        if rl.shape[0]:
            mass = _pairwise_sum(rl, 0, min(W, rl.shape[0]))
        else:
            _run_length_head_into(q, history, W - 1, t, W, scratch)
            mass = _pairwise_sum(scratch, 0, W)
        if W > 1:                       # history row t % (W-1) = q_t(0..W-2)
            for d in range(W - 1):
                history[(t % (W - 1)) * (W - 1) + d] = q[d]
        if not state[_I_ARMED] and mass < fl[_F_OFF]:
            state[_I_ARMED] = 1
        if state[_I_ARMED] and mass >= on:
            state[_I_ARMED] = 0
            a, b = _free_run(t, max(1, t - W + 1), t, base, owner)
            if a >= 0:
                _open_or_move(a, b, W, on, state, latest, owner, events, event_p)
    # publish, in opening order; an event whose span has reached lag D is final and leaves the open rows
    kept = 0
    for k in range(state[_I_N_OPEN]):
        e = _row(events, k, _E_COLS)
        final = t >= e[_E_END] + D
        _publish(k, t, final, e[_E_FORCED] != 0, state, fl, latest, events, event_p, pubs, pub_p)
        e[_E_FORCED] = 0
        if not final:
            if kept != k:
                kept_row = _row(events, kept, _E_COLS)
                for col in range(_E_COLS):
                    kept_row[col] = e[col]
                event_p[kept] = event_p[k]
            kept += 1
    state[_I_N_OPEN] = kept


# The compiled detector keeps the GIL (no nogil=True): a call takes about a microsecond, and an engine thread
# that let go of the GIL here had to wait for the event-loop thread to give it back, up to the interpreter's
# switch interval, once per message.
@njit(cache=True)
def _feed_rows(Q, first_frame, state):
    """Frames first_frame + i for the rows i of Q, while the publication table has room for a frame's worth;
    returns the number of publications (state[_I_ROWS_DONE]: the rows done, Q.shape[0] unless it filled up)."""
    N = state[_I_LAG] + state[_I_WINDOW] + 1
    no_rl = state.view(np.float64)[:0]
    state[_I_N_PUBS] = 0
    row = 0
    while row < Q.shape[0] and state[_I_N_PUBS] <= (_PUBS_PER_N - 1) * N:
        _step(Q[row], no_rl, first_frame + row, state)
        row += 1
    state[_I_ROWS_DONE] = row
    return state[_I_N_PUBS]


@njit(cache=True)
def _feed_frame(q, t, state):
    """One frame (trigger="recent" recovers P(r_t = r) from q); returns the number of publications."""
    state[_I_N_PUBS] = 0
    _step(q, state.view(np.float64)[:0], t, state)
    return state[_I_N_PUBS]


@njit(cache=True)
def _feed_frame_rl(q, rl, t, state):
    """One frame with the engine's run-length probabilities rl (trigger="recent"; not empty)."""
    state[_I_N_PUBS] = 0
    _step(q, rl, t, state)
    return state[_I_N_PUBS]


@njit(cache=True)
def _flush_open(t, state):
    """Publishes every open event as final (emitted at frame t) and closes them; returns the count."""
    fl, latest, owner, events, event_p, pubs, pub_p, history, scratch = _carve(state)
    state[_I_N_PUBS] = 0
    for k in range(state[_I_N_OPEN]):
        _publish(k, t, True, True, state, fl, latest, events, event_p, pubs, pub_p)
    state[_I_N_OPEN] = 0
    return state[_I_N_PUBS]


_F64 = np.dtype(np.float64)     # the one input dtype the compiled entry points are used with


class BoundaryEventDetector:
    """The boundary-event policy of one stream (module docstring). ``feed*`` return the publications
    (``BoundaryEvent``) the frames produced, in order."""

    def __init__(self, settings: EventSettings):
        self.settings = s = settings
        self.t = 0                      # next frame expected
        self._lag = s.lag
        # latest marginal and owning event id of the recent frames, frame g at index g - base, in buffers of 2N
        # frames that shift by N when full. N covers the scan range [t - D - (W-1)//2, t] and every open span
        # (its end >= t - D, its start > end - W), hence also at most N - 1 open events.
        self._n, m, w1 = _layout(s.lag, s.window)
        self._state = st = np.zeros(_state_size(s.lag, s.window), dtype=np.int64)
        st[[_I_LAG, _I_WINDOW, _I_SHIFT, _I_SCAN]] = s.lag, s.window, s.revise_shift, s.trigger == "scan"
        # trigger="recent": frame 0's boundary holds P(r_t < W) up at the start, so it starts disarmed
        st[_I_ARMED] = 0
        fl, latest, owner, events, event_p, pubs, pub_p, history, _ = _carve_state(st)
        fl[[_F_ON, _F_OFF, _F_CONFIRM, _F_DELTA]] = (s.on_threshold, s.off_threshold, s.confirm_threshold,
                                                     s.revise_delta)
        owner[:] = _FREE
        # numpy views of the same memory, for checkpoints and for reading publications
        self._latest, self._owner, self._event_p, self._pub_p = latest, owner, event_p, pub_p
        self._events = events.reshape(self._n, _E_COLS)
        self._pubs = pubs.reshape(m, _P_COLS)
        self._hist = history.reshape(w1, w1)

    # ---- state, read-only -----------------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return bool(self._state[_I_ARMED])

    @property
    def next_id(self) -> int:
        return int(self._state[_I_NEXT_ID])

    @property
    def open(self) -> list[_OpenEvent]:
        """Snapshots of the open events, in opening order."""
        out = []
        n_open = int(self._state[_I_N_OPEN])
        for row, p in zip(self._events[:n_open].tolist(), self._event_p[:n_open].tolist()):
            e = _OpenEvent(row[_E_ID], row[_E_START], row[_E_END])
            e.anchor_start, e.anchor_end = row[_E_ANCHOR_START], row[_E_ANCHOR_END]
            e.frame, e.p, e.revision, e.confirmed = row[_E_FRAME], p, row[_E_REVISION], bool(row[_E_CONFIRMED])
            out.append(e)
        return out

    # ---- input --------------------------------------------------------------------------------------------
    # The input checks are written out in line, not in a helper: at one frame per call (the daemon's case) the
    # Python around the compiled call is a third of the frame's cost.
    def feed_update(self, u) -> list[BoundaryEvent]:
        """One ``BoundaryUpdate`` from ``OnlineSegmenter.update``."""
        return self.feed(u.frame, u.lag_probs, u.run_length_probs)

    def feed_block(self, first_frame: int, Q: np.ndarray) -> list[BoundaryEvent]:
        """Q[i] = q_t(0..D') for t = first_frame + i, D' >= lag (``OnlineSegmenter.run``)."""
        if type(Q) is not np.ndarray or Q.dtype is not _F64 or not Q.flags.c_contiguous:
            Q = np.asarray(Q, dtype=np.float64)      # one compiled version: C-ordered float64 (else a copy)
            if Q.ndim == 2:
                Q = np.ascontiguousarray(Q)
        shape = Q.shape
        if first_frame != self.t or len(shape) != 2 or shape[1] <= self._lag:
            if shape[0] == 0:
                return []
            if first_frame != self.t:
                raise ValueError(f"expected frame {self.t}, got {first_frame} (feed every frame once, in order)")
            raise ValueError(f"q must hold q_t(0..{self._lag}) at least, got shape {shape[1:]}")
        if not _feed_rows(Q, first_frame, self._state):
            self.t = first_frame + shape[0]      # the common case: all rows done, nothing published
            return []
        out: list[BoundaryEvent] = []
        done = 0
        while True:   # the rows published more than the table holds: empty it, go on from where it stopped
            done += int(self._state[_I_ROWS_DONE])
            self.t = first_frame + done
            out.extend(self._publications())
            if done == shape[0] or not _feed_rows(Q[done:], first_frame + done, self._state):
                self.t = first_frame + shape[0]
                return out

    def feed(self, frame: int, q, run_length_probs=None) -> list[BoundaryEvent]:
        if frame != self.t:
            raise ValueError(f"expected frame {self.t}, got {frame} (feed every frame once, in order)")
        if type(q) is not np.ndarray or q.dtype is not _F64 or not q.flags.c_contiguous:
            q = np.asarray(q, dtype=np.float64)
            if q.ndim == 1:
                q = np.ascontiguousarray(q)
        if q.ndim != 1 or q.shape[0] <= self._lag:
            raise ValueError(f"q must hold q_t(0..{self._lag}) at least, got shape {q.shape}")
        if run_length_probs is None or self.settings.trigger != "recent":
            n = _feed_frame(q, frame, self._state)
        else:
            rl = run_length_probs
            if (type(rl) is not np.ndarray or rl.dtype is not _F64 or rl.ndim != 1 or not rl.flags.c_contiguous
                    or rl.shape[0] == 0):
                # numpy's own sum of whatever this is (a list, float32, empty, ...), passed on as a one-element
                # vector (the compiled code takes an empty one as "no run-length probabilities")
                rl = np.array([float(np.sum(np.asarray(run_length_probs)[:self.settings.window]))])
            n = _feed_frame_rl(q, rl, frame, self._state)
        self.t = frame + 1
        return self._publications() if n else []

    def flush(self) -> list[BoundaryEvent]:
        """End of stream: finalise the open events with the marginals they have (lags below D)."""
        return self._publications() if _flush_open(self.t - 1, self._state) else []

    def _publications(self) -> list[BoundaryEvent]:
        """The publications of the last compiled call, as values."""
        n = int(self._state[_I_N_PUBS])
        t0, dt = self.settings.t0, self.settings.dt
        return [BoundaryEvent(id_, frame, t0 + frame * dt, p, revision, bool(final), bool(confirmed), at)
                for (id_, frame, revision, final, confirmed, at), p
                in zip(self._pubs[:n].tolist(), self._pub_p[:n].tolist())]

    @classmethod
    def starting_at(cls, settings: EventSettings, frame: int, next_id: int = 0) -> "BoundaryEventDetector":
        """A detector fed from ``frame`` on that never announces an earlier frame (they were decided before, by
        another model) and numbers its events from ``next_id``."""
        det = cls(settings)
        det.t = int(frame)
        st = det._state
        base = max(0, int(frame) - det._n)
        st[_I_NEXT_ID], st[_I_BASE] = int(next_id), base
        det._owner[:int(frame) - base] = _FRAME0
        return det

    # ---- checkpoints --------------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to continue exactly (ints and numpy arrays)."""
        st = self._state
        n_open = int(st[_I_N_OPEN])
        return {
            "t": self.t, "armed": int(st[_I_ARMED]), "next_id": int(st[_I_NEXT_ID]), "base": int(st[_I_BASE]),
            "latest": self._latest.copy(), "owner": self._owner.copy(), "history": self._hist.copy(),
            "open_ints": self._events[:n_open, :_E_FORCED].copy(),
            "open_p": self._event_p[:n_open].copy(),
        }

    @classmethod
    def from_state(cls, settings: EventSettings, state: dict) -> "BoundaryEventDetector":
        det = cls(settings)
        det.t = int(state["t"])
        st = det._state
        st[_I_ARMED], st[_I_NEXT_ID], st[_I_BASE] = int(state["armed"]), int(state["next_id"]), int(state["base"])
        det._latest[...] = state["latest"]
        det._owner[...] = state["owner"]
        det._hist[...] = state["history"]
        rows = np.asarray(state["open_ints"], dtype=np.int64).reshape(-1, _E_FORCED)
        det._events[:len(rows), :_E_FORCED] = rows
        det._event_p[:len(rows)] = state["open_p"]
        st[_I_N_OPEN] = len(rows)
        return det
