"""Per-stream checkpoints in --state-dir: the complete StreamSession state, written atomically.

One file per stream, <state_dir>/<stream>.ckpt.npz, replaced as a whole: the state goes to a temporary file in
the same directory, which is fsynced, renamed over the old checkpoint, and the directory fsynced, so a crash at
any moment leaves either the old or the new checkpoint, never a torn one. The arrays are numbers and strings
only (np.load with allow_pickle=False reads them back). A checkpoint that cannot be read at start-up is moved
aside to <stream>.ckpt.npz.corrupt-<time> and logged, and the daemon starts without that stream.

The directory belongs to one daemon: the store holds an exclusive fcntl.flock on <state_dir>/daemon.lock (which
holds the daemon's pid) for its whole life. A second daemon on the same directory fails to start with
StateDirLocked naming the holder, instead of restoring and serving streams the first one serves. The OS drops the
lock when the process dies, however it dies, so a kill -9 never leaves a stale lock behind.

Writing happens off the event loop (one writer thread, so checkpoints of a stream are written in order); the
state itself is copied on the loop (get_state), so the engine may continue while the file is written.
"""
from __future__ import annotations

import errno
import fcntl
import logging
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np

from actseg.protocol.limits import STREAM_ID_RE
from actseg.service.daemon.addresses import StartupError

log = logging.getLogger("actseg.daemon.checkpoints")
SUFFIX = ".ckpt.npz"
LOCK_NAME = "daemon.lock"


class StateDirLocked(StartupError):
    """Another process holds the state directory's lock; ``pid`` is the holder's (None if it wrote none)."""

    def __init__(self, directory: Path, pid: int | None):
        holder = f"pid {pid}" if pid is not None else "another process"
        super().__init__(f"the state directory {directory} is in use by another actseg serve ({holder}); "
                         f"stop that one first or give this daemon its own --state-dir",
                         state_dir=str(directory), holder_pid=pid, flag="--state-dir", config_key="state_dir")
        self.directory, self.pid = directory, pid


def lock_directory(directory: Path, write_pid: bool = True) -> int:
    """Take the directory's exclusive lock and write our pid into the lock file; returns its descriptor, which
    must stay open for as long as the lock is to be held (closing it, or the process ending, releases it)."""
    path = directory / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        try:
            text = os.pread(fd, 64, 0).decode("ascii", "replace").strip()
        except OSError:
            text = ""
        os.close(fd)
        if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise StateDirLocked(directory, int(text) if text.isdigit() else None) from None
        raise
    if not write_pid:
        return fd
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def check_directory_free(directory: str | Path) -> None:
    """Start-up's early check (before the ports and the warm-up): raise StateDirLocked if a daemon holds the
    directory. The lock is taken and released here; CheckpointStore takes it for good."""
    directory = Path(directory)
    if not (directory / LOCK_NAME).exists():
        return
    os.close(lock_directory(directory, write_pid=False))


class CheckpointStore:
    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock_fd = lock_directory(self.directory)     # first: nothing is read before the directory is ours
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

    def load_all(self, admit=None):
        """Every readable checkpoint as (stream, state), the most recently written first. `admit(stream, z)`,
        given the still unread file (np.load's lazy NpzFile), decides before its arrays are read: a checkpoint
        it refuses stays on disk, unread."""
        paths = []
        for path in self.directory.glob(f"*{SUFFIX}"):
            try:
                paths.append((-path.stat().st_mtime, path.name, path))
            except OSError:
                continue
        for _, _, path in sorted(paths):
            stream = path.name[:-len(SUFFIX)]
            if not STREAM_ID_RE.fullmatch(stream):
                continue
            state = self._load(stream, path, admit)
            if state is not None:
                yield stream, state

    def load(self, stream: str) -> dict | None:
        """One stream's checkpoint (None if there is none, or it was unreadable and moved aside)."""
        path = self.path(stream)
        return self._load(stream, path) if path.exists() else None

    def _load(self, stream: str, path: Path, admit=None) -> dict | None:
        try:
            with np.load(path, allow_pickle=False) as z:
                if admit is not None and not admit(stream, z):
                    return None
                return {k: z[k] for k in z.files}
        except OSError as exc:
            if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOMEM):
                raise                  # the daemon's trouble, not the file's: leave it where it is
            self._aside(stream, path, exc)
        except Exception as exc:   # torn by a disk error, or not ours: keep it for inspection, start without
            self._aside(stream, path, exc)
        return None

    def _aside(self, stream: str, path: Path, exc: Exception) -> None:
        aside = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
        os.replace(path, aside)
        log.error("unreadable checkpoint moved aside", extra={"stream": stream, "path": str(aside),
                                                              "error": f"{type(exc).__name__}: {exc}"})

    def flush(self, timeout: float | None = None) -> None:
        """Wait for every queued write to finish."""
        self._writer.submit(lambda: None).result(timeout)

    def close(self) -> None:
        self._writer.shutdown(wait=True)
        if self._lock_fd is not None:
            os.close(self._lock_fd)         # releases the lock (the pid stays: it is read only while locked)
            self._lock_fd = None

    def _fsync_dir(self) -> None:
        fd = os.open(self.directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
