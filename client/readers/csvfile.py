"""CSV: a header row of column names, one row per frame, comma-separated (tab or semicolon also accepted).

Columns that are not channels (taken out of the data, and said so in the notes):
  time   'time', 't', 'timestamp(s)', 'seconds', with an optional unit in brackets or after '_' / ' ':
         'Time (ms)', 'time [s]', 't_us', 'timestamp (µs)'; units s, ms, us (µs), ns; no unit: seconds.
         It gives the timestamps and dt. When the times lie on a uniform grid to the precision they are printed
         with (e.g. 5 decimals at 120 Hz: 0.00833, 0.01667, ...), dt is that grid's, with the rate rounded to
         the fewest digits the printed times allow (exactly 120 Hz); otherwise (a jittered clock) dt is the
         median step.
  index  'frame', 'frames', 'frame number', 'frame_no', 'index', 'idx', 'sample' (any case): increasing
         whole numbers; a gap in them is frames missing from the file (NaN rows, as in AMC).
Without a time column the caller's fps applies. Empty cells and 'nan' are missing values.

Which columns are angles: those named as rotations (recording.is_rotation_name: 'rhumerus.rx',
'Hips.Zrotation', 'LKneeAngles.x', 'elbow_angle', 'elbow (deg)'); lengths by name ('root.tx') never are; other
columns are 'undetermined' (load_recording leaves them as they are unless told they are angles). A unit in
an angle column's name ('(deg)', '(rad)', '°') declares the unit of all angle columns (names that mix the two
are refused); otherwise the file does not say (load_recording takes radians after checking that they look
like radians).
"""
from __future__ import annotations

import re

import numpy as np

from actseg.client.readers.recording import (RawMotion, Recording, RecordingError, is_length_channel,
                                             is_rotation_name, where)

TIME_COLUMNS = ("time", "t", "timestamp", "timestamps", "seconds", "time stamp")
INDEX_COLUMNS = ("frame", "frames", "framenumber", "frameno", "framenr", "frameindex", "framenum", "index",
                 "idx", "sample", "samplenumber", "sampleindex")
TIME_UNITS = {"s": 1.0, "sec": 1.0, "secs": 1.0, "second": 1.0, "seconds": 1.0,
              "ms": 1e-3, "msec": 1e-3, "millisecond": 1e-3, "milliseconds": 1e-3,
              "us": 1e-6, "µs": 1e-6, "μs": 1e-6, "usec": 1e-6, "microsecond": 1e-6, "microseconds": 1e-6,
              "ns": 1e-9, "nsec": 1e-9, "nanosecond": 1e-9, "nanoseconds": 1e-9}
UNIT_WORDS = {1.0: "seconds", 1e-3: "milliseconds", 1e-6: "microseconds", 1e-9: "nanoseconds"}
_BRACKET_UNIT = re.compile(r"^(?P<base>.*?)\s*[(\[]\s*(?P<unit>[^)\]]*?)\s*[)\]]\s*$")
_SUFFIX_UNIT = re.compile(r"^(?P<base>.*?)[_ ](?P<unit>[A-Za-zµμ]+)$")
_DEGREE_UNIT = re.compile(r"[(\[]\s*(deg|degs|degree|degrees|°)\s*[)\]]|°|[_ ]deg(rees?)?$", re.I)
_RADIAN_UNIT = re.compile(r"[(\[]\s*(rad|rads|radian|radians)\s*[)\]]|[_ ]rad(ians?)?$", re.I)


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


def time_column_unit(name: str) -> float | None:
    """Seconds per unit if the column name is a time column ('Time (ms)' -> 0.001), else None.

    Raises ValueError for a time column with a unit that is not one of s, ms, us, ns."""
    text = name.strip()
    if text.lower() in TIME_COLUMNS:
        return 1.0
    for pattern in (_BRACKET_UNIT, _SUFFIX_UNIT):
        m = pattern.match(text)
        if m and m.group("base").strip().lower() in TIME_COLUMNS:
            unit = m.group("unit").strip()
            scale = TIME_UNITS.get(unit) or TIME_UNITS.get(unit.lower())
            if scale is None:
                if pattern is _SUFFIX_UNIT:
                    return None           # 'time_foo' is some other column
                raise ValueError(f"time column '{name}': unit '{unit}' is not one of s, ms, us, ns")
            return scale
    return None


def is_index_column(name: str) -> bool:
    """'Frame', 'frame number', 'Frame#', 'index', 'sample': a frame-number column, not a channel."""
    key = re.sub(r"[\s_#.\-]", "", name.strip().lower())
    return key in INDEX_COLUMNS


def _decimals(cells: list[str]) -> int | None:
    """Most digits after the decimal point in the printed values; None when some use exponent notation."""
    most = 0
    for c in cells:
        if "e" in c.lower():
            return None
        if "." in c:
            most = max(most, len(c.split(".", 1)[1]))
    return most


def grid_dt(t: np.ndarray, index: np.ndarray, quantum: float) -> float | None:
    """The step of a uniform grid the times lie on to within their print precision `quantum` (seconds), or None.

    t[i] was printed from t0 + index[i] * dt (t0 free), each rounded by at most quantum/2, so the values
    t[i] - index[i] * dt span at most one quantum. Candidates are tried simplest first: the rate rounded to
    0..6 decimals, then the step rounded to 1..12 decimals; the first that fits wins (1/120 for times printed
    to 5 decimals at 120 Hz, where the median step would give 120.048 Hz).
    """
    n = t.size
    if n < 3 or index[-1] == index[0]:
        return None
    i = index.astype(np.float64)
    ic = i - i.mean()
    slope = float(np.dot(ic, t - t.mean()) / np.dot(ic, ic))
    if not slope > 0:
        return None
    tol = quantum * (1 + 1e-9) + 16 * np.finfo(float).eps * float(np.abs(t).max())

    def fits(dt: float) -> bool:
        r = t - i * dt
        return dt > 0 and float(r.max() - r.min()) <= tol

    for k in range(7):
        rate = round(1.0 / slope, k)
        if rate > 0 and fits(1.0 / rate):
            return 1.0 / rate
    for k in range(1, 13):
        step = round(slope, k)
        if fits(step):
            return step
    return None


def _rate_text(dt: float) -> str:
    return f"{1.0 / dt:.10g} Hz"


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
    notes = []

    def line_of(row: int) -> int:
        return numbered[1 + row][0]

    time_cols = []
    for i, h in enumerate(names):
        try:
            scale = time_column_unit(h)
        except ValueError as e:
            raise RecordingError(f"{where(path, header_line)}: {e}") from None
        if scale is not None:
            time_cols.append((i, scale))
    index_cols = [i for i, h in enumerate(names) if is_index_column(h)]

    index = None
    if index_cols:
        ic = index_cols[0]
        values = table[:, ic]
        bad = np.flatnonzero(~np.isfinite(values) | (values != np.round(values)))
        if bad.size:
            raise RecordingError(f"{where(path, line_of(int(bad[0])))}: frame column '{names[ic]}' is "
                                 f"'{cells[int(bad[0])][ic]}', expected a whole frame number")
        index = values.astype(np.int64)
        steps = np.diff(index)
        if steps.size and np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0])
            raise RecordingError(f"{where(path, line_of(k + 1))}: frame number {index[k + 1]} does not increase "
                                 f"(previous {index[k]})")
        index = index - index[0]
        missing = int(index[-1] + 1 - index.size) if index.size else 0
        notes.append(("note", f"{path}: column '{names[ic]}' taken as the frame number, not a channel"
                      + (f" ({missing} frames missing from the file: NaN)" if missing else "")))

    timestamps, dt = None, None
    if time_cols:
        tc, scale = time_cols[0]
        seconds = table[:, tc] * scale
        if np.isnan(seconds).any():
            bad = line_of(int(np.flatnonzero(np.isnan(seconds))[0]))
            raise RecordingError(f"{where(path, bad)}: time column '{names[tc]}' is empty, expected "
                                 f"{UNIT_WORDS[scale]}")
        steps = np.diff(seconds)
        if steps.size and np.any(steps <= 0):
            k = int(np.flatnonzero(steps <= 0)[0])
            raise RecordingError(f"{where(path, line_of(k + 1))}: time {table[k + 1, tc]} does not increase "
                                 f"(previous {table[k, tc]}), expected increasing {UNIT_WORDS[scale]}")
        timestamps = seconds
        text = f"{path}: column '{names[tc]}' taken as the time in {UNIT_WORDS[scale]}"
        if steps.size:
            decimals = _decimals([row[tc] for row in cells])
            quantum = 0.0 if decimals is None else 10.0 ** -decimals * scale
            rows = np.arange(seconds.size) if index is None else index
            dt = grid_dt(seconds, rows, quantum)
            if dt is not None:
                text += f": {_rate_text(dt)}, a uniform grid to the printed precision"
            else:
                dt = float(np.median(steps))
                text += f": {_rate_text(dt)} from the median step (the times are not a uniform grid)"
        notes.append(("note", text))
        if dt is not None and dt > 1.0 and scale == 1.0:
            notes.append(("warning", f"{path}: the time column '{names[tc]}' gives {_rate_text(dt)}; if it is "
                                     f"not in seconds, name its unit ('time (ms)', 'time (us)') or pass --fps"))
        for other, _ in time_cols[1:]:
            notes.append(("note", f"{path}: column '{names[other]}' is another time column: not a channel"))

    drop = sorted({i for i, _ in time_cols} | set(index_cols[:1]))
    keep = [i for i in range(width) if i not in drop]
    X = table[:, keep]
    names = [names[i] for i in keep]
    if index is not None and index.size and index[-1] + 1 != index.size:
        full = np.full((int(index[-1]) + 1, X.shape[1]), np.nan)
        full[index] = X
        X = full
        if timestamps is not None:            # the missing frames' times, between their neighbours'
            timestamps = np.interp(np.arange(full.shape[0]), index, timestamps)

    angle = np.array([is_rotation_name(n) for n in names], dtype=bool)
    undetermined = np.array([not a and not is_length_channel(n) for a, n in zip(angle, names)], dtype=bool)
    in_degrees = [bool(_DEGREE_UNIT.search(n)) for n, a in zip(names, angle) if a]
    in_radians = [bool(_RADIAN_UNIT.search(n)) for n, a in zip(names, angle) if a]
    degrees = None
    if any(in_degrees) and any(in_radians):
        raise RecordingError(f"{where(path, header_line)}: the angle columns' names mix degrees and radians; "
                             f"convert them to one unit")
    if any(in_degrees):
        degrees = True
    elif any(in_radians):
        degrees = False
    return RawMotion(X=X, channels=names, angle_mask=angle, degrees=degrees, dt=dt, timestamps=timestamps,
                     undetermined=undetermined, notes=notes)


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
