"""One stream: its engine, frame counters, sequence numbers and boundary events, without any sockets.

The daemon keeps one StreamSession per open stream; `actseg replay --local` drives the same class in-process,
which is why a replay through the daemon and a local replay give identical numbers.

Analysis rate. Input frames are averaged in blocks of `decimation` (service/online/decimation.py) and the engine
and the event policy run on the block means, the analysis frames; everything published speaks in input frames
(an analysis frame j names input frame j*decimation). Self-calibration (self_calibration.py) switches a
stream's model at analysis frames fixed by its schedule: the daemon runs the fit in a worker and the switch's
replay in a thread (``calibration_request`` / ``prepare_switch`` / ``apply_switch``); ``process`` runs the
same steps inline, so both publish the same messages in the same order.

Frame counters. The stream's frame t is source counter first_counter + t. A batch that jumps ahead leaves a gap:
the skipped counters become missing frames (time advances, no likelihood term; the engine's NaN rows), up to
limits.max_gap_frames. Frames at or below the highest counter seen are dropped: DUPLICATE_FRAMES if they were
processed (normal after a re-send), LATE_FRAMES if their slot was already filled in as missing. Timestamps must
not decrease. Every refusal is a SessionError with a protocol error code; the stream's state is unchanged by it.

Incarnation. Every message a session publishes carries its incarnation (actseg.protocol.incarnation): a new one
for every session opened, the checkpoint's for a restored one; sequence numbers count within it from 0.
"""
from __future__ import annotations

import math
import json
import threading
from collections import OrderedDict, deque

import numpy as np

from actseg.protocol import (Boundary, ErrorCode, Frames, SnapshotReply, StreamClosed, StreamOpened, StreamProfile,
                             Update)
from actseg.protocol.incarnation import legacy_incarnation, new_incarnation
from actseg.protocol.limits import MAX_COUNTER
from actseg.service.stream.defaults import StreamLimits
from actseg.service.calibration.evidence import make_model
from actseg.service.models import GaussWishartPoly
from actseg.service.online import OnlineSegmenter
from actseg.service.online.decimation import BlockMeans
from actseg.service.stream import self_calibration as selfcal
from actseg.service.stream import work_bounds
from actseg.service.stream.errors import SessionError
from actseg.service.stream.event_policy import event_id, make_policy
from actseg.service.stream.settings import MODEL_SETTINGS, ResolvedSettings, model_key

MAX_FILLED_RANGES = 64   # gap ranges remembered to tell late frames from duplicates


_MODEL_CACHE: "OrderedDict" = None
MODEL_CACHE_SIZE = 32
_MODEL_LOCK = threading.Lock()     # the loop (opens) and the switch thread build models


def _model(settings: ResolvedSettings):
    """The observation model for these settings, shared between streams that use the same ones (model_key).

    Building a GaussWishartPoly tabulates per-length factors (a noticeable fraction of a second at L = 30), and
    the daemon would block every stream for that long on each open; a model is immutable once built (the
    per-hypothesis statistics live in each segmenter), so streams with equal settings can share one.
    """
    with _MODEL_LOCK:
        return _model_locked(settings)


def _model_locked(s: ResolvedSettings):
    global _MODEL_CACHE
    if _MODEL_CACHE is None:
        _MODEL_CACHE = OrderedDict()
    key = model_key(s)
    model = _MODEL_CACHE.get(key)
    if model is None:
        noise_sd = np.asarray(s.noise_sd, dtype=float) if isinstance(s.noise_sd, np.ndarray) else s.noise_sd
        if s.velocity_prec == 1.0:      # a profile's zero-velocity prior needs the calibration's model
            model = GaussWishartPoly(dims=s.dims, order=s.order, dt=s.dt_analysis, coef_var=s.coef_var, nu=s.nu,
                                     noise_sd=noise_sd)
        else:
            model = make_model(s.dims, s.dt_analysis, s.order, noise_sd, s.coef_var, s.nu, s.velocity_prec)
        _MODEL_CACHE[key] = model
        while len(_MODEL_CACHE) > MODEL_CACHE_SIZE:
            _MODEL_CACHE.popitem(last=False)
    else:
        _MODEL_CACHE.move_to_end(key)
    return model


def build_segmenter(settings: ResolvedSettings):
    """The engine for resolved settings (the BRIEF's API). NaN rows are missing frames, never an error."""
    return OnlineSegmenter(_model(settings), hazard=settings.hazard, lag=settings.lag,
                           max_hypotheses=settings.max_hypotheses, on_nan="missing")


def replay_filter(engine_settings: ResolvedSettings, rows: np.ndarray):
    """A new segmenter for these settings, run on rows (a switch's replay of a stream's recent frames)."""
    seg = build_segmenter(engine_settings)
    if rows.shape[0]:
        seg.run_finite(seg.check_block(rows))
    return seg


_add_reduce = np.add.reduce


class Admitted:
    """A frames message's engine work (StreamSession.admit): X the analysis frames the engine runs now, ts their
    timestamps, t0 the stream's analysis frame index of the first row, counter the message's first counter."""
    __slots__ = ("X", "ts_all", "counter", "t0")

    def __init__(self, X, ts_all, counter, t0):
        self.X, self.ts_all, self.counter, self.t0 = X, ts_all, counter, t0


class FramesOutcome:
    """What one frames message did (a plain class with slots: one is made per message)."""
    __slots__ = ("published", "accepted", "missing", "nan_frames", "partial_frames", "duplicates", "late",
                 "warning", "work", "rest")

    def __init__(self):
        self.published: list = []   # Update then Boundary messages, in seq order
        self.accepted = 0           # frames from this message used by the engine
        self.missing = 0            # frames filled in for a counter gap
        self.nan_frames = 0         # received frames with NaN (missing as a whole, partially observed included)
        self.partial_frames = 0     # received frames with some but not all values NaN
        self.duplicates = 0
        self.late = 0
        self.warning: SessionError | None = None
        self.work: Admitted | None = None   # the engine's part, from admit to finish
        self.rest: Frames | None = None     # the message's frames beyond this slice (work_bounds.py): admitted next

    def merge(self, later: "FramesOutcome") -> None:
        """Add the outcome of the message's next slice to this one's."""
        self.published.extend(later.published)
        self.accepted += later.accepted
        self.missing += later.missing
        self.nan_frames += later.nan_frames
        self.partial_frames += later.partial_frames
        self.duplicates += later.duplicates
        self.late += later.late
        self.warning = self.warning or later.warning
        self.rest = later.rest


class PreparedSwitch:
    """A calibration's effect, made ready off the event loop: the segmenter replayed on the history."""
    __slots__ = ("outcome", "segmenter", "model_settings")

    def __init__(self, outcome, segmenter, model_settings):
        self.outcome, self.segmenter, self.model_settings = outcome, segmenter, model_settings


class History:
    """The stream's most recent analysis frames (a ring of `capacity` rows): calibration windows and the frames a
    switch replays."""

    def __init__(self, dims: int, capacity: int):
        self.capacity = int(capacity)
        self.rows = np.empty((self.capacity, dims))
        self.count = 0            # analysis frames ever appended

    def append(self, X: np.ndarray) -> None:
        n = X.shape[0]
        if n >= self.capacity:
            self.rows[:] = X[n - self.capacity:]
            self.rows = np.roll(self.rows, (self.count + n) % self.capacity, axis=0)
        else:
            i = self.count % self.capacity
            first = min(n, self.capacity - i)
            self.rows[i:i + first] = X[:first]
            self.rows[:n - first] = X[first:]
        self.count += n

    def last(self, n: int) -> np.ndarray:
        """The last min(n, held) frames, oldest first."""
        n = min(n, self.count, self.capacity)
        idx = (np.arange(self.count - n, self.count)) % self.capacity
        return self.rows[idx].copy()

    def get_state(self) -> dict:
        return {"rows": self.last(self.capacity), "count": self.count}

    def set_state(self, state: dict) -> None:
        rows = np.asarray(state["rows"], dtype=np.float64).reshape(-1, self.rows.shape[1])
        self.count = int(state["count"]) - rows.shape[0]
        if rows.shape[0]:
            self.append(rows)


def checkpoint_settings(raw: dict) -> ResolvedSettings:
    """A checkpoint's settings (its JSON), with what a stream without them ran with for those it may leave out."""
    raw = dict(raw)
    for name, value in (("decimation", 1), ("granularity", "movements"), ("calibrate", False)):
        if raw.get(name) is None:
            raw[name] = value
    return ResolvedSettings.from_json(raw)     # a noise_sd list is per channel (noise_sd_is_array)


class StreamSession:
    def __init__(self, stream: str, settings: ResolvedSettings, limits: StreamLimits, threshold: float = 0.5,
                 keep_recent: int = 256, recorder=None, segmenter=None, policy: str = "detector",
                 incarnation: int | None = None):
        self.stream = stream
        # which opening of this stream id (protocol/incarnation.py): new at open, kept by a checkpoint's restore
        self.incarnation = new_incarnation() if incarnation is None else int(incarnation)
        self.topic = stream.encode()
        self.settings = settings                 # as resolved at open (re-opens must match these)
        self.limits = limits
        self.dims, self.lag, self.dt = settings.dims, settings.lag, settings.dt
        self.step = settings.decimation                     # input frames per analysis frame
        self.dt_analysis = self.dt * self.step
        self.all_lags = settings.all_lags
        self.slice_rows = work_bounds.slice_rows(settings)   # analysis frames one slice of a message completes
        self.frame_work = work_bounds.settings_work(settings)   # work units of one analysis frame
        # the model in use: the open's settings until a calibration replaces them
        self.model_settings = {k: getattr(settings, k) for k in MODEL_SETTINGS}
        self.seg = segmenter if segmenter is not None else build_segmenter(self._engine_settings())
        self.policy_kind, self.threshold = policy, threshold
        self.policy = make_policy(self.lag, threshold, self.dt_analysis, policy)
        self.blocks = BlockMeans(self.dims, self.step)
        self.first_counter = settings.first_counter
        self.next_counter = self.first_counter   # lowest counter not yet seen
        self.last_ts = -math.inf
        self.seq = -1                            # last sequence number published
        self.last_q: np.ndarray | None = None
        self.recent = deque(maxlen=keep_recent)  # boundary events for snapshots
        self.filled = deque(maxlen=MAX_FILLED_RANGES)   # [start, end) counter ranges filled in as missing
        self.recorder = recorder
        self.frames_received = 0
        self.closed = False
        self.last_ack = -math.inf                # monotonic time of the last ack sent (the daemon throttles acks)
        self.t = 0                               # analysis frames admitted (run, running or held)
        self.finished = 0                        # analysis frames whose results are published
        # self-calibration (self_calibration.py): the schedule, the fits asked for and returned, frames held
        self.profile_revision = 0
        self.profile_status = "preset" if settings.calibrate else "fixed"
        self.schedule = (selfcal.Schedule.for_stream(settings.granularity, self.dt_analysis, self.dims)
                         if settings.calibrate else None)
        self.calib_index = 0                     # the next calibration of the schedule
        self.calib_window: np.ndarray | None = None   # its frames, once due (until its outcome is in)
        self.calib_submitted = False             # the daemon has a fit of calib_window under way
        self.calib_outcome: selfcal.Outcome | None = None
        self.calib_sd = np.zeros(0)              # activities: per-channel s.d. of every frame up to the window's end
        self.preparing = False                   # the daemon is preparing the switch
        self.held_X: list = []                   # analysis frames (and timestamps) held for the switch
        self.held_ts: list = []
        self.history = History(self.dims, self.schedule.window) if self.schedule else None
        self.retired = None                      # the segmenter a switch replaced (the daemon frees its lane)
        self.pending_close: tuple | None = None  # (reason, envelope): the daemon closes it once its worker is done
        self.hold_released = False               # the daemon stopped holding for this calibration (it was late):
                                                 # it takes effect at the first frame after its result is in
        self.hold_since: float | None = None     # (daemon) monotonic time the stream started holding
        self._job_count = 0                      # history.count when the switch's replay was asked for
        self.moments = selfcal.RunningMoments(self.dims) if self.schedule else None
        # checkpoints (the daemon's CheckpointStore writes them; see server.py)
        self.awaiting_resume = False             # restored: a counter gap means frames lost in the crash
        self.frames_since_checkpoint = 0
        self.last_checkpoint = -math.inf         # monotonic time of the last checkpoint taken
        self.checkpoint_pending = False
        self.durable_counter = -1                # highest counter covered by a completed checkpoint
        self.last_peer: tuple | None = None      # the envelope of the last peer that sent frames (durable acks)

    def _engine_settings(self, model_settings: dict | None = None) -> ResolvedSettings:
        return self.settings.replace(**(model_settings or self.model_settings))

    # -- sequence numbers -----------------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self.seq += 1
        return self.seq

    @property
    def frames(self) -> int:
        """Input frames whose analysis frames are published (received and filled in; a stream whose engine
        failed counts only what it published before)."""
        return min(self.finished * self.step, self.next_counter - self.first_counter)

    def opened_message(self) -> StreamOpened:
        return StreamOpened.of(self.stream, self.incarnation, self._next_seq(), self.settings)

    def open_messages(self) -> list:
        """stream_opened, then stream_profile (revision 0): what a new stream publishes first."""
        return [self.opened_message(), self.profile_message()]

    def profile_message(self, outcome: "selfcal.Outcome | None" = None) -> StreamProfile:
        """What the stream uses from analysis frame `finished` on (at open: its starting settings)."""
        m = self.model_settings
        noise = m["noise_sd"]
        noise = np.asarray(noise, dtype=float) if isinstance(noise, (list, np.ndarray)) else float(noise)
        status = outcome.status if outcome is not None else self.profile_status
        return StreamProfile(self.stream, self.incarnation, self._next_seq(), self.profile_revision,
                             self.finished * self.step, status, self.settings.granularity, int(m["order"]),
                             noise, float(m["coef_var"]), None if m["nu"] is None else float(m["nu"]),
                             float(m["hazard"]), 0.0 if outcome is None else float(outcome.seconds),
                             ("" if outcome is None else outcome.message)[:1000])

    # -- frames ---------------------------------------------------------------------------------------------
    def _classify_old(self, start: int, end: int) -> tuple[int, int]:
        late = 0
        for a, b in self.filled:
            late += max(0, min(b, end) - max(a, start))
        return (end - start) - late, late

    def process(self, msg: Frames) -> FramesOutcome:
        """admit, the engine, finish, then any calibration and switch that became due, all inline (`actseg
        replay --local`, the tests): the messages the daemon would publish, in its order."""
        if self.admit_into_block(msg):     # (nothing runs, nothing becomes due)
            out = FramesOutcome()
            out.accepted = msg.x.shape[0]
            return out
        out = self._process_slice(msg)
        while out.rest is not None:     # one slice at a time, as the daemon runs them (work_bounds.py)
            out.merge(self._process_slice(out.rest))
        return out

    def _process_slice(self, msg: Frames) -> FramesOutcome:
        out = self.admit(msg)
        work = out.work
        if work is not None:
            try:
                Q = self.seg.run_finite(work.X)
            except Exception as exc:   # the engine checked the block before touching its state, or it is corrupt
                raise self.engine_failed(exc, work.counter) from exc
            self.finish(out, Q)
        if self.schedule is not None:      # (without a schedule nothing ever becomes due)
            out.published.extend(self.advance_inline())
        return out

    def advance_inline(self) -> list:
        """Run whatever calibration is due and apply whatever switch is ready, synchronously."""
        msgs = []
        while True:
            request = self.calibration_request()
            if request is not None:
                self.calibration_done(request[0], selfcal.run_calibration(*request[1:]))
                continue
            if self.switch_ready():
                msgs.extend(self.apply_switch(self.prepare_switch()))
                continue
            return msgs

    def engine_failed(self, exc: Exception, counter: int) -> SessionError:
        return SessionError(ErrorCode.INTERNAL, f"engine failed: {type(exc).__name__}: {exc}", counter, fatal=True)

    def admit_into_block(self, msg: Frames) -> bool:
        """The common frames message of a decimated stream, admitted without the general machinery: finite
        frames at the next counter, timestamps in order, that only fill the block in progress (no analysis frame
        completes, so nothing runs and nothing is published), while no calibration is under way. True if
        admitted, with exactly the state change ``admit`` makes; False (nothing changed) for anything else,
        which then takes ``admit``."""
        x, ts, counter = msg.x, msg.ts, msg.counter
        n = x.shape[0]
        blocks = self.blocks
        if (counter != self.next_counter or blocks.pending + n >= self.step or x.shape[1] != self.dims
                or ts[0] < self.last_ts or counter + n > MAX_COUNTER or self.pending_close is not None):
            return False
        if n > 1 and bool((ts[1:] < ts[:-1]).any()):
            return False
        if self.calib_window is not None or self.held_X:    # a calibration under way: its steps follow frames
            return False
        if not math.isfinite(_add_reduce(x, axis=None)):
            return False
        blocks.fill(x, ts)
        self.frames_since_checkpoint += n
        self.awaiting_resume = False
        self.next_counter = counter + n
        self.last_ts = float(ts[-1])
        self.frames_received += n
        if self.recorder is not None:
            self.recorder.append(counter, ts, x)
        return True

    def admit(self, msg: Frames) -> FramesOutcome:
        """Everything about a frames message but the engine: checks, counters, gaps, timestamps and the analysis
        frames it completes. A refusal raises SessionError and changes nothing. Otherwise the counters move on at
        once (so that the stream's next message can be admitted while the engine still runs this one) and
        ``out.work`` says what the engine must run (None: no analysis frame to run now); ``finish`` then
        publishes its result. The daemon admits a batch's messages, runs their engines together on its engine
        threads (service/daemon/engine_pool.py), then finishes them; a stream's messages are admitted, run and
        finished in their order."""
        x, ts, counter = msg.x, msg.ts, msg.counter
        n = x.shape[0]
        if x.shape[1] != self.dims:
            raise SessionError(ErrorCode.DIMS_MISMATCH,
                               f"frames have {x.shape[1]} values per row, stream {self.stream} has {self.dims}",
                               counter)
        if counter < self.first_counter:
            raise SessionError(ErrorCode.BAD_COUNTER,
                               f"counter {counter} is before the stream's first_counter {self.first_counter}",
                               counter)
        out = FramesOutcome()
        end = counter + n
        if end > MAX_COUNTER:     # the stream's next counter (acks, list_streams, snapshots) must stay in range
            raise SessionError(ErrorCode.OUT_OF_RANGE,
                               f"frames {counter}..{end - 1} would move the stream's next counter to {end}, beyond "
                               f"{MAX_COUNTER} (2^63-1); a stream's last frame counter is at most 2^63-2", counter)
        if counter < self.next_counter:                      # some or all already seen
            old_end = min(end, self.next_counter)
            out.duplicates, out.late = self._classify_old(counter, old_end)
            if out.late:
                out.warning = SessionError(ErrorCode.LATE_FRAMES, f"{out.late} frames arrived after their slot "
                                           f"was filled in as missing; dropped", counter)
            else:
                out.warning = SessionError(ErrorCode.DUPLICATE_FRAMES,
                                           f"{out.duplicates} frames already processed; dropped", counter)
            if end <= self.next_counter:
                return out
            skip = self.next_counter - counter
            x, ts, counter = x[skip:], ts[skip:], self.next_counter
        gap = counter - self.next_counter
        if gap and self.awaiting_resume:
            raise SessionError(ErrorCode.RESUME_REQUIRED,
                               f"stream {self.stream} was restored from a checkpoint; re-open it and re-send from "
                               f"counter {self.next_counter}", self.next_counter)
        if gap > self.limits.max_gap_frames:
            raise SessionError(ErrorCode.GAP_TOO_LARGE,
                               f"counter {counter} jumps {gap} frames ahead of {self.next_counter} "
                               f"(at most {self.limits.max_gap_frames} are filled in as missing)", counter)
        first_ts = float(ts[0])
        if first_ts < self.last_ts or (ts.shape[0] > 1 and bool((np.diff(ts) < 0).any())):
            raise SessionError(ErrorCode.TIMESTAMPS_BACKWARDS,
                               f"timestamps decrease (previous {self.last_ts!r}, batch starts {first_ts!r})",
                               counter)
        budget = self.slice_rows * self.step - self.blocks.pending
        if gap + x.shape[0] > budget:
            # more than one slice (work_bounds.py): this one takes the first frames (or, after a long gap, only
            # fills in part of the gap) and ``out.rest`` holds the others, already checked
            k = max(0, budget - gap)
            if k:
                out.rest = Frames(self.stream, counter + k, ts[k:], x[k:])
                x, ts = x[:k], ts[:k]
            else:
                out.rest = Frames(self.stream, counter, ts, x)
                gap, counter, x, ts = budget, self.next_counter + budget, x[:0], ts[:0]
        X = x if x.dtype == np.float64 else x.astype(np.float64)
        ts_all = ts
        if gap:
            X = np.vstack([np.full((gap, self.dims), np.nan), X])
            ts_all = np.concatenate([np.full(gap, np.nan), ts])
        # False for any NaN (an overflow only takes the slow path). A ufunc reduction, not a dot: numpy's dot
        # releases the GIL even for 30 numbers, and an engine thread then has to win it back from the loop
        # thread.
        finite = math.isfinite(_add_reduce(x, axis=None))
        if not finite:
            nan_rows = np.isnan(x).any(axis=1)
            out.nan_frames = int(nan_rows.sum())
            out.partial_frames = int((nan_rows & ~np.isnan(x).all(axis=1)).sum())
        if self.step > 1:
            X, ts_all = self.blocks.push(X, ts_all)
            finite = finite and not gap and math.isfinite(_add_reduce(X, axis=None)) if X.shape[0] else True
        if X.shape[0] and (not finite or gap):
            # the engine's own check of the block (partially observed rows become missing ones); frames are
            # finite or NaN (the codec refuses inf), so when they are all finite it is skipped
            try:
                X = self.seg.check_block(X)
            except Exception as exc:
                raise self.engine_failed(exc, counter) from exc
        elif not X.flags.c_contiguous:
            X = np.ascontiguousarray(X)
        if X.shape[0]:
            out.work = self._route(X, ts_all, counter)
        self.frames_since_checkpoint += x.shape[0] + gap
        self.awaiting_resume = False
        if gap:
            if self.filled and self.filled[-1][1] == self.next_counter:   # the same gap, filled in by slices
                self.filled[-1] = (self.filled[-1][0], counter)
            else:
                self.filled.append((self.next_counter, counter))
        self.next_counter = counter + x.shape[0]
        if x.shape[0]:
            self.last_ts = first_ts if ts.shape[0] == 1 else float(ts[-1])
        self.frames_received += x.shape[0]
        out.accepted, out.missing = x.shape[0], gap
        if self.recorder is not None and x.shape[0]:
            self.recorder.append(counter, ts, x)
        return out

    # -- the analysis frames: run now, or held for a switch -------------------------------------------------
    def _switch_frame(self) -> int | None:
        """The analysis frame at which the next calibration takes effect (None: none scheduled)."""
        if self.schedule is None or self.calib_index >= len(self.schedule.at):
            return None
        return self.schedule.switch_frame(self.calib_index)

    def _route(self, X: np.ndarray, ts: np.ndarray, counter: int) -> Admitted | None:
        """Analysis frames X from admit: the part before a pending switch is the engine's work, the rest is held."""
        t0 = self.t
        self.t += X.shape[0]
        S = None if self.hold_released else self._switch_frame()
        if self.held_X or (S is not None and t0 + X.shape[0] > S):
            keep = 0 if self.held_X else max(0, S - t0)
            if keep < X.shape[0]:
                self.held_X.append(X[keep:].copy())
                self.held_ts.append(np.asarray(ts[keep:], dtype=np.float64).copy())
            X, ts = X[:keep], ts[:keep]
        if not X.shape[0]:
            return None
        self._remember(X, t0)
        return Admitted(X, ts, counter, t0)

    def _remember(self, X: np.ndarray, t0: int) -> None:
        """Keep frames t0.. for calibrations and replays; take the window (and, for activities, the statistics of
        every frame so far) of a calibration that becomes due within them."""
        if self.schedule is None:
            return
        if self.calib_index < len(self.schedule.at) and self.calib_window is None:
            N = self.schedule.at[self.calib_index]
            if t0 <= N <= t0 + X.shape[0]:
                k = N - t0
                self.history.append(X[:k])
                self.moments.add(X[:k])
                self.calib_window = self.history.last(self.schedule.window)
                self.calib_sd = self.moments.sd()
                X = X[k:]
        self.history.append(X)
        self.moments.add(X)

    def finish(self, out: FramesOutcome, Q: np.ndarray) -> None:
        """The engine's q block for ``out.work``: the update and the boundary events."""
        work = out.work
        out.published.extend(self._publish_block(work.t0, Q, work.ts_all))

    def _publish_block(self, t0: int, Q: np.ndarray, ts: np.ndarray) -> list:
        p = Q if self.all_lags else Q[:, self.lag].copy()
        ts = np.asarray(ts, dtype=np.float64)
        rows = self.slice_rows
        if Q.shape[0] <= rows:
            msgs = [Update(self.stream, self.incarnation, self._next_seq(), t0 * self.step, self.lag, p, ts,
                           self.step)]
        else:   # (held frames run at a close) no update beyond MAX_UPDATE_BYTES: one per slice_rows rows
            msgs = [Update(self.stream, self.incarnation, self._next_seq(), (t0 + a) * self.step, self.lag,
                           p[a:a + rows], ts[a:a + rows], self.step) for a in range(0, Q.shape[0], rows)]
        msgs.extend(self._boundaries(self.policy.feed(t0, Q)))
        self.last_q = Q[-1].copy()
        self.finished = t0 + Q.shape[0]
        return msgs

    def _boundaries(self, events) -> list[Boundary]:
        msgs = []
        for ev in events:
            # q sums rounded terms and can exceed 1 by an ulp or two; the protocol's p is in [0, 1] and a
            # subscriber refuses anything else, so the event would be lost: clamp (publications skip validation)
            p = min(1.0, max(0.0, float(ev.p)))
            frame = ev.frame * self.step
            msg = Boundary(self.stream, self.incarnation, self._next_seq(), event_id(self.stream, ev.event_key()),
                           frame, frame * self.dt, p, ev.revision, ev.final, ev.confirmed)
            self.recent.append({"id": msg.id, "seq": msg.seq, "frame": msg.frame, "time": msg.time, "p": msg.p,
                                "revision": msg.revision, "final": msg.final, "confirmed": msg.confirmed})
            msgs.append(msg)
        return msgs

    # -- self-calibration -----------------------------------------------------------------------------------
    def calibration_request(self) -> tuple | None:
        """(index, granularity, window, dt, channels, sd) of a due calibration not yet asked for, else None;
        the caller runs ``selfcal.run_calibration(*request[1:])`` and hands the outcome to calibration_done."""
        if self.calib_window is None or self.calib_submitted or self.calib_outcome is not None:
            return None
        self.calib_submitted = True
        granularity = self.settings.granularity
        sd = self.calib_sd if granularity == "activities" else None
        return (self.calib_index, granularity, self.calib_window, self.dt_analysis, list(self.settings.channels),
                sd)

    def calibration_done(self, index: int, outcome: "selfcal.Outcome") -> None:
        if index == self.calib_index and self.calib_outcome is None:
            self.calib_outcome = outcome
            self.calib_submitted = False

    def switch_ready(self) -> bool:
        """The outcome is in and every frame before the switch frame is published."""
        S = self._switch_frame()
        return (S is not None and self.calib_outcome is not None and not self.preparing
                and self.finished >= S and not self.closed)

    def _calibrated_settings(self) -> ResolvedSettings:
        """The engine settings of the calibration's outcome (the stream's own settings, its model replaced)."""
        model = dict(self.calib_outcome.settings)
        model["noise_sd"] = np.asarray(model["noise_sd"], dtype=float)
        return self._engine_settings(model)

    def switch_job(self) -> tuple | None:
        """(engine settings, frames) of the replay a ready switch needs (None: the calibration failed and the
        stream keeps its filter). ``replay_filter(*job)`` runs it; the daemon runs it in a worker process."""
        if self.calib_outcome.status != "calibrated":
            return None
        self._job_count = self.history.count
        return self._calibrated_settings(), self.history.last(int(round(selfcal.REPLAY_S / self.dt_analysis)))

    def prepared(self, engine_state: dict | None) -> PreparedSwitch:
        """The switch a replay's filter state makes ready (None: nothing to replay, the calibration failed)."""
        outcome = self.calib_outcome
        if engine_state is None:
            return PreparedSwitch(outcome, None, None)
        settings = self._calibrated_settings()
        seg = OnlineSegmenter.from_state(_model(settings), engine_state, hazard=settings.hazard)
        late = self.history.count - self._job_count   # frames run meanwhile (a released hold): caught up here
        if late:
            seg.run_finite(seg.check_block(self.history.last(late)))
        return PreparedSwitch(outcome, seg, {k: getattr(settings, k) for k in self.model_settings})

    def prepare_switch(self) -> PreparedSwitch:
        """The switch, made ready inline (`replay --local`): the same filter state a worker's replay gives."""
        job = self.switch_job()
        return self.prepared(None if job is None else replay_filter(*job).get_state())

    def close_waits_for_worker(self) -> bool:
        """A fit or a replay is under way whose result changes what closing now publishes (the stream reaches
        the switch frame): the daemon closes the stream once it is in, instead of redoing it on its loop."""
        S = self._switch_frame()
        total = self.t + (1 if self.blocks.pending else 0)
        under_way = (self.calib_submitted and self.calib_outcome is None) or self.preparing
        return S is not None and total >= S and under_way and not self.hold_released

    def release_hold(self) -> list:
        """The daemon's fit or replay is late: stop holding, run the held frames with the settings in use and
        publish them. The calibration then takes effect at the first analysis frame after its result is in
        (stream_profile names it), not at its scheduled frame: the one case where a live stream's output
        depends on the daemon's speed."""
        self.hold_released, self.hold_since = True, None
        if not self.held_X:
            return []
        # One block, published in as few updates as a slice allows: a release is not replayed by `process` (no
        # message grouping to match), and the many streams a loaded daemon releases at once would otherwise
        # publish one update per held frames message together, more than a subscriber's high-water mark takes.
        X, ts = np.vstack(self.held_X), np.concatenate(self.held_ts)
        self.held_X, self.held_ts = [], []
        t0 = self.finished
        self._remember(X, t0)
        return self._publish_block(t0, self.seg.run_finite(X), ts)

    def apply_switch(self, prepared: PreparedSwitch) -> list:
        """The switch at analysis frame S (= finished): the old policy settles its open events with the
        marginals they have (as at the end of a stream), the new model's filter (replayed on the history) takes
        over, stream_profile says so, and the frames held for the switch run. Returns the messages, in order."""
        msgs: list = []
        outcome = prepared.outcome
        self.profile_revision += 1
        if prepared.segmenter is not None:
            old = self.seg
            msgs.extend(self._boundaries(self.policy.restart_at(self.finished, self.last_q)))
            self.seg = prepared.segmenter
            self.model_settings = prepared.model_settings
            self.profile_status = "calibrated"
            self.retired = old
        msgs.append(self.profile_message(outcome))
        self.calib_index += 1
        self.calib_window, self.calib_outcome, self.calib_submitted = None, None, False
        self.hold_released, self.hold_since = False, None
        # the held frames run as they were admitted, one update per frames message, as `process` publishes them
        chunks = list(zip(self.held_X, self.held_ts))
        self.held_X, self.held_ts = [], []
        for X, ts in chunks:
            if not self.held_X:
                t0 = self.finished
                S = self._switch_frame()
                keep = X.shape[0] if S is None else max(0, min(X.shape[0], S - t0))
                if keep:
                    self._remember(X[:keep], t0)
                    msgs.extend(self._publish_block(t0, self.seg.run_finite(X[:keep]), ts[:keep]))
                X, ts = X[keep:], ts[keep:]
            if X.shape[0]:                       # frames past the next switch are held again
                self.held_X.append(X)
                self.held_ts.append(ts)
        return msgs

    @property
    def held(self) -> int:
        return sum(x.shape[0] for x in self.held_X)

    # -- end of stream --------------------------------------------------------------------------------------
    def close(self, reason: str = "close") -> list:
        """The last partial block, final events (frames that never reached lag D) and stream_closed; finishes
        the recording. A switch still due runs first (inline) so that a close publishes what a replay does."""
        if self.closed:
            return []
        msgs: list = []
        if reason != "error":   # (a stream that ends because its engine failed runs nothing more)
            S = self._switch_frame()
            if S is not None and (self.hold_released or self.t + (1 if self.blocks.pending else 0) < S):
                # the stream ends before its next switch: no fit it asked for can change what it publishes
                self.calib_index, self.calib_window = len(self.schedule.at), None
            elif self.calib_submitted and self.calib_outcome is None:
                self.calib_submitted = False     # (the daemon waits for its worker instead: close_waits_for_worker)
            self.preparing = False
            msgs.extend(self.advance_inline())
            X, ts = self.blocks.flush()
            if X.shape[0]:
                work = self._route(self.seg.check_block(X), ts, self.next_counter)
                if work is not None:
                    msgs.extend(self._publish_block(work.t0, self.seg.run_finite(work.X), work.ts_all))
                msgs.extend(self.advance_inline())
            if self.held_X:          # a switch that never came due (the schedule ended): run them as they are
                X, ts = np.vstack(self.held_X), np.concatenate(self.held_ts)
                self.held_X, self.held_ts = [], []
                msgs.extend(self._publish_block(self.finished, self.seg.run_finite(X), ts))
        self.closed = True
        last = self.finished - 1
        msgs.extend(self._boundaries(self.policy.flush(last, self.last_q)) if last >= 0 else [])
        msgs.append(StreamClosed(self.stream, self.incarnation, self._next_seq(), self.frames, reason))
        if self.recorder is not None:
            self.recorder.finish()
            self.recorder = None
        return msgs

    # -- snapshots (Clone pattern) --------------------------------------------------------------------------
    def snapshot(self) -> SnapshotReply:
        frame = (self.finished - 1) * self.step if self.last_q is not None else None
        return SnapshotReply(self.stream, self.incarnation, max(self.seq, 0), self.dims, self.dt, self.lag, frame,
                             None if self.last_q is None else self.last_q.copy(), list(self.recent),
                             self.next_counter, self.step)

    def summary(self) -> dict:
        return {"stream": self.stream, "incarnation": self.incarnation, "dims": self.dims, "lag": self.lag,
                "frames": self.frames, "seq": max(self.seq, 0), "next_counter": self.next_counter}

    # -- checkpoints ----------------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to continue exactly: engine state, counters, seq, events, the block in progress,
        the self-calibration's state and held frames. Arrays, numbers and strings only (an .npz without pickles
        holds it)."""
        state = {f"engine.{k}": v for k, v in self.seg.get_state().items()}
        settings = self.settings.to_json()
        model = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.model_settings.items()}
        state.update({
            "stream": self.stream, "incarnation": self.incarnation, "settings": json.dumps(settings),
            "noise_sd_is_array": isinstance(self.settings.noise_sd, np.ndarray),
            "model_settings": json.dumps(model),
            "next_counter": self.next_counter, "last_ts": self.last_ts, "seq": self.seq,
            "frames_received": self.frames_received, "t": self.t, "finished": self.finished,
            "last_q": np.zeros(0) if self.last_q is None else self.last_q.copy(),
            "recent": json.dumps(list(self.recent)),
            "filled": np.array(list(self.filled), dtype=np.int64).reshape(-1, 2),
            "policy": json.dumps(self.policy.get_state()),
            "blocks.rows": self.blocks.get_state()["rows"], "blocks.ts": self.blocks.get_state()["ts"],
            "held.X": np.vstack(self.held_X) if self.held_X else np.zeros((0, self.dims)),
            "held.ts": np.concatenate(self.held_ts) if self.held_ts else np.zeros(0),
            "held.sizes": np.array([x.shape[0] for x in self.held_X], dtype=np.int64),
            "calibration": json.dumps({
                "revision": self.profile_revision, "status": self.profile_status, "index": self.calib_index,
                "hold_released": self.hold_released, "job_count": self._job_count,
                "outcome": None if self.calib_outcome is None else self.calib_outcome.to_state(),
                "moments": None if self.moments is None else self.moments.get_state()}),
            "calib.window": np.zeros((0, self.dims)) if self.calib_window is None else self.calib_window,
            "calib.sd": np.asarray(self.calib_sd, dtype=float),
        })
        if self.history is not None:
            h = self.history.get_state()
            state.update({"history.rows": h["rows"], "history.count": h["count"]})
        return state

    @classmethod
    def from_state(cls, state: dict, limits: StreamLimits, threshold: float = 0.5, keep_recent: int = 256,
                   recorder=None, policy: str = "detector") -> "StreamSession":
        settings = checkpoint_settings(json.loads(str(state["settings"])))
        model = json.loads(str(state["model_settings"])) if "model_settings" in state else None
        if model is not None and isinstance(model["noise_sd"], list):
            model["noise_sd"] = np.asarray(model["noise_sd"], dtype=float)
        engine = {k[len("engine."):]: v for k, v in state.items() if k.startswith("engine.")}
        full = settings.replace(**(model or {}))
        seg = OnlineSegmenter.from_state(_model(full), engine, hazard=full.hazard)
        # a checkpoint written before checkpoints carried the incarnation gets the same one at every restore
        incarnation = (int(state["incarnation"]) if "incarnation" in state
                       else legacy_incarnation(str(state["stream"]), str(state["settings"])))
        self = cls(str(state["stream"]), settings, limits, threshold, keep_recent, recorder, segmenter=seg,
                   policy=policy, incarnation=incarnation)
        if model is not None:
            self.model_settings = model
        self.next_counter = int(state["next_counter"])
        self.last_ts = float(state["last_ts"])
        self.seq = int(state["seq"])
        self.frames_received = int(state["frames_received"])
        self.t = int(state["t"])
        self.finished = int(state["finished"]) if "finished" in state else self.t
        last_q = np.asarray(state["last_q"], dtype=float)
        self.last_q = last_q.copy() if last_q.size else None
        self.recent.extend(json.loads(str(state["recent"])))
        self.filled.extend((int(a), int(b)) for a, b in np.asarray(state["filled"]).reshape(-1, 2))
        self.policy.set_state(json.loads(str(state["policy"])))
        if "blocks.rows" in state:
            self.blocks.set_state({"rows": state["blocks.rows"], "ts": state["blocks.ts"]})
            held = np.asarray(state["held.X"], dtype=float).reshape(-1, self.dims)
            held_ts = np.asarray(state["held.ts"], dtype=float)
            cuts = np.cumsum(np.asarray(state["held.sizes"], dtype=np.int64))[:-1]
            if held.shape[0]:
                self.held_X, self.held_ts = np.split(held, cuts), np.split(held_ts, cuts)
            cal = json.loads(str(state["calibration"]))
            self.profile_revision, self.profile_status = int(cal["revision"]), str(cal["status"])
            self.calib_index = int(cal["index"])
            self.hold_released = bool(cal.get("hold_released", False))
            self._job_count = int(cal.get("job_count", 0))
            self.calib_outcome = None if cal["outcome"] is None else selfcal.Outcome.from_state(cal["outcome"])
            if cal["moments"] is not None:
                self.moments.set_state(cal["moments"])
            window = np.asarray(state["calib.window"], dtype=float).reshape(-1, self.dims)
            self.calib_window = window if window.shape[0] else None
            self.calib_sd = np.asarray(state["calib.sd"], dtype=float)
            if self.history is not None and "history.rows" in state:
                self.history.set_state({"rows": state["history.rows"], "count": int(state["history.count"])})
        return self
