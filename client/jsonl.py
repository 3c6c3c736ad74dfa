"""JSON lines of published messages, shared by `actseg watch --jsonl` and `actseg replay --local --jsonl`
(one formatter, so a replay through the daemon and a local replay can be compared line by line):

    {"type": "update", "stream": s, "seq": n, "frame": t, "lag": D, "p": q_t(D)}      one line per frame
        (+ "q": [q_t(0), ..., q_t(D)] when the stream publishes all lags)
    {"type": "boundary", "stream": s, "frame": b, "time": seconds, "p": p, "seq": n, "id": "s:b"}
    {"type": "stream_profile", "stream": s, "seq": n, "frame": f, "status": ..., "order": ..., ...}
        every field of the message (the settings a stream uses from input frame f on)

Frames are input frames: an update row of a decimated stream is at frame + i*step.

Floats are written with Python's repr, which round-trips float64 exactly.
"""
from __future__ import annotations

import json

import numpy as np

from actseg.protocol import Boundary, StreamProfile, Update


def lines(msg) -> list[dict]:
    if isinstance(msg, Update):
        p = msg.p
        if p.ndim == 1:
            return [{"type": "update", "stream": msg.stream, "seq": msg.seq, "frame": msg.frame + i * msg.step,
                     "lag": msg.lag, "p": float(v)} for i, v in enumerate(p.tolist())]
        return [{"type": "update", "stream": msg.stream, "seq": msg.seq, "frame": msg.frame + i * msg.step,
                 "lag": msg.lag, "p": row[msg.lag], "q": row} for i, row in enumerate(p.tolist())]
    if isinstance(msg, StreamProfile):
        d = {"type": msg.TYPE, **msg.to_dict()}
        if isinstance(d["noise_sd"], np.ndarray):
            d["noise_sd"] = d["noise_sd"].tolist()
        return [d]
    if isinstance(msg, Boundary):
        return [{"type": "boundary", "stream": msg.stream, "frame": msg.frame, "time": msg.time, "p": msg.p,
                 "seq": msg.seq, "id": msg.id}]
    return []


def dumps(obj: dict) -> str:
    return json.dumps(obj)


class JsonlWriter:
    def __init__(self, path: str):
        import sys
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
