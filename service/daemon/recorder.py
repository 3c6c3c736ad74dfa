"""`--record-dir`: archive each stream's accepted incoming frames as a session file `actseg replay` plays back.

While a stream is open its frames are appended to raw files in DIR/<stream>-<UTC start>.part/ (so a crash loses
at most what the OS had not written); when the stream closes they become DIR/<stream>-<UTC start>.npz with
    X           (T, L) float64   the frames as received (NaN where the rig sent NaN)
    counters    (T,)   int64     the source's frame counters (gaps are frames the rig never sent)
    timestamps  (T,)   float64   the source's timestamps, seconds
    dt, channels, stream, settings (JSON of the stream's resolved settings)
Replaying the file re-sends the same counters, so the daemon fills the same gaps and computes the same numbers.
Leftover .part directories (a crash) are finished at the next start, and leftover temporary files removed.

Quota and rotation ([recording], RecordDir): a recording that reaches `max_file_bytes` is finished and continues
in a new file (<stream>-<UTC time>.npz, its counters continue); when the directory's recordings would exceed
`max_total_bytes` or `max_files`, the oldest finished recordings are deleted (logged); a stream whose frames
would still not fit stops recording (its analysis goes on).

Disk faults are a recording's own: a write that fails (ENOSPC, EFBIG, EMFILE, EROFS, EIO, ...) stops that
stream's recording (what it has is finished into its .npz if the disk allows, else at the next start), is
reported once through `on_error` (the daemon counts and logs it), and never reaches the stream's analysis or
any other stream.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("actseg.daemon.recorder")


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


class RecordDir:
    """The record directory of one daemon: its quota and rotation, and how recordings report disk faults.

    `on_error(what, exc, stream)` is called for every failure (the daemon counts it and logs it rate-limited);
    `on_delete(path)` for each recording removed by the quota."""

    def __init__(self, directory: str | Path, max_total_bytes: int = 0, max_files: int = 0,
                 max_file_bytes: int = 0, on_error=None, on_delete=None):
        self.directory = Path(directory)
        self.max_total_bytes, self.max_files, self.max_file_bytes = max_total_bytes, max_files, max_file_bytes
        self.on_error = on_error or (lambda what, exc, stream=None: log.error(
            "recording failed", extra={"what": what, "stream": stream, "error": f"{type(exc).__name__}: {exc}"}))
        self.on_delete = on_delete or (lambda path: log.info("recording deleted by the quota",
                                                             extra={"path": str(path)}))
        self.finished: list[tuple[Path, int]] = []    # finished recordings, oldest first, with their sizes
        self.used = 0                                  # bytes of finished recordings and open parts

    def start(self) -> list[Path]:
        """At start-up: remove temporary files, finish leftover parts, take stock, apply the quota."""
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            self.on_error("start", exc)
            return []
        for tmp in self.directory.glob("*.tmp"):
            try:
                tmp.unlink()
            except OSError as exc:
                self.on_error("start", exc)
        done = finish_leftovers(self.directory, self)
        found = []
        for path in self.directory.glob("*.npz"):
            try:
                st = path.stat()
            except OSError:
                continue
            found.append((st.st_mtime, path.name, path, st.st_size))
        self.finished = [(path, size) for _mtime, _name, path, size in sorted(found)]
        self.used = sum(size for _path, size in self.finished)
        self.enforce()
        return done

    def recorder(self, stream: str, settings: dict) -> "SessionRecorder | None":
        """A stream's recorder, or None if the directory takes no new file (the error is reported)."""
        try:
            return SessionRecorder(self.directory, stream, settings, record_dir=self)
        except OSError as exc:
            self.on_error("open", exc, stream)
            return None

    def enforce(self, need: int = 0) -> bool:
        """Delete the oldest finished recordings until `need` more bytes and one more file fit; False if they
        do not fit even then."""
        while self.finished and ((self.max_total_bytes and self.used + need > self.max_total_bytes)
                                 or (self.max_files and len(self.finished) > self.max_files)):
            path, size = self.finished.pop(0)
            try:
                path.unlink()
            except FileNotFoundError:
                pass
            except OSError as exc:
                self.on_error("quota", exc)
                continue
            self.used -= size
            self.on_delete(path)
        return not self.max_total_bytes or self.used + need <= self.max_total_bytes

    def charge(self, nbytes: int) -> bool:
        """Room for `nbytes` more of an open recording (deleting old recordings if need be)?"""
        if self.max_total_bytes and self.used + nbytes > self.max_total_bytes and not self.enforce(nbytes):
            return False
        self.used += nbytes
        return True

    def add_finished(self, path: Path, part_bytes: int) -> None:
        try:
            size = path.stat().st_size
        except OSError:
            size = part_bytes
        self.used += size - part_bytes
        self.finished.append((path, size))
        self.enforce()


class RecordingStopped(Exception):
    """Why a stream's recording stopped (its analysis goes on)."""


class SessionRecorder:
    def __init__(self, directory: str | Path, stream: str, settings: dict, record_dir: RecordDir | None = None):
        self.directory = Path(directory)
        self.stream, self.settings = stream, settings
        self.record_dir = record_dir
        self.frames = 0
        self.failed: str | None = None         # why the recording stopped (None: it records)
        self._files: dict = {}
        self.part: Path | None = None
        self.part_bytes = 0
        self.directory.mkdir(parents=True, exist_ok=True)
        self._start_part()

    def _start_part(self) -> None:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        base, k = f"{self.stream}-{stamp}", 1
        while (self.directory / f"{base}.npz").exists() or (self.directory / f"{base}.part").exists():
            k += 1
            base = f"{self.stream}-{stamp}-{k}"
        part = self.directory / f"{base}.part"
        part.mkdir()
        try:
            meta = {"stream": self.stream, "settings": {k: _jsonable(v) for k, v in self.settings.items()}}
            (part / "meta.json").write_text(json.dumps(meta))
            for name in ("counters.i8", "timestamps.f8", "X.f8"):
                self._files[name] = open(part / name, "ab")
        except OSError:
            self._close_files()
            shutil.rmtree(part, ignore_errors=True)
            raise
        self.base, self.part = base, part
        self.part_bytes = 0

    def _close_files(self) -> None:
        files, self._files = self._files, {}
        for f in files.values():
            try:
                f.close()
            except OSError:
                pass

    def append(self, first_counter: int, ts: np.ndarray, x: np.ndarray) -> None:
        """Append frames; a disk fault or the quota stops the recording (reported), never raises."""
        if self.failed is not None:
            return
        n = x.shape[0]
        nbytes = n * (16 + 8 * x.shape[1])
        rd = self.record_dir
        try:
            if rd is not None and rd.max_file_bytes and self.part_bytes and \
                    self.part_bytes + nbytes > rd.max_file_bytes:
                self._rotate()
            if rd is not None and not rd.charge(nbytes):
                raise RecordingStopped(f"the record directory's quota ([recording] max_total_bytes = "
                                       f"{rd.max_total_bytes}) is full with this stream's own recording")
            self.part_bytes += nbytes
            self._files["counters.i8"].write(np.arange(first_counter, first_counter + n, dtype="<i8").tobytes())
            self._files["timestamps.f8"].write(np.asarray(ts, dtype="<f8").tobytes())
            self._files["X.f8"].write(np.ascontiguousarray(x, dtype="<f8").tobytes())
            self.frames += n
        except (OSError, RecordingStopped) as exc:
            self._stop("quota" if isinstance(exc, RecordingStopped) else "write", exc)

    def _rotate(self) -> None:
        """The part reached max_file_bytes: finish it, continue in a new one."""
        self._close_files()
        self._finish_current()
        self.part = None
        self._start_part()

    def _finish_current(self) -> Path | None:
        if self.part is None:
            return None
        path = finish_part(self.part, self.record_dir)
        if path is not None and self.record_dir is not None:
            self.record_dir.add_finished(path, self.part_bytes)
        return path

    def _stop(self, what: str, exc: Exception) -> None:
        self.failed = f"{type(exc).__name__}: {exc}"
        self._close_files()
        if self.record_dir is not None:
            self.record_dir.on_error(what, exc, self.stream)
        else:
            log.error("recording stopped", extra={"stream": self.stream, "error": self.failed})
        self._finish_current()       # what it has, if the disk takes it (else the next start finishes it)

    def flush(self) -> None:
        if self.failed is not None:
            return
        try:
            for f in self._files.values():
                f.flush()
        except OSError as exc:
            self._stop("write", exc)

    def finish(self) -> Path | None:
        if self.failed is not None:
            return None
        try:
            for f in self._files.values():
                f.close()
        except OSError as exc:
            self._stop("write", exc)
            return None
        self._files = {}
        return self._finish_current()


def finish_part(part: Path, record_dir: RecordDir | None = None) -> Path | None:
    """Turn a .part directory into its .npz (atomically: temp file, fsync, rename) and remove it. On failure the
    temporary file is removed (a full disk is not filled further) and the part kept for the next start."""
    tmp = part.with_suffix(".npz.tmp")
    try:
        meta = json.loads((part / "meta.json").read_text())
        settings = meta["settings"]
        dims = int(settings["dims"])
        counters = np.fromfile(part / "counters.i8", dtype="<i8")
        ts = np.fromfile(part / "timestamps.f8", dtype="<f8")
        X = np.fromfile(part / "X.f8", dtype="<f8")
        T = min(counters.size, ts.size, X.size // dims)      # a crash may have cut the last frame short
        if T == 0:                                           # nothing recorded: no file
            shutil.rmtree(part, ignore_errors=True)
            return None
        arrays = {"X": X[:T * dims].reshape(T, dims), "counters": counters[:T], "timestamps": ts[:T],
                  "dt": np.float64(settings["dt"]), "stream": np.str_(meta["stream"]),
                  "settings": np.str_(json.dumps(settings))}
        channels = settings.get("channels") or []
        if channels:
            arrays["channels"] = np.array(channels, dtype=str)
        target = part.with_suffix(".npz")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
        shutil.rmtree(part)
        return target
    except (OSError, ValueError, KeyError) as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        if record_dir is not None:
            record_dir.on_error("finish", exc, part.name)
        else:
            log.error("could not finish recording", extra={"part": str(part), "error": str(exc)})
        return None


def finish_leftovers(directory: str | Path, record_dir: RecordDir | None = None) -> list[Path]:
    directory = Path(directory)
    if not directory.is_dir():
        return []
    done = []
    for part in sorted(directory.glob("*.part")):
        path = finish_part(part, record_dir)
        if path is not None:
            log.info("finished a recording left by an earlier run", extra={"path": str(path)})
            done.append(path)
    return done
