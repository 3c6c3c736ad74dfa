"""Biovision Hierarchy (BVH): a HIERARCHY of ROOT/JOINT blocks with per-joint CHANNELS, then MOTION.

Channels are named 'Joint.Xrotation', 'Hips.Yposition', ... in the order of the CHANNELS lines, which is the order
of each MOTION line's values. Rotations are in degrees; a joint's rotation channels, read left to right, are its
intrinsic Euler order ('Zrotation Xrotation Yrotation' -> R = Rz @ Rx @ Ry, scipy 'ZXY'). Positions are lengths.
'Frame Time:' gives dt.

write_bvh writes a Recording as a BVH with a minimal chain hierarchy (one joint per channel group, zero offsets):
enough for round trips and for tools that only read the motion.
"""
from __future__ import annotations

import numpy as np

from actseg.client.readers.recording import RawMotion, Recording, RecordingError, where

_VALID_CHANNELS = {"Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation"}


def _read_lines(path) -> list[str]:
    try:
        with open(path, "r", encoding="latin-1", newline=None) as f:
            return f.read().split("\n")
    except OSError as e:
        raise RecordingError(f"{path}: cannot read ({e.strerror or e})") from e


def read_bvh(path) -> RawMotion:
    lines = _read_lines(path)
    channels: list[str] = []
    stack: list[str] = []              # open blocks: joint names, or None for End Site
    pending: str | None = None         # a ROOT/JOINT/End Site name waiting for its '{'
    current: str | None = None         # the joint whose block we are in
    n = 0
    first = next((i for i, s in enumerate(lines) if s.strip()), None)
    if first is None or lines[first].strip().upper() != "HIERARCHY":
        raise RecordingError(f"{where(path, (first or 0) + 1)}: expected 'HIERARCHY' as the first line")
    n = first + 1
    motion_line = None
    while n < len(lines):
        s = lines[n].strip()
        ln = n + 1
        n += 1
        if not s:
            continue
        parts = s.split()
        key = parts[0]
        if key in ("ROOT", "JOINT"):
            if len(parts) < 2:
                raise RecordingError(f"{where(path, ln)}: '{key}' without a joint name")
            if key == "ROOT" and stack:
                raise RecordingError(f"{where(path, ln)}: ROOT inside another joint")
            if key == "JOINT" and not stack:
                raise RecordingError(f"{where(path, ln)}: JOINT outside any ROOT")
            pending = " ".join(parts[1:])
        elif key == "End":
            pending = ""               # End Site: a block without channels
        elif key == "{":
            if pending is None:
                raise RecordingError(f"{where(path, ln)}: '{{' without ROOT, JOINT or End Site before it")
            stack.append(pending)
            current, pending = pending, None
        elif key == "}":
            if not stack:
                raise RecordingError(f"{where(path, ln)}: '}}' without a matching '{{'")
            stack.pop()
            current = next((j for j in reversed(stack) if j), None)
        elif key == "OFFSET":
            continue
        elif key == "CHANNELS":
            if not current:
                raise RecordingError(f"{where(path, ln)}: CHANNELS outside a ROOT/JOINT block")
            try:
                count = int(parts[1])
            except (IndexError, ValueError):
                raise RecordingError(f"{where(path, ln)}: expected 'CHANNELS <count> <names...>'") from None
            names = parts[2:]
            if len(names) != count:
                raise RecordingError(f"{where(path, ln)}: CHANNELS says {count} channels but lists {len(names)}")
            bad = [c for c in names if c not in _VALID_CHANNELS]
            if bad:
                raise RecordingError(f"{where(path, ln)}: unknown channel '{bad[0]}' (expected X/Y/Z + "
                                     f"position/rotation)")
            channels.extend(f"{current}.{c}" for c in names)
        elif key.upper() == "MOTION":
            if stack:
                raise RecordingError(f"{where(path, ln)}: MOTION before the hierarchy's blocks are closed "
                                     f"({len(stack)} '{{' still open)")
            motion_line = ln
            break
        else:
            raise RecordingError(f"{where(path, ln)}: unexpected '{key}' in HIERARCHY")
    if motion_line is None:
        raise RecordingError(f"{path}: no MOTION section")
    if not channels:
        raise RecordingError(f"{path}: the hierarchy declares no CHANNELS")

    def header(label: str):
        nonlocal n
        while n < len(lines) and not lines[n].strip():
            n += 1
        ln = n + 1
        s = lines[n].strip() if n < len(lines) else ""
        if not s.lower().startswith(label.lower()):
            raise RecordingError(f"{where(path, ln)}: expected '{label} ...', found '{s[:40]}'")
        n += 1
        return s[len(label):].strip(), ln

    text, ln = header("Frames:")
    try:
        T = int(text)
    except ValueError:
        raise RecordingError(f"{where(path, ln)}: 'Frames:' must be a whole number, found '{text}'") from None
    text, ln = header("Frame Time:")
    try:
        dt = float(text)
    except ValueError:
        raise RecordingError(f"{where(path, ln)}: 'Frame Time:' must be seconds, found '{text}'") from None
    if not dt > 0:
        raise RecordingError(f"{where(path, ln)}: 'Frame Time:' must be positive, found {dt}")

    data_start = n
    body = lines[data_start:]
    while body and not body[-1].strip():
        body.pop()
    L = len(channels)
    X = None
    if len(body) == T:
        tokens = " ".join(body).split()
        if len(tokens) == T * L:
            try:
                X = np.array(tokens, dtype=np.float64).reshape(T, L)
            except ValueError:
                X = None
    if X is None:                                    # find the exact problem, line by line
        X = np.empty((T, L))
        for k in range(T):
            ln = data_start + k + 1
            if k >= len(body):
                raise RecordingError(f"{where(path, ln)}: file ends after {k} frames, 'Frames:' says {T}")
            parts = body[k].split()
            if len(parts) != L:
                raise RecordingError(f"{where(path, ln, k)}: {len(parts)} values, the hierarchy has {L} channels")
            try:
                X[k] = [float(p) for p in parts]
            except ValueError:
                bad = next(p for p in parts if not _is_float(p))
                raise RecordingError(f"{where(path, ln, k)}: value '{bad}' is not a number") from None
        if len(body) > T:
            raise RecordingError(f"{where(path, data_start + T + 1)}: more motion lines than 'Frames: {T}'")
    angle = np.array([c.endswith("rotation") for c in channels], dtype=bool)
    return RawMotion(X=X, channels=channels, angle_mask=angle, degrees=True, dt=dt)


def _is_float(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def write_bvh(path, recording: Recording) -> None:
    """Write a Recording as BVH: angles (radians in the Recording) as degrees, lengths as they are.

    Channel names must be 'Joint.<X|Y|Z><position|rotation>' with each joint's channels adjacent; the joints
    become a chain (each the child of the previous) with zero offsets, which preserves the motion values.
    """
    groups: list[tuple[str, list[str]]] = []
    for name in recording.channels:
        if "." not in name:
            raise ValueError(f"write_bvh: channel '{name}' is not 'Joint.Xrotation'-style")
        joint, ch = name.rsplit(".", 1)
        if ch not in _VALID_CHANNELS:
            raise ValueError(f"write_bvh: channel '{name}': '{ch}' is not a BVH channel ({sorted(_VALID_CHANNELS)})")
        if groups and groups[-1][0] == joint:
            groups[-1][1].append(ch)
        elif any(g[0] == joint for g in groups):
            raise ValueError(f"write_bvh: the channels of joint '{joint}' are not adjacent")
        else:
            groups.append((joint, [ch]))
    X = np.array(recording.X, dtype=np.float64)
    rot = np.array([c.endswith("rotation") for c in recording.channels], dtype=bool)
    X[:, rot] = np.rad2deg(X[:, rot])
    out = ["HIERARCHY"]
    for depth, (joint, chans) in enumerate(groups):
        pad = "  " * depth
        out.append(f"{pad}{'ROOT' if depth == 0 else 'JOINT'} {joint}")
        out.append(f"{pad}{{")
        out.append(f"{pad}  OFFSET 0 0 0")
        out.append(f"{pad}  CHANNELS {len(chans)} {' '.join(chans)}")
    pad = "  " * len(groups)
    out += [f"{pad}End Site", f"{pad}{{", f"{pad}  OFFSET 0 0 0", f"{pad}}}"]
    for depth in reversed(range(len(groups))):
        out.append("  " * depth + "}")
    out += ["MOTION", f"Frames: {X.shape[0]}", f"Frame Time: {recording.dt:.10g}"]
    # repr-precision values so that a round trip is exact
    out.extend(" ".join(repr(float(v)) for v in row) for row in X)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write("\n".join(out) + "\n")
