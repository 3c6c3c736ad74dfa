"""Writes the checkpoint fixtures of tests/service/stream/test_checkpoint_compat.py: the state of two streams
part-way, as the daemon's CheckpointStore writes it, and (expected.npz) what each stream publishes after it, up to
its end. The committed files were written by commit 89b0b75; the test reads them with the current code, continues
each stream and compares.

    .venv/bin/python tests/data/checkpoints/make_checkpoints.py tests/data/checkpoints
"""
import sys
from pathlib import Path

import numpy as np

from actseg.protocol import Frames, Open
from actseg.service.daemon.checkpoints import CheckpointStore
from actseg.service.daemon.config import PAPER_DEFAULTS, Limits, ModelDefaults
from actseg.service.stream.session import StreamSession
from actseg.service.stream.settings import resolve_settings

DT = 1 / 30
# (stream, the open, its daemon defaults, frames before the checkpoint, frames in all)
STREAMS = (
    ("fixed", Open("fixed", 3, DT, ["a", "b", "c"], noise_sd=np.array([0.02, 0.03, 0.04]), lag=6,
                   max_hypotheses=32, first_counter=5), PAPER_DEFAULTS, 150, 240),
    ("selfcal", Open("selfcal", 2, DT, lag=8, max_hypotheses=32), ModelDefaults(), 420, 1020),
)


def motion(T: int, dims: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    X = np.cumsum(rng.normal(scale=0.02, size=(T, dims)), axis=0)
    for b in range(T // 8, T, T // 8):
        X[b:] += rng.normal(scale=0.5, size=dims)
    return X


def feed(session: StreamSession, X: np.ndarray, first_counter: int, start: int, end: int) -> list:
    """Frames start..end in batches of 30; the published messages."""
    out = []
    for a in range(start, end, 30):
        b = min(a + 30, end)
        out.extend(session.process(Frames(session.stream, first_counter + a, np.arange(a, b) * DT, X[a:b])).published)
    return out


def published(msgs: list) -> dict:
    """The numbers of published messages: every update's p and every boundary's (frame, p, revision, final)."""
    p = [m.p for m in msgs if m.TYPE == "update"]
    events = [(m.frame, m.p, m.revision, m.final) for m in msgs if m.TYPE == "boundary"]
    return {"p": np.concatenate(p), "events": np.array(events, dtype=float).reshape(-1, 4),
            "types": np.array([m.TYPE for m in msgs])}


def main(out: Path) -> None:
    store = CheckpointStore(out)
    expected = {}
    for stream, msg, defaults, n, total in STREAMS:
        s = StreamSession(stream, resolve_settings(msg.settings(), defaults, Limits()), Limits())
        X = motion(total, msg.dims, seed=len(stream))
        feed(s, X, msg.first_counter, 0, n)
        store.write(stream, s.get_state())
        rest = feed(s, X, msg.first_counter, n, total) + s.close()
        expected.update({f"{stream}.{k}": v for k, v in published(rest).items()})
    np.savez(out / "expected.npz", **expected)
    store.flush()
    store.close()
    (out / "daemon.lock").unlink(missing_ok=True)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
