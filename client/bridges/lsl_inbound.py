"""LSL -> actseg: resolve an outlet, pull its samples in chunks, map them, stamp them on this machine's clock.

Timestamps. LSL stamps samples with the sending machine's local_clock(); `inlet.time_correction()` estimates
the offset to ours (liblsl refreshes it in the background), so a sample's time here is ts + correction. That
is what the daemon receives, hence what its updates echo and what `--publish-lsl` stamps results with. The
correction moves by microseconds between estimates; the daemon refuses decreasing timestamps, so corrected
times are kept non-decreasing (a sample is never stamped earlier than the one before it).

Counters. Frames are numbered by a running count of the samples received (0, 1, 2, ...; continuing from the
daemon's next_counter when the stream is resumed). LSL delivers every sample over TCP, so the count only
skips if the inlet's buffer (max_buflen seconds) overflowed, which liblsl does not report.
"""
from __future__ import annotations

import sys
import time

import numpy as np

from actseg.client.bridges.lsl_channels import RunningUnwrap, StreamMapping, map_stream
from actseg.protocol.limits import MAX_BATCH_FRAMES, MAX_BATCH_VALUES


class SourceNotFound(LookupError):
    pass


class SourceLost(ConnectionError):
    pass


def resolve_source(pylsl, name: str, *, stream_type: str | None = None, source_id: str | None = None,
                   timeout: float = 30.0):
    """The StreamInfo of the LSL outlet called `name` (optionally also of this type / source id)."""
    deadline = time.monotonic() + timeout
    while True:
        left = max(0.1, deadline - time.monotonic())
        found = pylsl.resolve_byprop("name", name, minimum=1, timeout=min(left, 1.0))
        found = [i for i in found if (stream_type is None or i.type() == stream_type)
                 and (source_id is None or i.source_id() == source_id)]
        if found:
            if len(found) > 1:
                ids = ", ".join(f"{i.source_id() or '?'}@{i.hostname()}" for i in found)
                print(f"actseg bridge: {len(found)} LSL streams named {name!r} ({ids}); using the first "
                      "(narrow with --source-id or --type)", file=sys.stderr, flush=True)
            return found[0]
        if time.monotonic() >= deadline:
            what = f"name {name!r}" + (f", type {stream_type!r}" if stream_type else "") + \
                (f", source_id {source_id!r}" if source_id else "")
            raise SourceNotFound(f"no LSL stream with {what} found within {timeout:g} s")


class LslSource:
    """An open inlet and the mapping of its samples to the actseg stream."""

    def __init__(self, pylsl, info, *, channels=None, fps=None, unwrap: bool = False, recover: bool = False,
                 max_buflen: int = 360, batch: int = 256, open_timeout: float = 10.0):
        self.pylsl = pylsl
        self.inlet = pylsl.StreamInlet(info, max_buflen=max_buflen, recover=recover)
        full = self.inlet.info(open_timeout)         # the description (channel labels) comes with the full info
        self.mapping: StreamMapping = map_stream(full, channels=channels, fps=fps)
        self.n_lsl = int(full.channel_count())
        self.batch = max(1, min(int(batch), MAX_BATCH_FRAMES, MAX_BATCH_VALUES // max(1, self.n_lsl)))
        self.unwrap = RunningUnwrap(self.mapping.dims) if unwrap else None
        self.correction = 0.0
        self.correction_ok = False
        self._next_correction = 0.0
        self.last_ts = -np.inf
        self.samples = 0
        self.open_timeout = open_timeout

    def open(self) -> None:
        """Connect now (samples pushed from here on are received) and take the first time-correction estimate."""
        self.inlet.open_stream(self.open_timeout)
        self._refresh_correction(self.open_timeout)

    def _refresh_correction(self, timeout: float) -> None:
        try:
            self.correction = float(self.inlet.time_correction(timeout))
            self.correction_ok = True
        except self.pylsl.util.TimeoutError:
            pass   # keep the last estimate (0 until the first one arrives)
        self._next_correction = time.monotonic() + 1.0

    def pull(self, timeout: float):
        """(X (n, dims) float64, ts (n,) seconds on our clock), n >= 0; raises SourceLost when the outlet is gone
        (never with recover=True: the inlet then waits for the outlet to come back)."""
        try:
            samples, ts = self.inlet.pull_chunk(timeout=timeout, max_samples=self.batch, min_samples=1,
                                                as_numpy=True)
        except self.pylsl.util.LostError:
            raise SourceLost(f"LSL stream {self.mapping.lsl_name!r} was lost") from None
        n = len(ts)
        if n == 0:
            return None, None
        if time.monotonic() >= self._next_correction:
            self._refresh_correction(0.0 if self.correction_ok else 0.5)
        X = self.mapping.apply(np.asarray(samples).reshape(n, self.n_lsl))
        if self.unwrap is not None:
            X = self.unwrap(X)
        t = np.asarray(ts, dtype=np.float64) + self.correction
        t = np.maximum.accumulate(np.maximum(t, self.last_ts))
        self.last_ts = float(t[-1])
        self.samples += n
        return X, t

    def close(self) -> None:
        try:
            self.inlet.close_stream()
        except Exception:   # closing a lost inlet may raise; nothing is left to release but the handle
            pass
        del self.inlet
