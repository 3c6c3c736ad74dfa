"""Human annotations from files: block label files, CSVs of boundary times, key presses of several observers.

Three kinds of human segmentation reach the evaluation:

* **Label files** (mocap6 / Fox et al. 2014, see /work/shared/data/README.md): whitespace-separated integers,
  label k covers raw frames [12k, 12k + 12) at 120 Hz (0.1 s blocks). A boundary is where the label changes:
  labels[k] != labels[k-1] puts a boundary at the first frame of block k, i.e. at 12k frames = k * 0.1 s.
* **CSV of times**: one boundary time in seconds per line, or a header row with a column ``time``
  (other columns ignored). Blank lines and lines starting with ``#`` are skipped.
* **Key presses** (JSON): the paper's raw human data, observers pressing a key at the end of each movement,
  several trials each. Accepted shapes::

      {"observers": [{"name": "obs01", "trials": [[t, t, ...], [t, ...]]}, ...], "duration": 41.2, "fps": 120}
      {"presses": [[t, t, ...], [t, ...], ...], "duration": 41.2}
      [[t, t, ...], [t, ...]]

  Every (observer, trial) list is one binary channel; ``duration`` (seconds) or ``T`` (frames) is optional.
  :func:`presses_to_events` turns them into the (T, L) 0/1 series that the Bernoulli-Beta binning segments
  (:mod:`actseg.service.evaluation.human`).
"""
from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

#: mocap6 labels: one label per 12 raw frames at 120 Hz.
LABEL_BLOCK_FRAMES = 12
LABEL_FPS = 120.0


# ---- label files ------------------------------------------------------------------------------------------

def parse_labels(text: str) -> np.ndarray:
    """Integers of a label file (any whitespace); raises ValueError on anything else."""
    tokens = text.split()
    try:
        labels = np.array([int(tok) for tok in tokens], dtype=np.int64)
    except ValueError as exc:
        raise ValueError(f"label files hold integers only: {exc}") from None
    if labels.size == 0:
        raise ValueError("empty label file")
    return labels


def label_boundary_blocks(labels) -> np.ndarray:
    """Block indices k >= 1 where the label changes (labels[k] != labels[k-1])."""
    labels = np.asarray(labels)
    return np.flatnonzero(labels[1:] != labels[:-1]) + 1


def label_boundary_times(labels, block_frames: int = LABEL_BLOCK_FRAMES, fps: float = LABEL_FPS) -> np.ndarray:
    """Boundary times in seconds: a change entering block k is at raw frame ``block_frames * k``."""
    return label_boundary_blocks(labels) * block_frames / fps


@dataclass(frozen=True)
class LabelAnnotation:
    labels: np.ndarray
    boundary_times: np.ndarray  # seconds
    block_frames: int
    fps: float

    @property
    def max_duration(self) -> float:
        """Upper bound of the labelled recording's length (the last block may be partial)."""
        return self.labels.size * self.block_frames / self.fps

    def segments(self) -> list[tuple[float, float, int]]:
        """(start s, end s, label) of each constant-label run (end of the last one = max_duration)."""
        edges = np.concatenate([[0], label_boundary_blocks(self.labels), [self.labels.size]])
        step = self.block_frames / self.fps
        return [(a * step, b * step, int(self.labels[a])) for a, b in zip(edges[:-1], edges[1:])]


def read_label_file(path, block_frames: int = LABEL_BLOCK_FRAMES, fps: float = LABEL_FPS) -> LabelAnnotation:
    labels = parse_labels(Path(path).read_text())
    return LabelAnnotation(labels=labels, boundary_times=label_boundary_times(labels, block_frames, fps),
                           block_frames=block_frames, fps=fps)


# ---- CSV of times -----------------------------------------------------------------------------------------

def parse_times_csv(text: str) -> np.ndarray:
    """Boundary times (seconds, sorted) from a one-column list or a CSV with a ``time`` column."""
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        return np.zeros(0)
    rows = list(csv.reader(io.StringIO("\n".join(lines))))
    header = [c.strip().lower() for c in rows[0]]
    column = 0
    if not _is_number(rows[0][0]) or "time" in header:
        if "time" not in header:
            raise ValueError(f"CSV header {rows[0]!r} has no 'time' column")
        column = header.index("time")
        rows = rows[1:]
    try:
        times = np.array([float(r[column]) for r in rows if r], dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise ValueError(f"bad time in CSV: {exc}") from None
    if not np.all(np.isfinite(times)):
        raise ValueError("CSV times must be finite")
    return np.sort(times)


def read_times_csv(path) -> np.ndarray:
    return parse_times_csv(Path(path).read_text())


def write_times_csv(path, times) -> None:
    Path(path).write_text("time\n" + "".join(f"{t:.6f}\n" for t in np.sort(np.asarray(times, float))))


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


# ---- key presses ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class KeyPresses:
    """Key-press times (seconds) of several observers; one array per (observer, trial)."""

    trials: list[np.ndarray]
    names: list[str] = field(default_factory=list)  # "observer/trial" label per channel
    duration: float | None = None

    @property
    def n_channels(self) -> int:
        return len(self.trials)

    def presses_per_channel(self) -> np.ndarray:
        return np.array([t.size for t in self.trials])


def keypresses_from_obj(obj) -> KeyPresses:
    duration = None
    if isinstance(obj, dict):
        duration = obj.get("duration")
        if duration is None and "T" in obj:
            duration = float(obj["T"]) / float(obj.get("fps", LABEL_FPS))
        if "observers" in obj:
            trials, names = [], []
            for k, ob in enumerate(obj["observers"]):
                name = str(ob.get("name", f"obs{k + 1}"))
                for r, times in enumerate(ob["trials"]):
                    trials.append(times)
                    names.append(f"{name}/{r + 1}")
        elif "presses" in obj:
            trials = obj["presses"]
            names = [f"trial{k + 1}" for k in range(len(trials))]
        else:
            raise ValueError("key-press JSON needs 'observers' or 'presses'")
    elif isinstance(obj, list):
        trials = obj
        names = [f"trial{k + 1}" for k in range(len(trials))]
    else:
        raise ValueError("key-press JSON must be an object or a list of lists")
    arrays = []
    for times in trials:
        a = np.sort(np.asarray(times, dtype=np.float64).ravel())
        if a.size and not np.all(np.isfinite(a)):
            raise ValueError("key-press times must be finite")
        arrays.append(a)
    if not arrays:
        raise ValueError("no key-press trials")
    return KeyPresses(trials=arrays, names=names, duration=None if duration is None else float(duration))


def read_keypress_json(path) -> KeyPresses:
    return keypresses_from_obj(json.loads(Path(path).read_text()))


def presses_to_events(presses: KeyPresses | list, dt: float, T: int) -> np.ndarray:
    """(T, L) 0/1 float array: channel i is 1 at frame round(t / dt) for each press t of trial i.

    Presses outside frames 0..T-1 are dropped; two presses of one trial in the same frame give a single 1
    (the Bernoulli-Beta model sees at most one event per channel and frame).
    """
    if not isinstance(presses, KeyPresses):
        presses = keypresses_from_obj(presses)
    X = np.zeros((T, presses.n_channels))
    for i, times in enumerate(presses.trials):
        frames = np.rint(times / dt).astype(np.int64)
        frames = frames[(frames >= 0) & (frames < T)]
        X[frames, i] = 1.0
    return X


# ---- one entry point for the CLI ----------------------------------------------------------------------------

HUMAN_FORMATS = ("auto", "labels", "times", "keypress")


def detect_human_format(path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        return "keypress"
    if suffix == ".csv":
        return "times"
    text = Path(path).read_text()
    tokens = text.split()
    if tokens and all(tok.lstrip("-").isdigit() for tok in tokens):
        return "labels"
    return "times"


def load_human(path, fmt: str = "auto"):
    """LabelAnnotation, a sorted array of times, or KeyPresses, according to ``fmt`` (auto: by content)."""
    if fmt not in HUMAN_FORMATS:
        raise ValueError(f"human format must be one of {HUMAN_FORMATS}")
    if fmt == "auto":
        fmt = detect_human_format(path)
    if fmt == "labels":
        return read_label_file(path)
    if fmt == "keypress":
        return read_keypress_json(path)
    return read_times_csv(path)
