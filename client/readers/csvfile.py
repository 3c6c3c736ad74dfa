"""CSV: a header row of channel names, one row per frame, comma-separated (tab or semicolon also accepted).

An optional time column, named 'time', 't' or 'timestamp' (any case), in seconds, gives the timestamps and dt
(median difference, robust to jitter); without it the caller's fps applies. Empty cells and 'nan' are missing
values. Values are taken as the project's units (angles in radians) unless load_recording(degrees=True) is asked.
"""
from __future__ import annotations

import numpy as np

from actseg.client.readers.recording import RawMotion, Recording, RecordingError, angle_mask_from_names, where

TIME_COLUMNS = ("time", "t", "timestamp")


def _delimiter(header: str) -> str:
    for d in (",", "\t", ";"):
        if d in header:
            return d
    return ","


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def read_csv(path) -> RawMotion:
    try:
        with open(path, "r", encoding="utf-8-sig", newline=None) as f:
            lines = f.read().split("\n")
    except OSError as e:
        raise RecordingError(f"{path}: cannot read ({e.strerror or e})") from e
    numbered = [(i + 1, s) for i, s in enumerate(lines) if s.strip()]
    if not numbered:
        raise RecordingError(f"{path}: empty file, expected a header row of channel names")
    header_line, header = numbered[0]
    delim = _delimiter(header)
    names = [h.strip().strip('"') for h in header.split(delim)]
    if any(not h for h in names):
        raise RecordingError(f"{where(path, header_line)}: empty column name in the header "
                             f"(column {names.index('') + 1})")
    if all(_is_number(h) for h in names):
        raise RecordingError(f"{where(path, header_line)}: expected a header row of channel names, "
                             f"found numbers ('{names[0]}', ...)")
    width = len(names)
    cells = []
    for ln, s in numbered[1:]:
        row = [c.strip() for c in s.split(delim)]
        if len(row) != width:
            raise RecordingError(f"{where(path, ln)}: {len(row)} values, the header has {width} columns")
        cells.append([c if c else "nan" for c in row])
    try:
        table = np.array(cells, dtype=np.float64).reshape(len(cells), width)
    except ValueError:
        for (ln, _), row in zip(numbered[1:], cells):
            for name, c in zip(names, row):
                try:
                    float(c)
                except ValueError:
                    raise RecordingError(f"{where(path, ln)}: column '{name}' is '{c}', expected a number") from None
        raise
    time_cols = [i for i, h in enumerate(names) if h.lower() in TIME_COLUMNS]
    timestamps, dt = None, None
    if time_cols:
        tc = time_cols[0]
        timestamps = table[:, tc].copy()
        if np.isnan(timestamps).any():
            bad = numbered[1 + int(np.flatnonzero(np.isnan(timestamps))[0])][0]
            raise RecordingError(f"{where(path, bad)}: time column '{names[tc]}' is empty, expected seconds")
        steps = np.diff(timestamps)
        if steps.size and np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0])
            raise RecordingError(f"{where(path, numbered[2 + k][0])}: time {timestamps[k + 1]} does not increase "
                                 f"(previous {timestamps[k]}), expected increasing seconds")
        if steps.size:
            dt = float(np.median(steps))
        table = np.delete(table, tc, axis=1)
        names = names[:tc] + names[tc + 1:]
    return RawMotion(X=table, channels=names, angle_mask=angle_mask_from_names(names), degrees=False,
                     dt=dt, timestamps=timestamps)


def write_csv(path, recording: Recording, *, time_column: bool = True) -> None:
    """Write a Recording as CSV (header row; a leading 'time' column of seconds unless time_column=False).

    The time column is the Recording's timestamps if it has them, else i * dt. Values use full precision
    (repr) so a round trip is exact; NaN is written as an empty cell.
    """
    X = np.asarray(recording.X, dtype=np.float64)
    header = list(recording.channels)
    if time_column:
        times = recording.timestamps if recording.timestamps is not None else np.arange(X.shape[0]) * recording.dt
        header = ["time"] + header
        X = np.column_stack([np.asarray(times, dtype=np.float64), X])
    bad = [h for h in header if "," in h]
    if bad:
        raise ValueError(f"write_csv: channel name '{bad[0]}' contains a comma")
    with open(path, "w", encoding="utf-8", newline="\n") as f:
        f.write(",".join(header) + "\n")
        for row in X:
            f.write(",".join("" if np.isnan(v) else repr(float(v)) for v in row) + "\n")
