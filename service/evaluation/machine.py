"""Machine segmentations from files: `actseg segment --json` output, the online engine's JSONL, a CSV of times.

* **Segment JSON** (``actseg segment ... --json OUT``): ``T``, ``dt``, ``boundary_prob`` (the posterior boundary
  density), ``map_boundaries`` (frames). If it also holds ``samples`` (``--samples N``: exact posterior samples of
  whole segmentations, boundary frames) the density evaluation uses them.
* **Online JSONL**: one JSON object per line; lines with ``"type": "boundary"`` carry ``frame``, ``time``, ``p``
  (and optionally ``id``/``revision``: a later revision of the same id replaces the earlier one). Boundaries with
  ``p >= min_p`` form the point set. Lines carry a ``stream``: a file with several streams needs one chosen.
  Other lines are ignored, except that their ``frame``/``frames`` fields give the length of the stream (update
  lines, one per frame; ``stream_closed``); a file of boundary lines alone needs the duration from elsewhere.
* **CSV of times**: one boundary time in seconds per line or a ``time`` column (no length: pass a duration).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .annotations import parse_times_csv


@dataclass
class MachineOutput:
    kind: str                        # "segment", "online" or "times"
    boundary_times: np.ndarray       # the point set: MAP boundaries, emitted events, or the CSV's times (s)
    dt: float | None = None
    T: int | None = None
    boundary_prob: np.ndarray | None = None
    samples: list[np.ndarray] | None = None   # posterior samples, boundary times in seconds
    source: str = ""
    info: dict = field(default_factory=dict)

    @property
    def duration(self) -> float | None:
        return None if self.T is None or self.dt is None else self.T * self.dt

    @property
    def expected_boundaries(self) -> float | None:
        return None if self.boundary_prob is None else float(np.sum(self.boundary_prob))


def machine_from_segment_json(obj: dict, source: str = "") -> MachineOutput:
    try:
        T, dt = int(obj["T"]), float(obj["dt"])
        prob = np.asarray(obj["boundary_prob"], dtype=float)
        map_frames = np.asarray(obj["map_boundaries"], dtype=np.int64)
    except KeyError as exc:
        raise ValueError(f"{source}: segment JSON lacks {exc}") from None
    if prob.shape != (T,):
        raise ValueError(f"{source}: boundary_prob has {prob.size} entries for T={T}")
    samples = None
    if obj.get("samples"):
        samples = [np.sort(np.asarray(s, dtype=np.int64)) for s in obj["samples"]]
        samples = [s[s > 0] * dt for s in samples]
    info = {k: obj[k] for k in ("method", "model", "map_M", "max_boundaries", "hazard", "log_evidence",
                                "channels", "source", "posterior_M") if k in obj}
    return MachineOutput(kind="segment", boundary_times=np.sort(map_frames[map_frames > 0]) * dt, dt=dt, T=T,
                         boundary_prob=prob, samples=samples, source=source, info=info)


def machine_from_jsonl(text: str, fps: float | None = None, min_p: float = 0.0, source: str = "",
                       stream: str | None = None) -> MachineOutput:
    """Boundaries of one stream (``stream``; may be omitted when the file holds a single stream)."""
    events: dict = {}
    streams: set = set()
    max_frame = -1
    dt = None
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{source} line {n}: not JSON ({exc.msg})") from None
        if not isinstance(obj, dict):
            continue
        if "stream" in obj:
            streams.add(obj["stream"])
            if stream is not None and obj["stream"] != stream:
                continue
        for key in ("frame", "frames"):     # updates (one per frame) and stream_closed tell the length;
            if obj.get("type") != "boundary" and isinstance(obj.get(key), (int, float)):   # boundaries do not
                max_frame = max(max_frame, int(obj[key]) - (1 if key == "frames" else 0))
        if isinstance(obj.get("dt"), (int, float)) and obj["dt"] > 0:
            dt = float(obj["dt"])
        if obj.get("type") != "boundary":
            continue
        try:
            frame, p = int(obj["frame"]), float(obj["p"])
        except (KeyError, TypeError, ValueError):
            raise ValueError(f"{source} line {n}: a boundary line needs frame and p") from None
        if dt is None and frame > 0 and isinstance(obj.get("time"), (int, float)):
            dt = float(obj["time"]) / frame
        key = obj.get("id", frame)
        rev = int(obj.get("revision", 0))
        if key not in events or rev >= events[key][2]:
            events[key] = (frame, p, rev)
    if stream is None and len(streams) > 1:
        raise ValueError(f"{source} holds streams {sorted(streams)}: choose one (--stream)")
    if stream is not None and stream not in streams:
        raise ValueError(f"{source} has no stream {stream!r} (streams: {sorted(streams)})")
    if fps is not None:                     # an explicit rate wins over what the lines suggest
        dt = 1.0 / float(fps)
    if dt is None:
        raise ValueError(f"{source}: cannot tell the frame rate from the JSONL; pass --fps")
    frames = np.array(sorted(f for f, p, _ in events.values() if p >= min_p and f > 0), dtype=np.int64)
    T = max_frame + 1 if max_frame >= 0 else None
    return MachineOutput(kind="online", boundary_times=frames * dt, dt=dt, T=T, source=source,
                         info={"events": len(events), "min_p": min_p})


def load_machine(path, fps: float | None = None, min_p: float = 0.0, stream: str | None = None) -> MachineOutput:
    """Read a machine segmentation (format by content: JSON object, JSON lines, or CSV of times)."""
    path = Path(path)
    text = path.read_text()
    stripped = text.lstrip()
    if stripped.startswith("{"):
        try:
            obj = json.loads(text)
        except json.JSONDecodeError:
            obj = None                      # several objects: JSON lines
        if isinstance(obj, dict) and "boundary_prob" in obj:
            out = machine_from_segment_json(obj, str(path))
            if fps is not None and abs(out.dt - 1.0 / fps) > 1e-9 * out.dt:
                raise ValueError(f"{path}: the segment JSON says dt={out.dt:g} s, not 1/{fps:g}")
            return out
        return machine_from_jsonl(text, fps=fps, min_p=min_p, source=str(path), stream=stream)
    times = parse_times_csv(text)
    dt = None if fps is None else 1.0 / float(fps)
    return MachineOutput(kind="times", boundary_times=times, dt=dt, source=str(path))
