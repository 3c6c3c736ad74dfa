"""The in-memory result of reading a capture file, and the error raised for a malformed one.

Every format reader returns a `RawMotion` (values in the file's own units, plus which channels are angles and
whether the file stores degrees); `load_recording` turns it into a `Recording` in the project's convention
(angles in unwrapped radians, lengths untouched).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np


class RecordingError(ValueError):
    """A capture file is malformed. The message names the file, the line or frame, and what was expected."""


def where(path, line: int | None = None, frame: int | None = None) -> str:
    """'86_01.amc line 1234 (frame 57)': the prefix of every RecordingError message."""
    text = str(path)
    if line is not None:
        text += f" line {line}"
    if frame is not None:
        text += f" (frame {frame})" if line is not None else f" frame {frame}"
    return text


# Channel-name endings that denote lengths (root translation, bone length, BVH positions), never angles:
# they must not be converted to radians nor unwrapped.
_LENGTH_SUFFIXES = ("tx", "ty", "tz", "l", "xposition", "yposition", "zposition")

# Names that say a channel is a rotation (CSV columns, NPZ channels; the other formats declare their angles):
# the last dotted part is an Acclaim dof (rx ry rz), a rotation-vector component written by axis_angle=True
# (ax ay az) or a BVH rotation ('Xrotation'), or one of the name's words (split at non-letters and at
# lower-to-upper case changes) is a rotation word or an angle unit.
_ROTATION_SUFFIX = re.compile(r"^(r[xyz]|a[xyz]|[xyz]rot(ation)?|rot(ation)?_?[xyz])$", re.I)
_ROTATION_WORDS = {"angle", "angles", "rotation", "rotations", "rot", "euler", "yaw", "pitch", "roll",
                   "deg", "degree", "degrees", "rad", "rads", "radian", "radians"}
_WORDS = re.compile(r"[A-Z]?[a-z]+|[A-Z]+(?![a-z])|[0-9]+|°")


def is_length_channel(name: str) -> bool:
    """True for translation/length channels ('root.tx', 'Hips.Xposition', 'bone.l'), judged by the name."""
    suffix = name.rsplit(".", 1)[-1].lower()
    return suffix in _LENGTH_SUFFIXES


def is_rotation_name(name: str) -> bool:
    """True when the name says the channel is a rotation: 'rhumerus.rx', 'Hips.Zrotation', 'knee.ax',
    'LKneeAngles.x', 'elbow_angle', 'head yaw', 'elbow (deg)'."""
    if is_length_channel(name):
        return False
    if _ROTATION_SUFFIX.match(name.rsplit(".", 1)[-1].strip()):
        return True
    return any(w.lower() in _ROTATION_WORDS or w == "°" for w in _WORDS.findall(name))


def angle_mask_from_names(channels: list[str]) -> np.ndarray:
    """Angle channels judged by name alone: those named as rotations (see is_rotation_name)."""
    return np.array([is_rotation_name(c) for c in channels], dtype=bool)


@dataclass
class Recording:
    """A multichannel recording: frames 0..T-1 at times i*dt seconds.

    X: (T, L) float64; angle channels in radians, unwrapped along time; NaN rows are missing frames.
    dt: seconds per frame. channels: the L channel names, in the file's order. source: the file read.
    timestamps: per-frame times in seconds when the file carries them (CSV time column, NPZ), else None.
    angle_mask: (L,) bool, True where the channel is an angle (None: judged from the names, is_rotation_name).
    notes: what the reader took as what, [(level, text)], level 'note' or 'warning' (load_recording fills it).
    """

    X: np.ndarray
    dt: float
    channels: list[str]
    source: str = ""
    timestamps: np.ndarray | None = None
    angle_mask: np.ndarray | None = field(default=None, repr=False)
    notes: list = field(default_factory=list, repr=False)

    def __post_init__(self):
        self.X = np.asarray(self.X, dtype=np.float64)
        if self.X.ndim != 2:
            raise ValueError(f"X must be (T, L), got shape {self.X.shape}")
        self.channels = [str(c) for c in self.channels]
        if len(self.channels) != self.X.shape[1]:
            raise ValueError(f"{len(self.channels)} channel names for {self.X.shape[1]} columns of X")
        self.dt = float(self.dt)
        if not np.isfinite(self.dt) or self.dt <= 0:
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if self.angle_mask is None:
            self.angle_mask = angle_mask_from_names(self.channels)
        else:
            self.angle_mask = np.asarray(self.angle_mask, dtype=bool)

    @property
    def n_frames(self) -> int:
        return self.X.shape[0]

    @property
    def fps(self) -> float:
        return 1.0 / self.dt

    @property
    def duration(self) -> float:
        """Seconds covered by the frames: T * dt (each frame lasts dt)."""
        return self.n_frames * self.dt


@dataclass
class RawMotion:
    """What a format reader found, before unit conversion: X in the file's units.

    angle_mask marks the channels the file declares (or names) as angles; degrees says whether those angles are
    stored in degrees, None when the file does not say (CSV, NPZ: taken as radians after a plausibility check).
    undetermined marks channels the format cannot classify (a CSV/NPZ column named neither as a rotation nor as
    a length): not angles unless the user says so. dt is None when the file carries no rate (AMC) so the
    caller's fps or the format default applies. notes: [(level, text)] of what was taken as what.
    """

    X: np.ndarray
    channels: list[str]
    angle_mask: np.ndarray
    degrees: bool | None
    dt: float | None = None
    timestamps: np.ndarray | None = None
    undetermined: np.ndarray | None = None
    notes: list = field(default_factory=list)
