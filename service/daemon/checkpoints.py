"""Per-stream checkpoints in --state-dir: the complete StreamSession state, written atomically.

One file per stream, <state_dir>/<stream>.ckpt.npz, replaced as a whole: the state goes to a temporary file in
the same directory, which is fsynced, renamed over the old checkpoint, and the directory fsynced, so a crash at
any moment leaves either the old or the new checkpoint, never a torn one. The arrays are numbers and strings
only (np.load with allow_pickle=False reads them back). A checkpoint that cannot be read at start-up is moved
aside to <stream>.ckpt.npz.corrupt-<time> and logged, and the daemon starts without that stream. Each checkpoint is
bound to its stream and to a generation (CheckpointStore): a foreign or rolled-back file is refused.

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
import json
import logging
import os
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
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


JOURNAL_NAME = "checkpoints.journal"
MAX_CLOSED_IN_JOURNAL = 256    # closed streams remembered (a copy of their checkpoint put back is refused); the
                               # journal is rewritten with every checkpoint, so it stays small


@dataclass(frozen=True)
class Refusal:
    """A checkpoint that was not restored: why, and the stream's last durably acknowledged counter + 1 by the
    journal (None if the journal has no entry), from which a fresh `open` may start (CANNOT_RESUME)."""
    stream: str
    reason: str
    next_counter: int | None
    path: str | None


class CheckpointStore:
    """The state directory: one checkpoint per stream plus a journal of what this directory last wrote.

    Identity. Every checkpoint holds its stream id and a generation: 1 for a stream's first checkpoint in this
    directory, +1 for each after. The journal (<state_dir>/checkpoints.journal, JSON, replaced atomically after
    each checkpoint) records per stream the last generation written, its next counter and whether the stream
    was closed. At start-up a checkpoint is restored only if its stream id is its file's name and its
    generation is not older than the journal's (not equal either, for a closed stream): a file of another
    stream, an older copy of the stream's own (a rollback: its durable acks cover frames it does not hold) or
    the checkpoint of a closed stream is refused, moved aside to <name>.refused-<time>, and reported as a
    Refusal; so is a stream the journal has as live whose checkpoint is gone. A checkpoint newer than the journal
    (a crash between the two renames) is restored. Without a journal entry (a directory of an earlier version)
    the identity check alone applies.

    Faults. A write that fails (ENOSPC, EFBIG, EROFS, EIO, EMFILE) removes its temporary file, so a full volume
    is not starved further by half-written state, and raises; the stream's previous checkpoint stays. Temporary
    files a crash left are removed when the store opens."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock_fd = lock_directory(self.directory)     # first: nothing is read before the directory is ours
        self._writer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="checkpoint")
        self.removed_temp_files = self._remove_temp_files()
        self.journal = self._read_journal()                 # stream -> {"generation", "next_counter", "closed"}
        self.refused: list[Refusal] = []                    # load_all's refusals
        self._lock = threading.Lock()        # the journal: write() may also be called off the writer thread

    def path(self, stream: str) -> Path:
        return self.directory / f"{stream}{SUFFIX}"

    def _remove_temp_files(self) -> int:
        n = 0
        for tmp in self.directory.glob(".*.tmp"):
            try:
                tmp.unlink()
                n += 1
            except OSError as exc:
                log.error("could not remove a temporary file", extra={"path": str(tmp), "error": str(exc)})
        if n:
            log.warning("removed temporary files an interrupted write left", extra={"files": n,
                                                                                     "state_dir": str(self.directory)})
        return n

    def _read_journal(self) -> dict:
        path = self.directory / JOURNAL_NAME
        try:
            data = json.loads(path.read_text())
            return {str(k): {"generation": int(v["generation"]), "next_counter": int(v["next_counter"]),
                             "closed": bool(v["closed"])} for k, v in data["streams"].items()}
        except FileNotFoundError:
            return {}
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            aside = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
            try:
                os.replace(path, aside)
            except OSError:
                pass
            log.error("unreadable checkpoint journal moved aside (checkpoints are checked by their stream id only)",
                      extra={"path": str(aside), "error": f"{type(exc).__name__}: {exc}"})
            return {}

    def _write_file(self, target: Path, write) -> None:
        """Atomically replace `target` with what write(f) writes (temp file, fsync, rename); on failure the temp
        file is removed and the error raised."""
        tmp = self.directory / f".{target.name}.tmp"
        try:
            with open(tmp, "wb") as f:
                write(f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except BaseException:
            try:
                tmp.unlink()
            except OSError:
                pass
            raise

    def _write_journal(self) -> None:
        closed = [k for k, v in self.journal.items() if v["closed"]]
        for stream in closed[:max(0, len(closed) - MAX_CLOSED_IN_JOURNAL)]:   # the oldest closes (dict order)
            del self.journal[stream]
        data = json.dumps({"version": 1, "streams": self.journal}, separators=(",", ":")).encode()
        self._write_file(self.directory / JOURNAL_NAME, lambda f: f.write(data))

    def write(self, stream: str, state: dict) -> int:
        """Synchronously and atomically replace the stream's checkpoint; returns its generation."""
        with self._lock:
            return self._write(stream, state)

    def _write(self, stream: str, state: dict) -> int:
        entry = self.journal.get(stream)
        generation = (entry["generation"] if entry else 0) + 1
        state = {**state, "checkpoint.stream": stream, "checkpoint.generation": np.int64(generation)}
        self._write_file(self.path(stream), lambda f: np.savez(f, **state))
        self.journal[stream] = {"generation": generation, "next_counter": int(state["next_counter"]),
                                "closed": False}
        self._write_journal()     # after the checkpoint: a crash between the two leaves a newer checkpoint
        self._fsync_dir()
        return generation

    def write_async(self, stream: str, state: dict) -> Future:
        return self._writer.submit(self.write, stream, state)

    def remove(self, stream: str) -> Future:
        """The stream closed: its checkpoint must not resurrect it (queued behind pending writes). The journal
        marks it closed first, so a copy of the file put back later is refused too."""
        def _remove():
            with self._lock:
                _remove_locked()

        def _remove_locked():
            entry = self.journal.pop(stream, None)
            if entry is not None:
                self.journal[stream] = {**entry, "closed": True}     # (at the end: the journal's order of closes)
            if entry is not None and not entry["closed"]:
                try:
                    self._write_journal()
                except OSError as exc:   # the file goes regardless; the next journal write records the close
                    log.error("checkpoint journal not written", extra={"stream": stream, "error": str(exc)})
            try:
                self.path(stream).unlink()
            except FileNotFoundError:
                pass
            self._fsync_dir()
        return self._writer.submit(_remove)

    def _refuse(self, path: Path | None, stream: str, reason: str) -> Refusal:
        entry = self.journal.get(stream)
        aside = None
        if path is not None:
            aside = path.with_name(f"{path.name}.refused-{int(time.time())}")
            try:
                os.replace(path, aside)
            except OSError as exc:
                log.error("could not move a refused checkpoint aside", extra={"path": str(path), "error": str(exc)})
                aside = path
        refusal = Refusal(stream, reason, None if entry is None else entry["next_counter"],
                          None if aside is None else str(aside))
        log.error("checkpoint refused: the stream is not restored and cannot be resumed",
                  extra={"stream": stream, "reason": reason, "path": refusal.path,
                         "acknowledged_next_counter": refusal.next_counter})
        return refusal

    def load_all(self, admit=None):
        """The checkpoints to restore as (stream, state), the most recently written first; those refused (see
        the class) are in ``self.refused`` once the iteration is done. `admit(stream, z)`, given the still unread
        file (np.load's lazy NpzFile), decides before its arrays are read: a checkpoint it refuses stays on disk,
        unread (admission.py)."""
        refused, seen = [], set()
        self.refused = refused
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
            seen.add(stream)
            try:
                state = self._load(stream, path, refused, admit)
            except OSError as exc:        # out of descriptors or memory: the file is fine, leave it
                log.error("checkpoint not read", extra={"stream": stream, "error": f"{type(exc).__name__}: {exc}"})
                continue
            if state is not None:
                yield stream, state
        for stream, entry in sorted(self.journal.items()):
            if not entry["closed"] and stream not in seen:
                refused.append(self._refuse(None, stream, f"its checkpoint (generation {entry['generation']}) is "
                                                          f"missing"))

    def load(self, stream: str) -> dict | None:
        """One stream's checkpoint (a stream left on disk at start-up, opened again); None if there is none or
        it was refused (then in ``self.refused``). OSError if the daemon cannot read it now (EMFILE)."""
        path = self.path(stream)
        if not path.exists():
            return None
        return self._load(stream, path, self.refused)

    def _load(self, stream: str, path: Path, refused: list, admit=None) -> dict | None:
        try:
            with np.load(path, allow_pickle=False) as z:
                if admit is not None and not admit(stream, z):
                    return None
                state = {k: z[k] for k in z.files}
        except OSError as exc:
            if exc.errno in (errno.EMFILE, errno.ENFILE, errno.ENOMEM):
                raise
            self._unreadable(stream, path, exc, refused)
            return None
        except Exception as exc:   # torn by a disk error, or not ours: keep it for inspection, start without
            self._unreadable(stream, path, exc, refused)
            return None
        reason = self._identity_problem(stream, state)
        if reason is not None:
            refused.append(self._refuse(path, stream, reason))
            return None
        state.pop("checkpoint.stream", None)
        state.pop("checkpoint.generation", None)
        return state

    def _unreadable(self, stream: str, path: Path, exc: Exception, refused: list) -> None:
        aside = path.with_name(f"{path.name}.corrupt-{int(time.time())}")
        os.replace(path, aside)
        log.error("unreadable checkpoint moved aside", extra={"stream": stream, "path": str(aside),
                                                              "error": f"{type(exc).__name__}: {exc}"})
        if stream in self.journal and not self.journal[stream]["closed"]:
            refused.append(self._refuse(None, stream, "its checkpoint is unreadable"))

    def _identity_problem(self, stream: str, state: dict) -> str | None:
        named = str(state.get("checkpoint.stream", state.get("stream", "")))
        inner = str(state.get("stream", ""))
        if named != stream or inner != stream:
            return f"the file holds stream {inner or named!r}, not {stream!r} (a checkpoint of another stream)"
        generation = int(state.get("checkpoint.generation", 0))
        entry = self.journal.get(stream)
        if entry is None:
            return None
        if generation < entry["generation"]:
            return (f"generation {generation} is older than the last one written here ({entry['generation']}, "
                    f"acknowledged up to counter {entry['next_counter'] - 1}): a rolled-back file")
        if entry["closed"] and generation == entry["generation"]:
            return "the stream was closed (its checkpoint was deleted); this is a copy put back"
        return None

    def forget(self, stream: str) -> Future:
        """A stream that could not be resumed starts afresh: the journal closes its old entry."""
        def _forget():
            with self._lock:
                _forget_locked()

        def _forget_locked():
            entry = self.journal.get(stream)
            if entry is not None and not entry["closed"]:
                self.journal[stream] = {**entry, "closed": True}
                self._write_journal()
                self._fsync_dir()
        return self._writer.submit(_forget)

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
