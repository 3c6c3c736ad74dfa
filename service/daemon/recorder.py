"""`--record-dir`: archive each stream's accepted incoming frames as a session file `actseg replay` plays back.

While a stream is open its frames are appended to raw files in DIR/<stream>-<UTC start>.part/ (so a crash loses
at most what the OS had not written); when the stream closes they become DIR/<stream>-<UTC start>.npz with
    X           (T, L) float64   the frames as received (NaN where the rig sent NaN)
    counters    (T,)   int64     the source's frame counters (gaps are frames the rig never sent)
    timestamps  (T,)   float64   the source's timestamps, seconds
    dt, channels, stream, settings (JSON of the stream's resolved settings)
Replaying the file re-sends the same counters, so the daemon fills the same gaps and computes the same numbers.
Leftover .part directories (a crash) are finished at the next start by `finish_leftovers`.
"""
from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("actseg.daemon.recorder")


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


class SessionRecorder:
    def __init__(self, directory: str | Path, stream: str, settings: dict):
        """`settings`: the stream's resolved settings as JSON (StreamSettings.to_json, a checkpoint's)."""
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        base, k = f"{stream}-{stamp}", 1
        while (self.directory / f"{base}.npz").exists() or (self.directory / f"{base}.part").exists():
            k += 1
            base = f"{stream}-{stamp}-{k}"
        self.base = base
        self.part = self.directory / f"{base}.part"
        self.part.mkdir()
        meta = {"stream": stream, "settings": {k: _jsonable(v) for k, v in settings.items()}}
        (self.part / "meta.json").write_text(json.dumps(meta))
        self._files = {name: open(self.part / name, "ab") for name in ("counters.i8", "timestamps.f8", "X.f8")}
        self.frames = 0

    def append(self, first_counter: int, ts: np.ndarray, x: np.ndarray) -> None:
        n = x.shape[0]
        self._files["counters.i8"].write(np.arange(first_counter, first_counter + n, dtype="<i8").tobytes())
        self._files["timestamps.f8"].write(np.asarray(ts, dtype="<f8").tobytes())
        self._files["X.f8"].write(np.ascontiguousarray(x, dtype="<f8").tobytes())
        self.frames += n

    def flush(self) -> None:
        for f in self._files.values():
            f.flush()

    def finish(self) -> Path | None:
        for f in self._files.values():
            f.close()
        return finish_part(self.part)


def finish_part(part: Path) -> Path | None:
    """Turn a .part directory into its .npz (atomically: temp file, fsync, rename) and remove it."""
    try:
        meta = json.loads((part / "meta.json").read_text())
        settings = meta["settings"]
        dims = int(settings["dims"])
        counters = np.fromfile(part / "counters.i8", dtype="<i8")
        ts = np.fromfile(part / "timestamps.f8", dtype="<f8")
        X = np.fromfile(part / "X.f8", dtype="<f8")
        T = min(counters.size, ts.size, X.size // dims)      # a crash may have cut the last frame short
        arrays = {"X": X[:T * dims].reshape(T, dims), "counters": counters[:T], "timestamps": ts[:T],
                  "dt": np.float64(settings["dt"]), "stream": np.str_(meta["stream"]),
                  "settings": np.str_(json.dumps(settings))}
        channels = settings.get("channels") or []
        if channels:
            arrays["channels"] = np.array(channels, dtype=str)
        target = part.with_suffix(".npz")
        tmp = part.with_suffix(".npz.tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
        for child in part.iterdir():
            child.unlink()
        part.rmdir()
        return target
    except (OSError, ValueError, KeyError) as exc:
        log.error("could not finish recording", extra={"part": str(part), "error": str(exc)})
        return None


def finish_leftovers(directory: str | Path) -> list[Path]:
    directory = Path(directory)
    if not directory.is_dir():
        return []
    done = []
    for part in sorted(directory.glob("*.part")):
        path = finish_part(part)
        if path is not None:
            log.info("finished a recording left by an earlier run", extra={"path": str(path)})
            done.append(path)
    return done
