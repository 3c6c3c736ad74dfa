"""C3D (binary biomechanics format) via the pure-Python `c3d` package (an optional dependency).

Vicon model outputs such as joint angles are stored as POINTS, 3 components each: a point label 'LElbowAngles'
becomes channels 'LElbowAngles.x/.y/.z'. A point is an angle if the file's POINT:ANGLES parameter lists it
(Vicon writes it) or, when that parameter is absent, if its label ends in 'Angles'; POINT:ANGLE_UNITS gives the
unit (default degrees). Other points (markers, forces, ...) are kept in their own units and never unwrapped.
Samples the file marks invalid (negative residual) are NaN. The rate is POINT:RATE.
"""
from __future__ import annotations

import warnings

import numpy as np

from actseg.client.readers.recording import RawMotion, RecordingError

INSTALL_HINT = "reading C3D files needs the 'c3d' package: pip install c3d"


def _import_c3d():
    try:
        import c3d  # the PyPI package, not this module
    except ImportError as e:
        raise ImportError(INSTALL_HINT) from e
    return c3d


def _strings(reader, key: str) -> list[str]:
    param = reader.get(key)
    if param is None:
        return []
    try:
        values = param.string_array
    except Exception:                       # a malformed or non-string parameter: treat as absent
        return []
    return [str(v).strip() for v in np.ravel(values)]


def _unique(labels: list[str]) -> list[str]:
    out, seen = [], {}
    for i, label in enumerate(labels):
        label = label or f"point{i}"
        if label in seen:
            seen[label] += 1
            label = f"{label}#{seen[label]}"
        else:
            seen[label] = 1
        out.append(label)
    return out


def read_c3d(path) -> RawMotion:
    c3d = _import_c3d()
    try:
        with open(path, "rb") as handle, warnings.catch_warnings():
            # the library warns about ordinary things (e.g. 'No analog data found in file.')
            warnings.simplefilter("ignore", UserWarning)
            reader = c3d.Reader(handle)
            labels = [l.strip() for l in reader.point_labels][: reader.point_used]
            rate = float(reader.point_rate)
            angle_labels = set(_strings(reader, "POINT:ANGLES"))
            has_angle_param = reader.get("POINT:ANGLES") is not None
            units = _strings(reader, "POINT:ANGLE_UNITS")
            frames = [points[:, :4].copy() for _, points, _ in reader.read_frames(copy=False)]
    except OSError as e:
        raise RecordingError(f"{path}: cannot read ({e.strerror or e})") from e
    except ImportError:
        raise
    except Exception as e:                  # the library's own errors for a malformed file
        raise RecordingError(f"{path}: not a readable C3D file ({type(e).__name__}: {e})") from e
    if not rate > 0:
        raise RecordingError(f"{path}: POINT:RATE is {rate}, expected a positive frame rate")
    n_points = len(labels)
    if frames:
        data = np.stack(frames).astype(np.float64)              # (T, P, 4): x y z residual
    else:
        data = np.empty((0, n_points, 4))
    if data.shape[1] != n_points:
        raise RecordingError(f"{path}: {data.shape[1]} points per frame but {n_points} POINT:LABELS")
    xyz = data[:, :, :3]
    xyz[data[:, :, 3] < 0] = np.nan                             # invalid samples are missing
    labels = _unique(labels)
    X = xyz.reshape(data.shape[0], 3 * n_points)
    channels = [f"{label}.{c}" for label in labels for c in "xyz"]
    is_angle = [(label in angle_labels) if has_angle_param else label.endswith("Angles") for label in labels]
    angle = np.repeat(np.array(is_angle, dtype=bool), 3)
    degrees = not (units and units[0].lower().startswith("rad"))
    return RawMotion(X=X, channels=channels, angle_mask=angle, degrees=degrees, dt=1.0 / rate)
