"""JSON lines of published messages, shared by `actseg watch --jsonl` and `actseg replay --local --jsonl`
(one formatter, so a replay through the daemon and a local replay can be compared line by line):

    {"type": "update", "stream": s, "seq": n, "frame": t, "lag": D, "p": q_t(D)}      one line per frame
        (+ "q": [q_t(0), ..., q_t(D)] when the stream publishes all lags)
    {"type": "boundary", "stream": s, "frame": b, "time": seconds, "p": p, "seq": n, "id": "s:b"}

Floats are written with Python's repr, which round-trips float64 exactly.
"""
from __future__ import annotations

import json

from actseg.protocol import Boundary, Update


def lines(msg) -> list[dict]:
    if isinstance(msg, Update):
        p = msg.p
        if p.ndim == 1:
            return [{"type": "update", "stream": msg.stream, "seq": msg.seq, "frame": msg.frame + i,
                     "lag": msg.lag, "p": float(v)} for i, v in enumerate(p.tolist())]
        return [{"type": "update", "stream": msg.stream, "seq": msg.seq, "frame": msg.frame + i, "lag": msg.lag,
                 "p": row[msg.lag], "q": row} for i, row in enumerate(p.tolist())]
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
