"""Per-stream checkpoints in --state-dir: the complete StreamSession state, written atomically.

One file per stream, <state_dir>/<stream>.ckpt.npz, replaced as a whole: the state goes to a temporary file in
the same directory, which is fsynced, renamed over the old checkpoint, and the directory fsynced, so a crash at
any moment leaves either the old or the new checkpoint, never a torn one. The arrays are numbers and strings
only (np.load with allow_pickle=False reads them back). A checkpoint that cannot be read at start-up is moved
aside to <stream>.ckpt.npz.corrupt-<time> and logged, and the daemon starts without that stream.

Writing happens off the event loop (one writer thread, so checkpoints of a stream are written in order); the
state itself is copied on the loop (get_state), so the engine may continue while the file is written.
"""
from __future__ import annotations

import logging
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from actseg.protocol.limits import STREAM_ID_RE

log = logging.getLogger("actseg.daemon.checkpoints")
SUFFIX = ".ckpt.npz"


class CheckpointStore:
    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="checkpoint")

    def path(self, stream: str) -> Path:
        return self.directory / f"{stream}{SUFFIX}"

    def write(self, stream: str, state: dict) -> None:
        """Synchronously and atomically replace the stream's checkpoint."""
        target = self.path(stream)
        tmp = self.directory / f".{stream}{SUFFIX}.tmp"
        with open(tmp, "wb") as f:
            np.savez(f, **state)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
        self._fsync_dir()

    def write_async(self, stream: str, state: dict) -> Future:
        return self._writer.submit(self.write, stream, state)

    def remove(self, stream: str) -> None:
        """The stream closed: its checkpoint must not resurrect it (queued behind pending writes)."""
        def _remove():
            try:
                self.path(stream).unlink()
            except FileNotFoundError:
                pass
            self._fsync_dir()
        self._writer.submit(_remove)

    def load_all(self) -> list[tuple[str, dict]]:
        out = []
        for path in sorted(self.directory.glob(f"*{SUFFIX}")):
            stream = path.name[:-len(SUFFIX)]
            if not STREAM_ID_RE.fullmatch(stream):
                continue
            try:
                with np.load(path, allow_pickle=False) as z:
                    state = {k: z[k] for k in z.files}
                out.append((stream, state))
            except Exception as exc:   # torn by a disk error, or not ours: keep it for inspection, start without
                aside = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
                os.replace(path, aside)
                log.error("unreadable checkpoint moved aside", extra={"stream": stream, "path": str(aside),
                                                                      "error": f"{type(exc).__name__}: {exc}"})
        return out

    def flush(self, timeout: float | None = None) -> None:
        """Wait for every queued write to finish."""
        self._writer.submit(lambda: None).result(timeout)

    def close(self) -> None:
        self._writer.shutdown(wait=True)

    def _fsync_dir(self) -> None:
        fd = os.open(self.directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
