"""load_recording: read any supported capture file into a Recording in the project's conventions.

Dispatch by extension (.amc with its ASF skeleton, .bvh, .c3d, .csv, .npz), then the same steps for every
format: degrees -> radians on the angle channels, unwrap along time, optionally Euler -> rotation vectors,
then channel selection (so the names a selection sees are the names the Recording ends up with).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from actseg.client.readers.amc import read_amc
from actseg.client.readers.angles import degrees_to_radians, to_axis_angle_channels, unwrap_angles
from actseg.client.readers.bvh import read_bvh
from actseg.client.readers.c3dfile import read_c3d
from actseg.client.readers.channels import select_channel_indices
from actseg.client.readers.csvfile import read_csv
from actseg.client.readers.npzfile import read_npz
from actseg.client.readers.recording import Recording, RecordingError

CMU_FPS = 120.0          # the CMU database's capture rate; AMC files carry no rate
READERS = {".amc": read_amc, ".bvh": read_bvh, ".c3d": read_c3d, ".csv": read_csv, ".npz": read_npz}


def load_recording(path, *, channels=None, fps=None, asf=None, degrees=None, unwrap=True,
                   axis_angle=False) -> Recording:
    """Read a capture file: X (T x L float64; angles in unwrapped radians), dt, channel names, source.

    channels: a selection spec (see select_channels: names, globs, presets such as 'arms'); None = all.
    fps: frames per second, overriding the file's rate (AMC has none: default 120, CMU's rate; a CSV without a
         time column needs it).
    asf: the ASF skeleton (or SkeletonJoints.key) for an AMC file, when it is not beside the file by CMU naming.
    degrees: None = the file's own unit (ASF/AMC header, BVH always degrees, C3D POINT:ANGLE_UNITS; CSV/NPZ are
             taken as radians); True/False forces the unit of the angle channels (lengths are never converted).
    unwrap: np.unwrap each angle channel along time so that crossing +-180 degrees does not jump.
    axis_angle: replace each joint's three Euler rotation channels by a rotation vector, 'joint.ax/.ay/.az',
                continuous across frames.
    Raises RecordingError (a ValueError) for a malformed file, ValueError for a selection matching nothing.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in READERS:
        raise ValueError(f"{path}: unknown capture format '{ext}' (supported: {', '.join(READERS)})")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    if asf is not None and ext != ".amc":
        raise ValueError(f"asf= applies to .amc files only, not '{ext}'")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps}")

    raw = read_amc(path, asf=asf) if ext == ".amc" else READERS[ext](path)

    if fps is not None:
        dt = 1.0 / float(fps)
    elif raw.dt is not None:
        dt = raw.dt
    elif ext == ".amc":
        dt = 1.0 / CMU_FPS
    else:
        raise RecordingError(f"{path}: the file carries no rate (no time column named time, t or timestamp); "
                             f"pass fps=")

    X, names, mask = raw.X, list(raw.channels), np.asarray(raw.angle_mask, dtype=bool)
    if raw.degrees if degrees is None else degrees:
        X = degrees_to_radians(X, mask)
    else:
        X = np.array(X, dtype=np.float64)
    if unwrap:
        X = unwrap_angles(X, mask)
    if axis_angle:
        X, names, mask = to_axis_angle_channels(X, names, mask)
    if channels is not None:
        keep = select_channel_indices(names, channels)
        X, names, mask = X[:, keep], [names[i] for i in keep], mask[keep]
    return Recording(X=np.ascontiguousarray(X), dt=dt, channels=names, source=str(path),
                     timestamps=raw.timestamps, angle_mask=mask)
