"""Acclaim ASF/AMC (the CMU motion capture database's format).

AMC: header lines (':FULLY-SPECIFIED', ':DEGREES', '#' comments), then one block per frame: a frame-number line
followed by one line per bone, 'bone v1 v2 ...', the values in the order of the bone's dofs in the ASF skeleton.
The skeleton (bone -> dof names) comes from, in this order: the asf= argument; an ASF beside the AMC by CMU naming
('86_01.amc' -> '86.asf', or '86_01.asf'); a 'SkeletonJoints.key' beside it ('bone dof1 dof2 ...' per line);
otherwise the values are named by position ('bone.0', 'bone.1', ...; a 6-value root gets Acclaim's standard root
order 'tx ty tz rx ry rz'). Channels are 'bone.dof' in the AMC's line order. Translations (tx ty tz) and bone
length (l) are lengths; all other dofs are angles, in degrees unless the ASF says ':units angle rad' (or the AMC
header ':RADIANS'). AMC stores no rate: the caller supplies it (CMU: 120 Hz).

Parsing is vectorised for the regular case (every frame lists the same bones in the same order: the whole file is
split once and converted by numpy). Anything irregular is re-read line by line, which either handles it (bones in
another order, gaps in the frame numbers -> NaN rows) or raises a RecordingError naming the line and frame.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from actseg.client.readers.recording import RawMotion, RecordingError, where

STANDARD_ROOT_ORDER = ["tx", "ty", "tz", "rx", "ry", "rz"]
_LENGTH_DOFS = {"tx", "ty", "tz", "l"}


class Skeleton:
    """Per bone, its dof names in AMC value order, plus where they came from ('86.asf', a key file, or None)."""

    def __init__(self, dofs: dict[str, list[str]], source: str | None, degrees: bool | None):
        self.dofs = dofs
        self.source = source
        self.degrees = degrees          # None: the skeleton does not say (key file), the AMC header decides

    @property
    def kind(self) -> str:
        return "ASF" if self.source and self.source.lower().endswith(".asf") else "skeleton key"


def _read_text(path) -> str:
    try:
        with open(path, "r", encoding="latin-1", newline=None) as f:   # CMU files have CRLF line ends
            return f.read()
    except OSError as e:
        raise RecordingError(f"{path}: cannot read ({e.strerror or e})") from e


def read_asf(path) -> Skeleton:
    """Bone dofs and angle units from an ASF file (':root order ...' and ':bonedata' blocks' 'dof' lines)."""
    path = str(path)
    lines = _read_text(path).split("\n")
    dofs: dict[str, list[str]] = {}
    degrees = True
    section = None
    bone_name, bone_dofs, bone_line = None, [], None
    in_block = False
    for n, raw in enumerate(lines, start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith(":"):
            parts = line.split()
            section = parts[0].lower()
            if in_block:
                raise RecordingError(f"{where(path, n)}: expected 'end' of the bone block begun at line "
                                     f"{bone_line}, found section '{parts[0]}'")
            continue
        parts = line.split()
        key = parts[0].lower()
        if section == ":units" and key == "angle" and len(parts) >= 2:
            unit = parts[1].lower()
            if unit.startswith("deg"):
                degrees = True
            elif unit.startswith("rad"):
                degrees = False
            else:
                raise RecordingError(f"{where(path, n)}: ':units angle' must be deg or rad, found '{parts[1]}'")
        elif section == ":root" and key == "order":
            dofs["root"] = [p.lower() for p in parts[1:]]
        elif section == ":bonedata":
            if key == "begin":
                if in_block:
                    raise RecordingError(f"{where(path, n)}: 'begin' inside the bone block begun at line "
                                         f"{bone_line} (missing 'end')")
                in_block, bone_name, bone_dofs, bone_line = True, None, [], n
            elif key == "end":
                if not in_block:
                    raise RecordingError(f"{where(path, n)}: 'end' without 'begin'")
                if bone_name is None:
                    raise RecordingError(f"{where(path, n)}: bone block begun at line {bone_line} has no 'name'")
                if bone_dofs:
                    dofs[bone_name] = bone_dofs
                in_block = False
            elif key == "name" and in_block:
                if len(parts) < 2:
                    raise RecordingError(f"{where(path, n)}: 'name' without a bone name")
                bone_name = parts[1]
            elif key == "dof" and in_block:
                bone_dofs = [p.lower() for p in parts[1:]]
                bad = [d for d in bone_dofs if d not in {"rx", "ry", "rz", "tx", "ty", "tz", "l"}]
                if bad:
                    raise RecordingError(f"{where(path, n)}: unknown dof '{bad[0]}' (expected rx ry rz tx ty tz l)")
    if in_block:
        raise RecordingError(f"{path}: bone block begun at line {bone_line} has no 'end'")
    if not dofs:
        raise RecordingError(f"{path}: no ':root order' and no bone with 'dof' found; is this an ASF file?")
    return Skeleton(dofs, path, degrees)


def read_skeleton_key(path) -> Skeleton:
    """A CMU 'SkeletonJoints.key': one line per bone, 'bone dof1 dof2 ...', in AMC order."""
    path = str(path)
    dofs: dict[str, list[str]] = {}
    for n, raw in enumerate(_read_text(path).split("\n"), start=1):
        parts = raw.split("#", 1)[0].split()
        if not parts:
            continue
        if len(parts) < 2:
            raise RecordingError(f"{where(path, n)}: expected 'bone dof1 dof2 ...', found only '{parts[0]}'")
        dofs[parts[0]] = [p.lower() for p in parts[1:]]
    if not dofs:
        raise RecordingError(f"{path}: empty skeleton key")
    return Skeleton(dofs, path, None)


def find_skeleton(amc_path: Path) -> Skeleton | None:
    """The skeleton beside an AMC file by CMU naming, or None."""
    folder, stem = amc_path.parent, amc_path.stem
    for name in (stem.split("_")[0], stem):
        for ext in (".asf", ".ASF"):
            candidate = folder / (name + ext)
            if candidate.is_file():
                return read_asf(candidate)
    key = folder / "SkeletonJoints.key"
    if key.is_file():
        return read_skeleton_key(key)
    return None


def _is_frame_number(line: str) -> bool:
    s = line.strip()
    return s.isdigit()


def _dof_names(bone: str, count: int, skeleton: Skeleton | None, path, n: int, frame: int) -> list[str]:
    """The dof names of a bone seen with `count` values on line n (checked against the skeleton)."""
    if skeleton is None:
        if bone == "root" and count == 6:
            return list(STANDARD_ROOT_ORDER)
        return [str(i) for i in range(count)]
    if bone not in skeleton.dofs:
        raise RecordingError(f"{where(path, n, frame)}: bone '{bone}' is not in the {skeleton.kind} "
                             f"{Path(skeleton.source).name}")
    dofs = skeleton.dofs[bone]
    if len(dofs) != count:
        raise RecordingError(f"{where(path, n, frame)}: bone '{bone}' has {count} value"
                             f"{'s' if count != 1 else ''}, {skeleton.kind} says {len(dofs)} DOF")
    return dofs


def _header_end(lines: list[str], path) -> int:
    """Index of the first frame-number line (0-based); header lines before it start with '#' or ':'."""
    for i, raw in enumerate(lines):
        s = raw.strip()
        if not s or s.startswith("#") or s.startswith(":"):
            continue
        if _is_frame_number(s):
            return i
        raise RecordingError(f"{where(path, i + 1)}: expected a frame number (or a ':' / '#' header line), "
                             f"found '{s[:40]}'")
    raise RecordingError(f"{path}: no frames (no frame-number line after the header)")


def _header_degrees(lines: list[str], end: int) -> bool | None:
    for raw in lines[:end]:
        s = raw.strip().upper()
        if s == ":DEGREES":
            return True
        if s == ":RADIANS":
            return False
    return None


def _first_frame_layout(lines, start, path, skeleton):
    """Bones (name, dof names) of the first frame block, which defines the channel layout."""
    frame = int(lines[start])
    layout = []
    n = start + 1
    while n < len(lines) and lines[n].strip() and not _is_frame_number(lines[n]):
        parts = lines[n].split()
        layout.append((parts[0], _dof_names(parts[0], len(parts) - 1, skeleton, path, n + 1, frame)))
        n += 1
    if not layout:
        raise RecordingError(f"{where(path, start + 1, frame)}: frame has no bone lines")
    names = [b for b, _ in layout]
    dup = {b for b in names if names.count(b) > 1}
    if dup:
        raise RecordingError(f"{where(path, start + 1, frame)}: bone '{sorted(dup)[0]}' appears twice in a frame")
    return layout


def _fast_parse(body: list[str], layout) -> tuple[np.ndarray, np.ndarray] | None:
    """(frame numbers, values) if every frame block has the first block's layout; None otherwise."""
    # Only tokens matter (blank lines are harmless): frame number, then 'bone values...' per bone, repeated.
    # Checking every name and frame number at its expected position makes this exact, not a guess.
    tokens = " ".join(body).split()
    width = 1 + sum(1 + len(d) for _, d in layout)
    if len(tokens) % width:
        return None
    T = len(tokens) // width
    # an object array of the str tokens: converting it with astype(float) is faster than through a unicode array
    table = np.array(tokens, dtype=object).reshape(T, width)
    name_cols, value_cols, col = [], [], 1
    for _, d in layout:
        name_cols.append(col)
        value_cols.extend(range(col + 1, col + 1 + len(d)))
        col += 1 + len(d)
    expected = np.array([b for b, _ in layout], dtype=object)
    if not (table[:, name_cols] == expected).all():
        return None
    try:
        frames = table[:, 0].astype(np.int64)
        values = table[:, value_cols].astype(np.float64)
    except ValueError:
        return None
    if T > 1 and np.any(np.diff(frames) <= 0):
        return None
    return frames, values


def _slow_parse(lines: list[str], start: int, layout, path, skeleton):
    """Line-by-line reading: handles bones in any order and frame-number gaps; precise errors otherwise."""
    offsets, col = {}, 0
    for bone, d in layout:
        offsets[bone] = (col, len(d))
        col += len(d)
    width = col
    frames, rows = [], []
    row, seen, frame, frame_line = None, set(), None, None

    def close_frame():
        missing = [b for b, _ in layout if b not in seen]
        if missing:
            raise RecordingError(f"{where(path, frame_line, frame)}: frame lists {len(seen)} of {len(layout)} "
                                 f"bones; missing '{missing[0]}'")
        frames.append(frame)
        rows.append(row)

    for i in range(start, len(lines)):
        s = lines[i].strip()
        n = i + 1
        if not s:
            continue
        if _is_frame_number(s):
            if frame is not None:
                close_frame()
            number = int(s)
            if frame is not None and number <= frame:
                raise RecordingError(f"{where(path, n)}: frame number {number} after frame {frame} "
                                     f"(expected increasing frame numbers)")
            frame, frame_line, row, seen = number, n, np.full(width, np.nan), set()
            continue
        parts = s.split()
        bone = parts[0]
        if bone not in offsets:
            if skeleton is not None and bone not in skeleton.dofs:
                _dof_names(bone, len(parts) - 1, skeleton, path, n, frame)   # raises 'not in the ASF'
            raise RecordingError(f"{where(path, n, frame)}: bone '{bone}' is not in the first frame's bones "
                                 f"({', '.join(offsets)})")
        if bone in seen:
            raise RecordingError(f"{where(path, n, frame)}: bone '{bone}' appears twice in frame {frame}")
        c, count = offsets[bone]
        if len(parts) - 1 != count:
            if skeleton is not None:
                _dof_names(bone, len(parts) - 1, skeleton, path, n, frame)   # raises with the ASF's DOF count
            raise RecordingError(f"{where(path, n, frame)}: bone '{bone}' has {len(parts) - 1} values, "
                                 f"expected {count} as in the first frame")
        for k, text in enumerate(parts[1:]):
            try:
                row[c + k] = float(text)
            except ValueError:
                raise RecordingError(f"{where(path, n, frame)}: value {k + 1} of bone '{bone}' is '{text}', "
                                     f"expected a number") from None
        seen.add(bone)
    close_frame()
    return np.array(frames, dtype=np.int64), np.array(rows, dtype=np.float64).reshape(len(rows), width)


def read_amc(path, asf=None) -> RawMotion:
    """Read an AMC file (values as stored: degrees for CMU). dt is None: AMC carries no rate."""
    path_obj = Path(path)
    if asf is not None:
        skeleton = read_skeleton_key(asf) if str(asf).endswith(".key") else read_asf(asf)
    else:
        skeleton = find_skeleton(path_obj)
    notes = []
    if skeleton is None:
        stem = path_obj.stem
        looked = ", ".join(dict.fromkeys([f"{stem.split('_')[0]}.asf", f"{stem}.asf", "SkeletonJoints.key"]))
        notes.append(("warning", f"{path}: no skeleton beside it (looked for {looked} in "
                                 f"{path_obj.parent}): channels are named by position ('bone.0', 'bone.1', ...; "
                                 f"a 6-value root as 'root.tx ty tz rx ry rz'), every value but the root's "
                                 f"translation taken as an angle; pass --asf SKELETON.asf (or "
                                 f"SkeletonJoints.key) for the dof names"))
    lines = _read_text(path).split("\n")
    while lines and not lines[-1].strip():
        lines.pop()
    start = _header_end(lines, path)
    layout = _first_frame_layout(lines, start, path, skeleton)

    body = lines[start:]
    parsed = _fast_parse(body, layout)
    if parsed is None:
        parsed = _slow_parse(lines, start, layout, path, skeleton)
    frames, values = parsed

    # Gaps in the frame numbers are missing frames: time advances, the rows are NaN.
    index = frames - frames[0]
    if index[-1] + 1 != len(frames):
        X = np.full((int(index[-1]) + 1, values.shape[1]), np.nan)
        X[index] = values
    else:
        X = values

    channels, angle = [], []
    for bone, dofs in layout:
        for d in dofs:
            channels.append(f"{bone}.{d}")
            angle.append(d not in _LENGTH_DOFS)
    degrees = skeleton.degrees if skeleton is not None and skeleton.degrees is not None else None
    if degrees is None:
        header = _header_degrees(lines, start)
        degrees = True if header is None else header
    return RawMotion(X=X, channels=channels, angle_mask=np.array(angle, dtype=bool), degrees=degrees, dt=None,
                     notes=notes)
