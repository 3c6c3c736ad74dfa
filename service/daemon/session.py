"""One stream: its engine, frame counters, sequence numbers and boundary events, without any sockets.

The daemon keeps one StreamSession per open stream; `actseg replay --local` drives the same class in-process,
which is why a replay through the daemon and a local replay give identical numbers.

Frame counters. The stream's frame t is source counter first_counter + t. A batch that jumps ahead leaves a gap:
the skipped counters become missing frames (time advances, no likelihood term; the engine's NaN rows), up to
limits.max_gap_frames. Frames at or below the highest counter seen are dropped: DUPLICATE_FRAMES if they were
processed (normal after a re-send), LATE_FRAMES if their slot was already filled in as missing. Timestamps must
not decrease. Every refusal is a SessionError with a protocol error code; the stream's state is unchanged by it.
"""
from __future__ import annotations

import math
import re
from collections import deque

import numpy as np

from actseg.protocol import Boundary, ErrorCode, Frames, Open, SnapshotReply, StreamClosed, StreamOpened, Update
from actseg.service.daemon.config import Limits, ModelDefaults
from actseg.service.daemon.events import event_id, make_policy

MAX_FILLED_RANGES = 64   # gap ranges remembered to tell late frames from duplicates
PROFILE_NAME = re.compile(r"[A-Za-z0-9_-]{1,64}")


class SessionError(Exception):
    def __init__(self, code: ErrorCode, message: str, counter: int | None = None, fatal: bool = False):
        super().__init__(message)
        self.code, self.message, self.counter, self.fatal = code, message, counter, fatal


def resolve_settings(msg: Open, defaults: ModelDefaults, limits: Limits) -> dict:
    """The settings a stream will run with: `open`'s values, nil ones from the daemon's [model] defaults."""
    s = msg.settings()
    s["velocity_prec"] = 1.0
    if msg.profile is not None or msg.granularity is not None:
        # settings the open message leaves nil come from the named profile (or the granularity's preset)
        # before the daemon's defaults; a peer may only name profiles, never paths on the daemon's host
        if msg.profile is not None and not PROFILE_NAME.fullmatch(msg.profile):
            raise SessionError(ErrorCode.BAD_SETTINGS, f"profile {msg.profile!r}: a name of letters, digits, '_' "
                                                       "and '-' (profiles live in the daemon's profile directory)")
        from actseg.service.calibration.profile import ProfileError, stream_settings
        try:
            prof = stream_settings(msg.profile, s["dims"], s["dt"], msg.granularity)
        except ProfileError as exc:
            raise SessionError(ErrorCode.BAD_SETTINGS, str(exc)) from None
        for name in ("order", "noise_sd", "coef_var", "nu", "hazard", "lag", "max_hypotheses"):
            if s[name] is None and prof.get(name) is not None:
                s[name] = prof[name]
        s["velocity_prec"] = float(prof.get("velocity_prec", 1.0))
    for name in ("order", "noise_sd", "coef_var", "hazard", "lag", "max_hypotheses"):
        if s[name] is None:
            s[name] = getattr(defaults, name)
    if s["nu"] is None and defaults.nu is not None:
        s["nu"] = defaults.nu
    if s["dims"] > limits.max_dims:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED, f"dims={s['dims']} exceeds this daemon's {limits.max_dims}")
    if s["lag"] > limits.max_lag:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED, f"lag={s['lag']} exceeds this daemon's {limits.max_lag}")
    if s["max_hypotheses"] == 0 or s["max_hypotheses"] > limits.max_hypotheses:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED, f"max_hypotheses={s['max_hypotheses']}: this daemon allows "
                                                     f"1..{limits.max_hypotheses} (exact filtering is not served)")
    need = engine_bytes(s)
    if need > limits.max_stream_bytes:
        raise SessionError(ErrorCode.LIMIT_EXCEEDED,
                           f"these settings need {need / 2**20:.0f} MiB of engine memory; this daemon allows "
                           f"{limits.max_stream_bytes / 2**20:.0f} MiB per stream (fewer max_hypotheses or dims)")
    if s["nu"] is not None and not s["nu"] > s["dims"] - 1:
        raise SessionError(ErrorCode.BAD_SETTINGS, f"nu={s['nu']} must exceed dims-1={s['dims'] - 1}")
    return s


def engine_bytes(settings: dict) -> int:
    """Memory the engine allocates for a stream: per run-length hypothesis the Gauss-Wishart statistics
    (8 * (L(L+1)/2 + S(S+1)/2 + S*L + 2) bytes, S = order + 1) plus 16 bytes of weights, for max_hypotheses + 1
    slots (the statistics' rounded up: slot_capacity), and the D x (D+1) lag table. An open asking for more than
    limits.max_stream_bytes is refused, so that one message cannot make the daemon allocate gigabytes (dims 512
    with 4096 hypotheses would be 4 GB)."""
    from actseg.service.models.gauss_wishart_poly import slot_capacity
    L, S, R, D = settings["dims"], settings["order"] + 1, settings["max_hypotheses"], settings["lag"]
    statistics = slot_capacity(R + 1) * 8 * (L * (L + 1) // 2 + S * (S + 1) // 2 + S * L + 2)
    return statistics + (R + 1) * 16 + 8 * max(D, 1) * (D + 1)


def same_settings(a: dict, b: dict) -> bool:
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x, dtype=float), np.asarray(y, dtype=float)):
                return False
        elif x != y:
            return False
    return True


_MODEL_CACHE: "OrderedDict" = None
MODEL_CACHE_SIZE = 32


def _model(settings: dict):
    """The observation model for these settings, shared between streams that use the same ones.

    Building a GaussWishartPoly tabulates per-length factors (a noticeable fraction of a second at L = 30), and
    the daemon would block every stream for that long on each open; a model is immutable once built (the
    per-hypothesis statistics live in each segmenter), so streams with equal settings can share one.
    """
    global _MODEL_CACHE
    from collections import OrderedDict

    from actseg.service import GaussWishartPoly
    if _MODEL_CACHE is None:
        _MODEL_CACHE = OrderedDict()
    noise = settings["noise_sd"]
    noise_key = tuple(np.asarray(noise, dtype=float).tolist()) if isinstance(noise, np.ndarray) else float(noise)
    velocity_prec = float(settings.get("velocity_prec", 1.0))   # a profile's zero-velocity prior
    key = (settings["dims"], settings["order"], float(settings["dt"]), float(settings["coef_var"]),
           None if settings["nu"] is None else float(settings["nu"]), noise_key, velocity_prec)
    model = _MODEL_CACHE.get(key)
    if model is None:
        noise_sd = np.asarray(noise, dtype=float) if isinstance(noise, np.ndarray) else noise
        if velocity_prec == 1.0:
            model = GaussWishartPoly(dims=settings["dims"], order=settings["order"], dt=settings["dt"],
                                     coef_var=settings["coef_var"], nu=settings["nu"], noise_sd=noise_sd)
        else:
            from actseg.service.calibration.evidence import make_model
            model = make_model(settings["dims"], settings["dt"], settings["order"], noise_sd, settings["coef_var"],
                               settings["nu"], velocity_prec)
        _MODEL_CACHE[key] = model
        while len(_MODEL_CACHE) > MODEL_CACHE_SIZE:
            _MODEL_CACHE.popitem(last=False)
    else:
        _MODEL_CACHE.move_to_end(key)
    return model


def build_segmenter(settings: dict):
    """The engine for resolved settings (the BRIEF's API). NaN rows are missing frames, never an error."""
    from actseg.service import OnlineSegmenter

    return OnlineSegmenter(_model(settings), hazard=settings["hazard"], lag=settings["lag"],
                           max_hypotheses=settings["max_hypotheses"], on_nan="missing")


_add_reduce = np.add.reduce


class Admitted:
    """A frames message's engine work (StreamSession.admit): X the block the engine runs (a gap's missing rows
    first), t0 the stream's frame index of its first row; what finish needs to publish and record it."""
    __slots__ = ("X", "ts_all", "x", "ts", "counter", "t0")

    def __init__(self, X, ts_all, x, ts, counter, t0):
        self.X, self.ts_all, self.x, self.ts, self.counter, self.t0 = X, ts_all, x, ts, counter, t0


class FramesOutcome:
    """What one frames message did (a plain class with slots: one is made per message)."""
    __slots__ = ("published", "accepted", "missing", "nan_frames", "partial_frames", "duplicates", "late",
                 "warning", "work")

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


class StreamSession:
    def __init__(self, stream: str, settings: dict, limits: Limits, threshold: float = 0.5,
                 keep_recent: int = 256, recorder=None, segmenter=None, policy: str = "detector"):
        self.stream = stream
        self.topic = stream.encode()
        self.settings = settings
        self.limits = limits
        self.dims, self.lag, self.dt = settings["dims"], settings["lag"], settings["dt"]
        self.all_lags = settings["all_lags"]
        self.seg = segmenter if segmenter is not None else build_segmenter(settings)
        self.policy = make_policy(self.lag, threshold, self.dt, policy)
        self.first_counter = settings["first_counter"]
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
        self.t = 0                               # the stream's next frame index (frames admitted for the engine)
        self.finished = 0                        # frames whose results are published (= t between batches)
        # checkpoints (the daemon's CheckpointStore writes them; see server.py)
        self.awaiting_resume = False             # restored: a counter gap means frames lost in the crash
        self.frames_since_checkpoint = 0
        self.last_checkpoint = -math.inf         # monotonic time of the last checkpoint taken
        self.checkpoint_pending = False
        self.durable_counter = -1                # highest counter covered by a completed checkpoint
        self.last_peer: tuple | None = None      # the envelope of the last peer that sent frames (durable acks)

    # -- sequence numbers -----------------------------------------------------------------------------------
    def _next_seq(self) -> int:
        self.seq += 1
        return self.seq

    @property
    def frames(self) -> int:
        """Frames the engine has absorbed and published (received and filled in); counted here, the BRIEF's engine
        API has no frame counter."""
        return self.finished

    def opened_message(self) -> StreamOpened:
        s = self.settings
        return StreamOpened(self.stream, self._next_seq(), s["dims"], s["dt"], list(s["channels"]), s["order"],
                            s["noise_sd"], s["coef_var"], s["nu"], s["hazard"], s["lag"], s["max_hypotheses"],
                            s["all_lags"], s["first_counter"], None, None)

    # -- frames ---------------------------------------------------------------------------------------------
    def _classify_old(self, start: int, end: int) -> tuple[int, int]:
        late = 0
        for a, b in self.filled:
            late += max(0, min(b, end) - max(a, start))
        return (end - start) - late, late

    def process(self, msg: Frames) -> FramesOutcome:
        """admit, the engine, finish: one message from start to end (`actseg replay --local`, the tests)."""
        out = self.admit(msg)
        work = out.work
        if work is not None:
            try:
                Q = self.seg.run_finite(work.X)
            except Exception as exc:   # the engine checked the block before touching its state, or it is corrupt
                raise self.engine_failed(exc, work.counter) from exc
            self.finish(out, Q)
        return out

    def engine_failed(self, exc: Exception, counter: int) -> SessionError:
        return SessionError(ErrorCode.INTERNAL, f"engine failed: {type(exc).__name__}: {exc}", counter, fatal=True)

    def admit(self, msg: Frames) -> FramesOutcome:
        """Everything about a frames message but the engine: checks, counters, gaps and timestamps. A refusal
        raises SessionError and changes nothing. Otherwise the counters move on at once (so that the stream's
        next message can be admitted while the engine still runs this one) and ``out.work`` says what the
        engine must run; ``finish`` then publishes its result. The daemon admits a batch's messages, runs their
        engines together on its engine threads (service/daemon/engine_pool.py), then finishes them; a stream's
        messages are admitted, run and finished in their order."""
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
        X = x if x.dtype == np.float64 else x.astype(np.float64)
        ts_all = ts
        if gap:
            X = np.vstack([np.full((gap, self.dims), np.nan), X])
            ts_all = np.concatenate([np.full(gap, np.nan), ts])
        # False for any NaN (an overflow only takes the slow path). A ufunc reduction, not a dot: numpy's dot
        # releases the GIL even for 30 numbers, and an engine thread then has to win it back from the loop
        # thread (a py-spy profile at 50 streams had 15% of its samples waiting on that line).
        finite = math.isfinite(_add_reduce(x, axis=None))
        if not finite:
            nan_rows = np.isnan(x).any(axis=1)
            out.nan_frames = int(nan_rows.sum())
            out.partial_frames = int((nan_rows & ~np.isnan(x).all(axis=1)).sum())
        if not finite or gap:
            # the engine's own check of the block (partially observed rows become missing ones); frames are
            # finite or NaN (the codec refuses inf), so when they are all finite it is skipped
            try:
                X = self.seg.check_block(X)
            except Exception as exc:
                raise self.engine_failed(exc, counter) from exc
        elif not X.flags.c_contiguous:
            X = np.ascontiguousarray(X)
        out.work = Admitted(X, ts_all, x, ts, counter, self.t)
        self.t += X.shape[0]
        self.frames_since_checkpoint += X.shape[0]
        self.awaiting_resume = False
        if gap:
            self.filled.append((self.next_counter, counter))
        self.next_counter = counter + x.shape[0]
        self.last_ts = first_ts if ts.shape[0] == 1 else float(ts[-1])
        self.frames_received += x.shape[0]
        out.accepted, out.missing = x.shape[0], gap
        return out

    def finish(self, out: FramesOutcome, Q: np.ndarray) -> None:
        """The engine's q block for ``out.work``: the update, boundary events and recording."""
        work = out.work
        p = Q if self.all_lags else Q[:, self.lag].copy()
        out.published.append(Update(self.stream, self._next_seq(), work.t0, self.lag, p, work.ts_all))
        out.published.extend(self._boundaries(self.policy.feed(work.t0, Q)))
        self.last_q = Q[-1].copy()
        self.finished = work.t0 + Q.shape[0]
        if self.recorder is not None:
            self.recorder.append(work.counter, work.ts, work.x)

    def _boundaries(self, events) -> list[Boundary]:
        msgs = []
        for ev in events:
            # q sums rounded terms and can exceed 1 by an ulp or two; the protocol's p is in [0, 1] and a
            # subscriber refuses anything else, so the event would be lost: clamp (publications skip validation)
            p = min(1.0, max(0.0, float(ev.p)))
            msg = Boundary(self.stream, self._next_seq(), event_id(self.stream, ev.event_key()), ev.frame,
                           ev.frame * self.dt, p, ev.revision, ev.final, ev.confirmed)
            self.recent.append({"id": msg.id, "seq": msg.seq, "frame": msg.frame, "time": msg.time, "p": msg.p,
                                "revision": msg.revision, "final": msg.final, "confirmed": msg.confirmed})
            msgs.append(msg)
        return msgs

    # -- end of stream --------------------------------------------------------------------------------------
    def close(self, reason: str = "close") -> list:
        """Final events (frames that never reached lag D) and stream_closed; finishes the recording."""
        if self.closed:
            return []
        self.closed = True
        last = self.finished - 1        # (a stream that ends because its engine failed: frames admitted after
                                        # the failure never ran)
        msgs = self._boundaries(self.policy.flush(last, self.last_q)) if last >= 0 else []
        msgs.append(StreamClosed(self.stream, self._next_seq(), self.finished, reason))
        if self.recorder is not None:
            self.recorder.finish()
            self.recorder = None
        return msgs

    # -- snapshots (Clone pattern) --------------------------------------------------------------------------
    def snapshot(self) -> SnapshotReply:
        frame = self.t - 1 if self.last_q is not None else None
        return SnapshotReply(self.stream, max(self.seq, 0), self.dims, self.dt, self.lag, frame,
                             None if self.last_q is None else self.last_q.copy(), list(self.recent),
                             self.next_counter)

    def summary(self) -> dict:
        return {"stream": self.stream, "dims": self.dims, "lag": self.lag, "frames": self.t,
                "seq": max(self.seq, 0), "next_counter": self.next_counter}

    # -- checkpoints ----------------------------------------------------------------------------------------
    def get_state(self) -> dict:
        """Everything needed to continue exactly: engine state, counters, seq, events. Arrays, numbers and
        strings only (an .npz without pickles holds it)."""
        import json
        state = {f"engine.{k}": v for k, v in self.seg.get_state().items()}
        settings = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in self.settings.items()}
        state.update({
            "stream": self.stream, "settings": json.dumps(settings),
            "noise_sd_is_array": isinstance(self.settings["noise_sd"], np.ndarray),
            "next_counter": self.next_counter, "last_ts": self.last_ts, "seq": self.seq,
            "frames_received": self.frames_received, "t": self.t,
            "last_q": np.zeros(0) if self.last_q is None else self.last_q.copy(),
            "recent": json.dumps(list(self.recent)),
            "filled": np.array(list(self.filled), dtype=np.int64).reshape(-1, 2),
            "policy": json.dumps(self.policy.get_state()),
        })
        return state

    @classmethod
    def from_state(cls, state: dict, limits: Limits, threshold: float = 0.5, keep_recent: int = 256,
                   recorder=None, policy: str = "detector") -> "StreamSession":
        import json

        from actseg.service import OnlineSegmenter
        settings = json.loads(str(state["settings"]))
        if bool(state["noise_sd_is_array"]):
            settings["noise_sd"] = np.asarray(settings["noise_sd"], dtype=float)
        engine = {k[len("engine."):]: v for k, v in state.items() if k.startswith("engine.")}
        seg = OnlineSegmenter.from_state(_model(settings), engine, hazard=settings["hazard"])
        self = cls(str(state["stream"]), settings, limits, threshold, keep_recent, recorder, segmenter=seg,
                   policy=policy)
        self.next_counter = int(state["next_counter"])
        self.last_ts = float(state["last_ts"])
        self.seq = int(state["seq"])
        self.frames_received = int(state["frames_received"])
        self.t = self.finished = int(state["t"])
        last_q = np.asarray(state["last_q"], dtype=float)
        self.last_q = last_q.copy() if last_q.size else None
        self.recent.extend(json.loads(str(state["recent"])))
        self.filled.extend((int(a), int(b)) for a, b in np.asarray(state["filled"]).reshape(-1, 2))
        self.policy.set_state(json.loads(str(state["policy"])))
        return self
