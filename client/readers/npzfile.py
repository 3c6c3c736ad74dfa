"""NPZ: numpy archive with arrays 'X' (T x L), 'dt' (seconds), optional 'channels' (L strings),
'timestamps' (T), 'angle_mask' (L bools: which channels are angles) and 'angle_unit' ('rad' or 'deg').

Without 'angle_mask' the angles are the channels named as rotations (recording.is_rotation_name); the others
are undetermined (left as they are unless the user says they are angles). Without 'angle_unit' the file does
not say its unit: angles are taken as radians, the project's unit, after a plausibility check (load_recording).
write_npz writes both.

Loaded with allow_pickle=False: an archive is data, never code.
"""
from __future__ import annotations

import zipfile

import numpy as np

from actseg.client.readers.recording import (RawMotion, Recording, RecordingError, angle_mask_from_names,
                                             is_length_channel)


def read_npz(path) -> RawMotion:
    try:
        archive = np.load(path, allow_pickle=False)
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise RecordingError(f"{path}: not a readable .npz archive ({e})") from e
    with archive:
        keys = set(archive.files)
        if "X" not in keys:
            raise RecordingError(f"{path}: no array 'X' (found: {', '.join(sorted(keys)) or 'nothing'})")
        try:
            X = np.asarray(archive["X"], dtype=np.float64)
        except (ValueError, TypeError) as e:
            raise RecordingError(f"{path}: array 'X' is not numeric ({e})") from e
        if X.ndim == 1:
            X = X[:, None]
        if X.ndim != 2:
            raise RecordingError(f"{path}: array 'X' has shape {X.shape}, expected (T, L)")
        dt = None
        if "dt" in keys:
            d = np.asarray(archive["dt"])
            if d.size != 1 or not np.issubdtype(d.dtype, np.number) or not float(d.ravel()[0]) > 0:
                raise RecordingError(f"{path}: 'dt' must be one positive number of seconds, found {d!r}")
            dt = float(d.ravel()[0])
        if "channels" in keys:
            channels = [str(c) for c in np.ravel(archive["channels"])]
            if len(channels) != X.shape[1]:
                raise RecordingError(f"{path}: {len(channels)} channel names for {X.shape[1]} columns of 'X'")
        else:
            channels = [f"ch{i}" for i in range(X.shape[1])]
        timestamps = None
        if "timestamps" in keys:
            timestamps = np.asarray(archive["timestamps"], dtype=np.float64).ravel()
            if timestamps.size != X.shape[0]:
                raise RecordingError(f"{path}: {timestamps.size} timestamps for {X.shape[0]} frames")
        if "angle_mask" in keys:
            angle = np.asarray(archive["angle_mask"], dtype=bool).ravel()
            if angle.size != X.shape[1]:
                raise RecordingError(f"{path}: 'angle_mask' has {angle.size} entries for {X.shape[1]} channels")
            undetermined = np.zeros(X.shape[1], dtype=bool)
        else:
            angle = angle_mask_from_names(channels)
            undetermined = np.array([not a and not is_length_channel(c) for a, c in zip(angle, channels)])
        degrees = None
        if "angle_unit" in keys:
            unit = str(np.asarray(archive["angle_unit"]).ravel()[0]).lower()
            if unit not in ("rad", "deg"):
                raise RecordingError(f"{path}: 'angle_unit' must be 'rad' or 'deg', found '{unit}'")
            degrees = unit == "deg"
    return RawMotion(X=X, channels=channels, angle_mask=angle, degrees=degrees, dt=dt, timestamps=timestamps,
                     undetermined=undetermined)


def write_npz(path, recording: Recording) -> None:
    """Write a Recording as .npz (X, dt, channels, angle_mask, angle_unit 'rad', timestamps if any); exact round
    trip."""
    arrays = {"X": np.asarray(recording.X, dtype=np.float64), "dt": np.float64(recording.dt),
              "channels": np.array(recording.channels, dtype=str), "angle_unit": np.array("rad")}
    if recording.angle_mask is not None:
        arrays["angle_mask"] = np.asarray(recording.angle_mask, dtype=bool)
    if recording.timestamps is not None:
        arrays["timestamps"] = np.asarray(recording.timestamps, dtype=np.float64)
    with open(path, "wb") as f:       # a file handle: np.savez would otherwise append '.npz' to other names
        np.savez(f, **arrays)
