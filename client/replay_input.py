"""What `actseg replay` plays: frames, dt, channel names, and per-frame source counters and timestamps.

Recorded sessions (`actseg serve --record-dir`, .npz with `counters`) are read exactly as archived, so the
replay re-sends the same counters (same gaps) and timestamps. Other files go through
actseg.client.readers.load_recording (ASF/AMC, BVH, C3D, CSV, NPZ with X and dt); their counters are 0..T-1 and
timestamps i*dt (or the file's own).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from actseg.client.readers import load_recording, select_channel_indices


@dataclass
class ReplayInput:
    X: np.ndarray              # (T, L) float64
    dt: float
    channels: list
    counters: np.ndarray       # (T,) int64, increasing
    timestamps: np.ndarray     # (T,) float64 seconds, non-decreasing
    source: str
    settings: dict | None = None   # a recorded session's stream settings
    first_counter: int = 0         # the stream's first counter (frames before the first one sent were missing)

    @property
    def dims(self) -> int:
        return self.X.shape[1]


def default_stream_name(path) -> str:
    name = re.sub(r"[^A-Za-z0-9_.\-]", "_", Path(path).stem)[:64]
    return name or "replay"


def _recorded_session(path: Path, channels, fps) -> ReplayInput | None:
    if path.suffix.lower() != ".npz":
        return None
    with np.load(path, allow_pickle=False) as z:
        if "counters" not in z.files:
            return None
        X = np.asarray(z["X"], dtype=np.float64)
        counters = np.asarray(z["counters"], dtype=np.int64)
        ts = np.asarray(z["timestamps"], dtype=np.float64)
        dt = float(z["dt"])
        settings = json.loads(str(z["settings"])) if "settings" in z.files else None
        if "channels" in z.files:
            names = [str(c) for c in z["channels"]]
        else:
            # the stream's own names as it was opened: a stream opened without names replays without them
            names = [str(c) for c in (settings or {}).get("channels", [f"ch{i}" for i in range(X.shape[1])])]
    if fps is not None:
        dt = 1.0 / float(fps)
    if channels is not None:
        names = names or [f"ch{i}" for i in range(X.shape[1])]
        keep = list(select_channel_indices(names, channels))
        X, names = X[:, keep], [names[i] for i in keep]
    if X.shape[0] != counters.shape[0] or ts.shape[0] != X.shape[0]:
        raise ValueError(f"{path}: X, counters and timestamps differ in length")
    first = int(settings.get("first_counter", counters[0])) if settings else int(counters[0]) if counters.size else 0
    return ReplayInput(np.ascontiguousarray(X), dt, names, counters, ts, str(path), settings, first)


def load_replay_input(path, channels=None, fps=None, degrees=None, angles=None, unwrap=None,
                      report=None) -> ReplayInput:
    """degrees, angles, unwrap, report: as load_recording's, for capture files (a recorded session is replayed
    as archived: already in radians, as it was streamed)."""
    path = Path(path)
    recorded = _recorded_session(path, channels, fps)
    if recorded is not None:
        if degrees is not None or angles is not None or unwrap is not None:
            raise ValueError(f"{path} is a recorded session, replayed exactly as it was streamed: "
                             f"--degrees/--radians, --angles and --unwrap/--no-unwrap do not apply")
        return recorded
    rec = load_recording(path, channels=channels, fps=fps, degrees=degrees, angles=angles, unwrap=unwrap,
                         report=report)
    X, dt, names, ts = rec.X, rec.dt, list(rec.channels), rec.timestamps
    T = X.shape[0]
    ts = np.arange(T) * dt if ts is None else np.asarray(ts, dtype=np.float64)
    return ReplayInput(np.ascontiguousarray(X, dtype=np.float64), float(dt), names, np.arange(T, dtype=np.int64),
                       ts, str(path))


def batches(inp: ReplayInput, batch: int):
    """(first counter, timestamps, frames, start, end) blocks of at most `batch` consecutive counters (split at
    counter gaps, which the daemon then fills with missing frames exactly as it did live)."""
    counters = inp.counters
    T = inp.X.shape[0]
    start = 0
    while start < T:
        end = min(start + batch, T)
        breaks = np.flatnonzero(np.diff(counters[start:end]) != 1)
        if breaks.size:
            end = start + int(breaks[0]) + 1
        yield int(counters[start]), inp.timestamps[start:end], inp.X[start:end], start, end
        start = end
