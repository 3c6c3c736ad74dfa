"""How an LSL stream's metadata becomes an actseg stream: channel names, unit scaling and the frame interval.

Channel names come from the stream's description as the XDF metadata conventions write it,
<desc><channels><channel><label>…</label><unit>…</unit></channel>…</channels></desc>, when it names every channel
once and each name is valid on the actseg wire (1..64 printable ASCII characters, unique); otherwise the
channels get generic names ch0..chN-1 (and the reason is reported). Channels whose unit says degrees are
scaled to radians (the project's convention); all others pass unchanged. dt is 1 / nominal_srate; an irregular
stream (nominal rate 0) needs the rate given explicitly.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import numpy as np

from actseg.protocol.limits import MAX_CHANNEL_NAME, MAX_DIMS, STREAM_ID_RE
from actseg.client.readers import select_channel_indices

DEGREE_UNITS = {"deg", "degree", "degrees", "°"}
NUMERIC_FORMATS = {"float32", "double64", "int8", "int16", "int32", "int64"}
# pylsl's channel_format() codes (cf_float32 = 1 ... cf_int64 = 7) by name
FORMAT_NAMES = {1: "float32", 2: "double64", 3: "string", 4: "int32", 5: "int16", 6: "int8", 7: "int64"}
_PRINTABLE = re.compile(r"[\x20-\x7e]+")


class LslMappingError(ValueError):
    """The LSL stream cannot become an actseg stream (strings, no rate, too many channels)."""


@dataclass
class StreamMapping:
    """What the bridge sends for one LSL stream."""
    lsl_name: str
    lsl_type: str
    source_id: str
    hostname: str
    channel_format: str
    nominal_srate: float
    dt: float
    channels: list            # names on the actseg stream (after selection)
    units: list               # the LSL units of those channels ('' when not given)
    keep: np.ndarray          # indices of the LSL channels forwarded, in order
    scale: np.ndarray         # per forwarded channel: multiply by this (pi/180 for degrees, else 1)
    generic_reason: str | None = None   # why the names are generic, if they are
    notes: list = field(default_factory=list)

    @property
    def dims(self) -> int:
        return len(self.channels)

    def apply(self, samples: np.ndarray) -> np.ndarray:
        """(n, n_lsl) samples as pulled -> (n, dims) float64 in actseg units."""
        X = np.asarray(samples, dtype=np.float64)[:, self.keep]
        return X * self.scale if self.scale is not None else X


def desc_channels(info) -> list[dict]:
    """[{'label': ..., 'unit': ..., 'type': ...}] from <desc><channels>, in order ([] when absent)."""
    out = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty() and len(out) <= MAX_DIMS * 4:   # bounded: metadata is a peer's input
        out.append({k: ch.child_value(k) for k in ("label", "unit", "type")})
        ch = ch.next_sibling("channel")
    return out


def _names_problem(labels: list[str], count: int) -> str | None:
    if not labels:
        return "the stream's description has no <channels> labels"
    if len(labels) != count:
        return f"the description labels {len(labels)} channels, the stream has {count}"
    for i, name in enumerate(labels):
        if not name or len(name) > MAX_CHANNEL_NAME or not _PRINTABLE.fullmatch(name):
            return f"channel {i}'s label {name!r} is not 1..{MAX_CHANNEL_NAME} printable ASCII characters"
    if len(set(labels)) != len(labels):
        return "the channel labels are not unique"
    return None


def map_stream(info, *, channels=None, fps: float | None = None) -> StreamMapping:
    """The actseg view of a pylsl StreamInfo (a full one, from inlet.info(), so the description is there).

    channels: a selection spec over the mapped names (names, globs, presets such as 'arms'); None = all.
    fps: frames per second, overriding the nominal rate (needed for irregular-rate streams).
    """
    count = int(info.channel_count())
    fmt = FORMAT_NAMES.get(int(info.channel_format()), f"format {info.channel_format()}")
    name = info.name()
    if fmt not in NUMERIC_FORMATS:
        raise LslMappingError(f"LSL stream {name!r} carries {fmt} samples; actseg needs numeric channels")
    if count < 1:
        raise LslMappingError(f"LSL stream {name!r} has no channels")
    srate = float(info.nominal_srate())
    if fps is not None:
        if not (math.isfinite(fps) and fps > 0):
            raise LslMappingError(f"--fps must be a positive number, not {fps}")
        dt = 1.0 / fps
    elif srate > 0:
        dt = 1.0 / srate
    else:
        raise LslMappingError(f"LSL stream {name!r} has an irregular rate (nominal_srate 0); give --fps")

    described = desc_channels(info)
    problem = _names_problem([c["label"] for c in described], count)
    if problem is None:
        names = [c["label"] for c in described]
        units = [c["unit"] for c in described]
    else:
        names = [f"ch{i}" for i in range(count)]
        units = [c["unit"] for c in described] if len(described) == count else [""] * count
    keep = np.arange(count)
    if channels is not None:
        keep = np.asarray(select_channel_indices(names, channels), dtype=np.intp)
    if keep.size > MAX_DIMS:
        raise LslMappingError(f"{keep.size} channels selected; an actseg stream has at most {MAX_DIMS}")
    units = [units[i] for i in keep]
    scale = np.array([math.pi / 180.0 if u.strip().lower() in DEGREE_UNITS else 1.0 for u in units])
    notes = []
    if (scale != 1.0).any():
        notes.append(f"{int((scale != 1.0).sum())} channels in degrees are sent in radians")
    return StreamMapping(name, info.type(), info.source_id(), info.hostname(), fmt, srate, dt,
                         [names[i] for i in keep], units, keep, None if (scale == 1.0).all() else scale,
                         problem, notes)


def stream_id_for(lsl_name: str) -> str:
    """A valid actseg stream id from an LSL stream name (other characters become '_')."""
    sid = re.sub(r"[^A-Za-z0-9_.\-]", "_", lsl_name)[:64] or "lsl"
    assert STREAM_ID_RE.fullmatch(sid)
    return sid


class RunningUnwrap:
    """np.unwrap along time, carried across chunks: a joint crossing +-pi keeps a continuous angle."""

    def __init__(self, dims: int):
        self.prev_raw = None
        self.offset = np.zeros(dims)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        if X.shape[0] == 0:
            return X
        out = np.empty_like(X)
        for i, row in enumerate(X):
            if self.prev_raw is not None:
                jump = row - self.prev_raw
                ok = np.isfinite(jump)
                self.offset[ok] -= 2 * math.pi * np.round(jump[ok] / (2 * math.pi))
            finite = np.isfinite(row)
            out[i] = row + self.offset
            if self.prev_raw is None:
                self.prev_raw = row.copy()
            else:
                self.prev_raw[finite] = row[finite]   # a missing value keeps the last one seen
        return out
