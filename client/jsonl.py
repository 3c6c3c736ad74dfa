"""JSON lines of published messages, shared by `actseg watch --jsonl` and `actseg replay --local --jsonl`
(one formatter, so a replay through the daemon and a local replay can be compared line by line).

Every published message becomes lines that carry every field of the message (protocol/SPEC.md), under the
message's type:

    {"type": "stream_opened", "stream": s, "incarnation": i, "seq": n, "dims": L, "dt": seconds,
     "channels": [...], "order": K, ..., "first_counter": c, "profile": null, "granularity": null}
                                                                                     the stream's settings
    {"type": "update", "stream": s, "incarnation": i, "seq": n, "frame": t, "lag": D, "p": q_t(D),
     "ts": seconds}                                                                               one per frame
        (+ "q": [q_t(0), ..., q_t(D)] before "ts" when the stream publishes all lags; "ts" is the source
        timestamp of frame t, null for a frame the daemon filled in as missing)
    {"type": "boundary", "stream": s, "incarnation": i, "frame": b, "time": seconds, "p": p, "seq": n,
     "id": "s:b", "revision": r, "final": bool, "confirmed": bool}   every publication of an event, revisions too
    {"type": "stream_profile", "stream": s, "incarnation": i, "seq": n, "revision": r, "frame": f,
     "status": ..., "order": K, ...}                   the settings a stream uses from input frame f on
    {"type": "stream_closed", "stream": s, "incarnation": i, "seq": n, "frames": T, "reason": why}

Frames are input frames: the update row i of a decimated stream (step m) is at frame + i*m.

"incarnation" says which opening of the stream id a line belongs to (protocol/incarnation.py): a stream closed
and opened again writes its lines under a new, higher one, with seq and event ids starting again. It is the one
field in which a replay through the daemon and a local replay differ (each opening draws its own).

A boundary event is published when it opens, again at each revision (same id, higher revision) and finally with
"final": true; "confirmed": false on a final line retracts the event. `actseg.client.boundary_events.standing`
turns the lines back into the events that stand.

Floats are written with Python's repr, which round-trips float64 exactly.
"""
from __future__ import annotations

import json
import math
import sys

import numpy as np

from actseg.protocol import Boundary, StreamClosed, StreamOpened, StreamProfile, Update


def _plain(value):
    """A field value as JSON: arrays as lists, numpy scalars as Python numbers."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _timestamp(value: float):
    return None if math.isnan(value) else value


def _fields(msg) -> dict:
    out = {"type": msg.TYPE}
    out.update((f.name, _plain(getattr(msg, f.name))) for f in msg.FIELDS)
    return out


def lines(msg) -> list[dict]:
    if isinstance(msg, Update):
        p, ts = msg.p, [_timestamp(v) for v in np.asarray(msg.ts, dtype=np.float64).tolist()]
        if p.ndim == 1:
            return [{"type": "update", "stream": msg.stream, "incarnation": msg.incarnation, "seq": msg.seq,
                     "frame": msg.frame + i * msg.step, "lag": msg.lag, "p": float(v), "ts": ts[i]}
                    for i, v in enumerate(p.tolist())]
        return [{"type": "update", "stream": msg.stream, "incarnation": msg.incarnation, "seq": msg.seq,
                 "frame": msg.frame + i * msg.step, "lag": msg.lag, "p": row[msg.lag], "q": row, "ts": ts[i]}
                for i, row in enumerate(p.tolist())]
    if isinstance(msg, Boundary):
        return [{"type": "boundary", "stream": msg.stream, "incarnation": msg.incarnation, "frame": msg.frame,
                 "time": msg.time, "p": msg.p, "seq": msg.seq, "id": msg.id, "revision": msg.revision,
                 "final": msg.final, "confirmed": msg.confirmed}]
    if isinstance(msg, (StreamOpened, StreamClosed, StreamProfile)):
        return [_fields(msg)]
    return []


def dumps(obj: dict) -> str:
    return json.dumps(obj)


class JsonlWriter:
    def __init__(self, path: str):
        self._own = path != "-"
        self.file = open(path, "w", buffering=1 << 16) if self._own else sys.stdout

    def write(self, msg) -> int:
        out = lines(msg)
        for obj in out:
            self.file.write(dumps(obj) + "\n")
        return len(out)

    def flush(self) -> None:
        self.file.flush()

    def close(self) -> None:
        self.flush()
        if self._own:
            self.file.close()
