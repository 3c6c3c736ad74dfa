"""load_recording: read any supported capture file into a Recording in the project's conventions.

Dispatch by extension (.amc with its ASF skeleton, .bvh, .c3d, .csv, .npz), then the same steps for every
format: decide which channels are angles, degrees -> radians on them, unwrap them along time, optionally Euler
-> rotation vectors, then channel selection (so the names a selection sees are the names the Recording ends up
with). What was taken as what is reported through `report` and kept in Recording.notes.

Which channels are angles ("known to be angles"):
  ASF/AMC   every dof but tx ty tz l (the skeleton names them; without one, every value but the root's
            translation, with a warning naming where --asf goes)
  BVH       the '?rotation' channels
  C3D       the points POINT:ANGLES lists (else labels ending in 'Angles')
  CSV, NPZ  the columns named as rotations (recording.is_rotation_name: 'knee.rx', 'Hips.Zrotation',
            'LKneeAngles.x', 'elbow_angle', 'elbow (deg)'), or an NPZ's 'angle_mask'. Other columns (not lengths
            either) are left exactly as they are, unless the user says they are angles: angles= (a selection),
            unwrap=True, or a unit (degrees=True/False) when no column is named as an angle.
The angle unit: AMC/ASF and C3D declare it, BVH is degrees; a CSV's column names may say it ('(deg)'); an NPZ
its 'angle_unit'. A file that does not say is taken as radians, unless its angles look like degrees: when any
angle channel is beyond +-2*pi (a full turn) in magnitude in more than half of its observed frames the file is
refused ("looks like degrees: pass --degrees"); --radians (degrees=False) accepts it as radians.
Unwrapping (unwrap=None, the default): the angle channels only; unwrap=False: none; the channels and the number
of 2*pi jumps removed are reported.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from actseg.client.readers.amc import read_amc
from actseg.client.readers.angles import (TWO_PI, degrees_to_radians, to_axis_angle_channels, unwrap_angles,
                                          unwrap_jumps)
from actseg.client.readers.bvh import read_bvh
from actseg.client.readers.c3dfile import read_c3d
from actseg.client.readers.channels import joint_of, select_channel_indices
from actseg.client.readers.csvfile import read_csv
from actseg.client.readers.npzfile import read_npz
from actseg.client.readers.recording import Recording, RecordingError

CMU_FPS = 120.0          # the CMU database's capture rate; AMC files carry no rate
READERS = {".amc": read_amc, ".bvh": read_bvh, ".c3d": read_c3d, ".csv": read_csv, ".npz": read_npz}
DEGREES_FRACTION = 0.5   # an angle channel beyond +-2*pi in more than this fraction of its frames looks like degrees


def _listing(items: list[str], most: int = 8) -> str:
    return ", ".join(items[:most]) + (f", ... ({len(items)} in all)" if len(items) > most else "")


def looks_like_degrees(X: np.ndarray, names: list[str], mask: np.ndarray) -> list[tuple[str, float]]:
    """(name, fraction) of the angle channels beyond +-2*pi in most of their observed frames."""
    found = []
    for j in np.flatnonzero(mask):
        v = X[:, j][np.isfinite(X[:, j])]
        if v.size:
            frac = float(np.mean(np.abs(v) > TWO_PI))
            if frac > DEGREES_FRACTION:
                found.append((names[j], frac))
    return found


def load_recording(path, *, channels=None, fps=None, asf=None, degrees=None, angles=None, unwrap=None,
                   axis_angle=False, report=None) -> Recording:
    """Read a capture file: X (T x L float64; angles in unwrapped radians), dt, channel names, source.

    channels: a selection spec (see select_channels: names, globs, presets such as 'arms'); None = all.
    fps: frames per second, overriding the file's rate (AMC has none: default 120, CMU's rate; a CSV without a
         time column needs it).
    asf: the ASF skeleton (or SkeletonJoints.key) for an AMC file, when it is not beside the file by CMU naming.
    degrees: None = the file's own unit (ASF/AMC header, BVH always degrees, C3D POINT:ANGLE_UNITS, CSV column
             units, NPZ angle_unit; a file that does not say is radians unless it looks like degrees, which is
             refused); True/False forces the unit of the angle channels (lengths are never converted).
    angles: a selection spec of further channels that are angles (CSV/NPZ columns not named as rotations).
    unwrap: None = np.unwrap the angle channels along time (so crossing +-180 degrees does not jump); False =
            unwrap nothing; True = also take the channels the format cannot classify as angles and unwrap them.
    axis_angle: replace each joint's three Euler rotation channels by a rotation vector, 'joint.ax/.ay/.az',
                continuous across frames.
    report: called as report(level, text) for each note ('note': what was taken as what; 'warning').
    Raises RecordingError (a ValueError) for a malformed file or one whose angles look like degrees without
    degrees= saying so, ValueError for a selection matching nothing.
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
        raise RecordingError(f"{path}: the file carries no rate (no time column: 'time', 't' or 'timestamp', "
                             f"with a unit if not seconds, e.g. 'Time (ms)'); pass fps= (--fps)")

    X, names, mask = raw.X, list(raw.channels), np.array(raw.angle_mask, dtype=bool)
    undetermined = (np.zeros(len(names), dtype=bool) if raw.undetermined is None
                    else np.asarray(raw.undetermined, dtype=bool))
    notes = list(raw.notes)

    # which channels are angles
    if angles is not None:
        chosen = select_channel_indices(names, angles)
        added = [names[i] for i in chosen if not mask[i]]
        mask[chosen] = True
        if added:
            notes.append(("note", f"{path}: taken as angles as asked: {_listing(added)}"))
    others = undetermined & ~mask
    if others.any() and (unwrap is True or (degrees is not None and angles is None and not mask.any())):
        why = "unwrapping was asked" if unwrap is True else "a unit was given and no column is named as an angle"
        notes.append(("note", f"{path}: {int(others.sum())} channels not named as angles taken as angles "
                              f"({why}): {_listing([n for n, u in zip(names, others) if u])}"))
        mask |= others

    # the unit
    if degrees is None:
        if raw.degrees is None:
            suspicious = looks_like_degrees(X, names, mask)
            if suspicious:
                shown = [f"{n} {100 * f:.0f}%" for n, f in suspicious]
                raise RecordingError(
                    f"{path}: {len(suspicious)} of {int(mask.sum())} angle channels are beyond +-2*pi (a full "
                    f"turn in radians) in most frames ({_listing(shown)}): they look like degrees; pass --degrees "
                    f"(Python: degrees=True), or --radians (degrees=False) if they are radians that turn that far")
        in_degrees = bool(raw.degrees)
    else:
        in_degrees = bool(degrees)
        if raw.degrees is not None and raw.degrees != in_degrees:
            notes.append(("warning", f"{path}: the file says its angles are in "
                                     f"{'degrees' if raw.degrees else 'radians'}; taken as "
                                     f"{'degrees' if in_degrees else 'radians'} as asked"))
    X = degrees_to_radians(X, mask) if in_degrees else np.array(X, dtype=np.float64)
    unit_text = "degrees" if in_degrees else "radians"
    unit_text += (" as asked" if degrees is not None else " as the file says" if raw.degrees is not None
                  else ": the file does not say, and they lie within +-2*pi in most frames")

    unwrapped = []
    if unwrap is not False and mask.any():
        before = X
        X = unwrap_angles(X, mask)
        jumps = unwrap_jumps(before, X)
        unwrapped = [(names[j], int(jumps[j])) for j in np.flatnonzero(mask) if jumps[j]]
    pre_names = names
    if axis_angle:
        X, names, mask = to_axis_angle_channels(X, names, mask)
    keep = np.arange(len(names)) if channels is None else select_channel_indices(names, channels)
    X, kept, mask = X[:, keep], [names[i] for i in keep], mask[keep]

    # the notes, about the channels kept
    kept_set, kept_joints = set(kept), {joint_of(n) for n in kept}
    if raw.undetermined is not None and mask.any():     # CSV/NPZ: angles judged by name, unit maybe undeclared
        notes.append(("note", f"{path}: {int(mask.sum())} angle channels, in {unit_text}: "
                              f"{_listing([n for n, m in zip(kept, mask) if m])}"))
    shown = [(n, k) for n, k in unwrapped if n in kept_set or (axis_angle and joint_of(n) in kept_joints)]
    if shown:
        notes.append(("note", f"{path}: unwrapped {len(shown)} of {int(mask.sum())} angle channels "
                              f"({sum(k for _, k in shown)} jumps of 2*pi removed): "
                              f"{_listing([f'{n} ({k})' for n, k in shown])}; --no-unwrap keeps the file's values"))
    left = [n for n, u in zip(pre_names, undetermined) if u and n in kept_set and not mask[kept.index(n)]]
    if left:
        notes.append(("note", f"{path}: {len(left)} channels not named as angles taken as they are (not converted, "
                              f"not unwrapped): {_listing(left)}; --angles SPEC (or --unwrap) if they are angles"))
        large = looks_like_degrees(X, kept, np.isin(kept, left))
        if large and degrees is None:
            notes.append(("warning", f"{path}: {_listing([n for n, _ in large])} beyond +-2*pi in most frames: if "
                                     f"they are angles in degrees, pass --degrees (with --angles SPEC when only "
                                     f"some columns are angles)"))
    if report is not None:
        for level, text in notes:
            report(level, text)
    return Recording(X=np.ascontiguousarray(X), dt=dt, channels=kept, source=str(path),
                     timestamps=raw.timestamps, angle_mask=mask, notes=notes)
