"""What limits the activity level on the development labels: an offline study of where its boundaries fall and of
the recipe's variants.

    OMP_NUM_THREADS=1 .venv/bin/python bench/activity_study.py            # every study, ~1.5 min
    .venv/bin/python bench/activity_study.py --studies offsets channels   # a part

Data as bench/bench_live_labels.py (read at run time): the five CMU 13/14 exercise routines (120 Hz) and their
mocap6 action labels (a labelled change is where the label changes, resolution 0.1 s). Each variant is a *recipe*
applied identically to every trial: block means to the analysis rate (as a live stream decimates), the activity
model (order, noise_sd = factor x each channel's s.d. over the recording, coef_var, hazard), the exact renewal
smoother, its MAP boundaries scored the paper's way (service/evaluation: a hit is a boundary within +-0.25 s of a
labelled change not matched yet; FP/s; chance = 1 - exp(-FP/s * 0.5 s), the Poisson line at that FP/s). The
baseline row is today's `segment --granularity activities` recipe.

Studies:
  offsets    for every labelled change, the signed offset (event - label) of the nearest MAP boundary of the
             baseline, per trial; misses beyond +-0.25 s; and a constant shift fitted leave-one-trial-out (the
             median offset of the other four trials) applied to the held-out trial.
  channels   arms (8, today), arms+legs (16), every moving rotation channel of the body (root translation
             excluded: it is where the subject stands, not a posture).
  variants   noise factor; mean segment duration; order 0 vs 1; appended causal speed features (per channel
             |x_t - x_{t-1}| / dt at the analysis rate, smoothed by a causal exponential moving average, so a live
             stream can compute them); the negative-binomial hazard (a minimum duration); the analysis rate (10 Hz).
  window     the baseline scored at wider windows (how near the misses are).
  live       the live path: the daemon's per-stream pipeline run in-process (client/local_replay.py, what
             `actseg replay --local` runs: a stream opened with granularity="activities" that starts on the preset
             and calibrates itself), its standing events scored at +-0.25, 0.5 and 1 s; today's schedule and
             earlier first calibrations (Schedule.for_stream's at_s); longer lags.

Choosing: by the five trials pooled (hits over all 25 changes, false positives over the total duration), never per
file. Five trials of two subjects are a small development set: a variant that wins by one or two hits out of 25
is within what another choice of trials would undo.

Writes --out/activity_study_<date>.md (every table) and .json (every number, every boundary). A rerun keeps what
the .md holds from the line CONCLUSIONS_MARK on (the reading of the tables, written by hand).
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from actseg.client.boundary_events import standing
from actseg.client.local_replay import local_session
from actseg.client.readers import load_recording
from actseg.client.replay_input import batches, load_replay_input
from actseg.protocol import Boundary, Frames
from actseg.service.calibration.evidence import make_model
from actseg.service.calibration.granularity import (ACTIVITY_COEF_VAR, ACTIVITY_MAX_SEGMENT_S,
                                                    ACTIVITY_MEAN_SEGMENT_S, ACTIVITY_NOISE_FACTOR, data_scale)
from actseg.service.evaluation import match_boundaries, read_label_file
from actseg.service.hazards import ConstantHazard, NegativeBinomialHazard
from actseg.service.offline import RenewalSmoother
from actseg.service.offline.band import budget_band, prior_band
from actseg.service.online.decimation import block_means
from actseg.service.stream.self_calibration import Schedule

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import cpu_model  # noqa: E402  (bench/machine.py, beside this file)

REPO = Path(__file__).resolve().parent.parent
DATA = REPO.parent / "shared" / "data"
OUT = Path(__file__).resolve().parent / "results"
TRIALS = ("13_29", "13_30", "13_31", "14_14", "14_20")
WINDOW_S = 0.25
CONCLUSIONS_MARK = "<!-- conclusions: written by hand, kept by reruns -->"
STUDIES = ("offsets", "channels", "variants", "window", "live")
LIVE_BATCH = 12              # frames per batch in the in-process replay (the events do not depend on it)
# name -> (calibration schedule in s of analysis time or None for the built-in one, extra `open` settings)
LIVE_VARIANTS = {"today (lag 1.5 s)": (None, {}),
                 "calibrations from 3 s: 3, 6, 12, 24, 60, 180, 540": ((3.0, 6.0, 12.0, 24.0, 60.0, 180.0, 540.0), {}),
                 "calibrations from 5 s: 5, 10, 20, 60, 180, 540": ((5.0, 10.0, 20.0, 60.0, 180.0, 540.0), {}),
                 "calibrations from 10 s: 10, 20, 60, 180, 540": ((10.0, 20.0, 60.0, 180.0, 540.0), {}),
                 "lag 2 s (60 frames)": (None, {"lag": 60}),
                 "lag 3 s (90 frames; confirmation then takes over 3 s)": (None, {"lag": 90})}
# channel sets: a selection spec for load_recording, or "body" (every rotation channel that moves)
CHANNEL_SETS = {"arms": "arms", "arms+legs": "arms,legs", "body": "body", "arms-aa": "arms"}
# the movement level's preset (service/calibration/granularity.py MOVEMENT_PRESET) at 30 Hz: where movements start
MOVEMENT = {"order": 3, "noise_sd": 0.0032, "coef_var": 1.5e5, "mean_segment_s": 1.0, "max_segment_s": 4.0}


@dataclass(frozen=True)
class Recipe:
    """One way of segmenting at the activity level, the same for every trial."""
    name: str
    channels: str = "arms"
    analysis_fps: float = 30.0
    order: int = 0
    noise_factor: float = ACTIVITY_NOISE_FACTOR
    coef_var: float = ACTIVITY_COEF_VAR
    nu: float | None = None               # Wishart dof; None: the model's L + 2
    mean_segment_s: float = ACTIVITY_MEAN_SEGMENT_S
    min_segment_s: float = 0.0            # > 0: the negative-binomial hazard with this minimum
    nb_shape: float = 1.0
    speed_features: bool = False          # append smoothed |velocity| per channel
    speed_smooth_s: float = 0.5           # the exponential moving average's time constant
    speed_only: bool = False              # the speed features instead of the angles
    sd_first_s: float = 0.0               # > 0: noise scales from the first this many seconds only (what a stream
                                          # that calibrated then has), not the whole recording
    delay_s: float = 0.0                  # > 0: append x_{t - delay} (a delay embedding: dynamics, causally)
    axis_angle: bool = False              # shoulders as rotation vectors instead of Euler angles
    events: str = "map"                   # map | peaks (local maxima of P(boundary) >= peak_p) | snap | candidates |
                                          # flanks | spread | random (controls: see with_spread, with_random)
    peak_p: float = 0.2
    near_s: float = 0.75                  # snap / candidates: movement boundaries within this of an activity one
    seed: int = 0                         # random: the draw


@dataclass
class Trial:
    name: str
    path: Path
    X: dict = field(repr=False)          # channel set -> (T, L) at 120 Hz
    dt: float
    labels: np.ndarray                   # labelled change times, s
    duration: float


def moving_rotations(rec) -> list[str]:
    """Every rotation channel that changes over the recording (root translation is where the subject stands)."""
    sd = np.nanstd(rec.X, axis=0)
    return [c for c, s in zip(rec.channels, sd) if not c.startswith("root.t") and s > 1e-6]


def load_trial(data: Path, name: str, sets) -> Trial:
    path = data / "cmu" / "subjects13-14" / f"{name}.amc"
    X = {}
    dt = None
    for key in sets:
        spec = CHANNEL_SETS[key]
        if spec == "body":
            full = load_recording(path)
            spec = moving_rotations(full)
        rec = load_recording(path, channels=spec, axis_angle=key == "arms-aa")
        X[key], dt = rec.X, rec.dt
    T = next(iter(X.values())).shape[0]
    ann = read_label_file(data / "labels" / "subjects13-14" / f"{name}.txt")
    labels = np.asarray([t for t in ann.boundary_times if round(t / dt) < T])
    return Trial(name, path, X, dt, labels, T * dt)


def speed_features(X: np.ndarray, dt: float, smooth_s: float) -> np.ndarray:
    """Per channel |x_t - x_{t-1}| / dt, smoothed by a causal exponential moving average (time constant smooth_s):
    what a live stream can compute frame by frame. The first frame takes the second's speed."""
    v = np.zeros_like(X)
    v[1:] = np.abs(np.diff(X, axis=0)) / dt
    v[0] = v[1] if X.shape[0] > 1 else 0.0
    a = 1.0 - math.exp(-dt / smooth_s)
    out = np.empty_like(v)
    acc = v[0].copy()
    for t in range(v.shape[0]):
        acc += a * (v[t] - acc)
        out[t] = acc
    return out


def delayed(X: np.ndarray, k: int) -> np.ndarray:
    """x_{t-k} for every t (the first k frames repeat frame 0): what a live stream has k frames back."""
    return np.vstack([np.repeat(X[:1], k, axis=0), X[:-k]])[:X.shape[0]]


def analysis_frames(trial: Trial, r: Recipe) -> tuple[np.ndarray, float]:
    m = max(1, int(round(1.0 / (trial.dt * r.analysis_fps))))
    X = block_means(trial.X["arms-aa" if r.axis_angle else r.channels], m)
    dt = trial.dt * m
    if r.delay_s > 0:
        X = np.hstack([X, delayed(X, max(1, int(round(r.delay_s / dt))))])
    if r.speed_features:
        S = speed_features(X, dt, r.speed_smooth_s)
        X = S if r.speed_only else np.hstack([X, S])
    return X, dt


def segment(trial: Trial, r: Recipe) -> tuple[np.ndarray, dict]:
    """MAP boundary times (s) of the recipe on one trial, and what it ran with."""
    X, dt = analysis_frames(trial, r)
    T, L = X.shape
    sd = r.noise_factor * data_scale(X[:int(round(r.sd_first_s / dt))] if r.sd_first_s > 0 else X)
    if r.min_segment_s > 0:
        hazard = NegativeBinomialHazard.from_seconds(r.mean_segment_s, dt, shape=r.nb_shape, min_s=r.min_segment_s)
        Lmax = min(T, int(round(2 * ACTIVITY_MAX_SEGMENT_S / dt)), budget_band(T))
    else:
        hazard = ConstantHazard(min(0.5, dt / r.mean_segment_s))
        Lmax = min(prior_band(hazard, T), budget_band(T))
    model = make_model(L, dt, r.order, sd, r.coef_var, r.nu)
    res = RenewalSmoother(model, hazard=hazard, max_segment_len=Lmax).fit(X)
    b = np.asarray(res.map_boundaries, dtype=float) * dt
    if r.events == "peaks":
        b = peaks(res.boundary_prob, r.peak_p) * dt
    elif r.events == "spread":
        b = with_spread(b, r.near_s)
    elif r.events == "random":
        mv = movement_boundaries(trial, r.analysis_fps)
        n = with_candidates(b, mv, r.near_s).size - b.size
        b = with_random(b, n, r.near_s, np.random.default_rng([r.seed, zlib.crc32(trial.name.encode())]))
    elif r.events in ("snap", "candidates", "flanks"):
        mv = movement_boundaries(trial, r.analysis_fps)
        b = {"snap": snapped, "candidates": with_candidates, "flanks": with_flanks}[r.events](b, mv, r.near_s)
    return b, {"dt": dt, "T": T, "dims": L, "max_segment_s": Lmax * dt, "expected_boundaries": res.expected_boundaries}


def peaks(p: np.ndarray, threshold: float, half: int = 7) -> np.ndarray:
    """Events where P(boundary) summed over +-half frames reaches threshold: greedily the largest window sums,
    no two windows overlapping, each event at the most probable frame of its window (as the live detector
    locates its events)."""
    w = np.convolve(p, np.ones(2 * half + 1), mode="same")
    taken = np.zeros(len(p), dtype=bool)
    out = []
    for t in np.argsort(-w, kind="stable"):
        if w[t] < threshold:
            break
        lo, hi = max(0, t - half), min(len(p), t + half + 1)
        if taken[lo:hi].any():
            continue
        taken[lo:hi] = True
        out.append(lo + int(np.argmax(p[lo:hi])))
    return np.sort(np.asarray(out, dtype=float))


_MOVEMENTS: dict = {}


def movement_boundaries(trial: Trial, fps: float) -> np.ndarray:
    """MAP boundaries (s) of the movement level's preset on the trial's arms."""
    key = (trial.name, fps)
    if key not in _MOVEMENTS:
        m = max(1, int(round(1.0 / (trial.dt * fps))))
        X, dt = block_means(trial.X["arms"], m), trial.dt * m
        model = make_model(X.shape[1], dt, MOVEMENT["order"], MOVEMENT["noise_sd"], MOVEMENT["coef_var"])
        res = RenewalSmoother(model, hazard=dt / MOVEMENT["mean_segment_s"],
                              max_segment_len=int(round(MOVEMENT["max_segment_s"] / dt))).fit(X)
        _MOVEMENTS[key] = np.asarray(res.map_boundaries, dtype=float) * dt
    return _MOVEMENTS[key]


def snapped(b: np.ndarray, mv: np.ndarray, near: float) -> np.ndarray:
    """Each activity boundary moved to the nearest movement boundary within near s (kept where there is none)."""
    out = []
    for t in b:
        d = np.abs(mv - t)
        out.append(float(mv[d.argmin()]) if mv.size and d.min() <= near else float(t))
    return np.unique(out)


def with_candidates(b: np.ndarray, mv: np.ndarray, near: float) -> np.ndarray:
    """The activity boundaries and every movement boundary within near s of one: several events per change."""
    keep = [t for t in mv if b.size and np.abs(b - t).min() <= near]
    return np.unique(np.concatenate([b, np.asarray(keep, dtype=float)]))


def with_flanks(b: np.ndarray, mv: np.ndarray, near: float) -> np.ndarray:
    """The activity boundaries and the nearest movement boundary before and after each (within near s)."""
    keep = []
    for t in b:
        before, after = mv[(mv < t) & (mv >= t - near)], mv[(mv > t) & (mv <= t + near)]
        keep += ([before.max()] if before.size else []) + ([after.min()] if after.size else [])
    return np.unique(np.concatenate([b, np.asarray(keep, dtype=float)]))


def with_spread(b: np.ndarray, step: float) -> np.ndarray:
    """Control: each activity boundary and two more at +-step s. No information about where movements are."""
    return np.unique(np.concatenate([b - step, b, b + step]))


def with_random(b: np.ndarray, n: int, near: float, rng) -> np.ndarray:
    """Control: the activity boundaries and n more placed uniformly within +-near s of them (as many as the
    movement candidates add), i.e. the candidates' spread without the movement level's locations."""
    if not b.size or n <= 0:
        return b
    extra = rng.choice(b, n) + rng.uniform(-near, near, n)
    return np.unique(np.concatenate([b, extra]))


def score(times, labels, duration, window=WINDOW_S) -> dict:
    r = match_boundaries(np.asarray(times, dtype=float), labels, window)
    fp = r.false_positives / duration
    return {"hits": r.hits, "n_labels": int(r.human_times.size), "n_events": int(r.machine_times.size),
            "false_positives": r.false_positives, "duration_s": duration, "hit_rate": r.hit_rate, "fp_per_s": fp,
            "chance": 1.0 - math.exp(-fp * 2 * window)}


def pooled(rows: list[dict], window=WINDOW_S) -> dict:
    hits = sum(r["hits"] for r in rows)
    n = sum(r["n_labels"] for r in rows)
    fps = sum(r["false_positives"] for r in rows)
    dur = sum(r["duration_s"] for r in rows)
    fp = fps / dur
    chance = 1.0 - math.exp(-fp * 2 * window)
    return {"hits": hits, "n_labels": n, "n_events": sum(r["n_events"] for r in rows), "false_positives": fps,
            "duration_s": dur, "hit_rate": hits / n, "fp_per_s": fp, "chance": chance,
            "above_chance": hits / n - chance, "per_trial": [r["hit_rate"] for r in rows]}


def nearest_offsets(times, labels) -> np.ndarray:
    """Signed offset (event - label, s) of the nearest event for every label (nan when there is none)."""
    times = np.asarray(times, dtype=float)
    if not times.size:
        return np.full(len(labels), np.nan)
    d = times[None, :] - np.asarray(labels)[:, None]
    return d[np.arange(len(labels)), np.abs(d).argmin(axis=1)]


class Study:
    def __init__(self, trials: list[Trial]):
        self.trials = trials
        self.cache: dict[Recipe, dict] = {}

    def run(self, r: Recipe, quiet: bool = False) -> dict:
        if r in self.cache:
            return self.cache[r]
        t0 = time.perf_counter()
        rows, boundaries, info = [], {}, {}
        for tr in self.trials:
            b, meta = segment(tr, r)
            boundaries[tr.name] = b.tolist()
            info[tr.name] = meta
            rows.append({"trial": tr.name, **score(b, tr.labels, tr.duration)})
        out = {"recipe": r.__dict__, "rows": rows, "all": pooled(rows), "boundaries": boundaries, "info": info,
               "seconds": time.perf_counter() - t0}
        self.cache[r] = out
        if not quiet:
            print(f"  {r.name}: hit {out['all']['hit_rate']:.2f} FP/s {out['all']['fp_per_s']:.3f} "
                  f"({out['seconds']:.0f} s)", flush=True)
        return out


def table(results: list[dict], trials) -> list[str]:
    head = "| variant | hit | FP/s | chance | hit − chance | events | " + " | ".join(trials) + " |"
    lines = [head, "|---|" + "---:|" * (5 + len(trials))]
    for res in results:
        a = res["all"]
        per = " | ".join(f"{r['hit_rate']:.2f} · {r['fp_per_s']:.2f}" for r in res["rows"])
        lines.append(f"| {res['recipe']['name']} | {a['hit_rate']:.2f} ({a['hits']}/{a['n_labels']}) | "
                     f"{a['fp_per_s']:.3f} | {a['chance']:.3f} | {a['above_chance']:+.2f} | {a['n_events']} | {per} |")
    return lines


BASE = Recipe("baseline (today: arms, 30 Hz, order 0, factor 1.0, 5 s)")


def offsets_study(study: Study) -> tuple[list[str], dict]:
    base = study.run(BASE)
    lines = ["## Where the baseline's boundaries fall", "",
             "Signed offset (nearest MAP boundary − labelled change, s) for every change; `*` marks a miss at ±0.25 s "
             "(the maximum matching can also miss a change whose nearest boundary is matched to another).", "",
             "| trial | offsets, s |", "|---|---|"]
    per_trial, allv = {}, []
    for tr in study.trials:
        off = nearest_offsets(base["boundaries"][tr.name], tr.labels)
        per_trial[tr.name] = off.tolist()
        allv.extend(off.tolist())
        cells = ", ".join(f"{o:+.2f}{'*' if abs(o) > WINDOW_S else ''}" for o in off)
        lines.append(f"| {tr.name} | {cells} |")
    a = np.asarray(allv)
    a = a[np.isfinite(a)]
    lines += ["", f"All {a.size} changes: median offset {np.median(a):+.2f} s, median |offset| {np.median(np.abs(a)):.2f} s; "
              f"{np.mean(np.abs(a) <= WINDOW_S):.2f} within ±0.25 s, {np.mean(np.abs(a) <= 0.5):.2f} within ±0.5 s, "
              f"{np.mean(np.abs(a) <= 1.0):.2f} within ±1 s; {np.mean(a > 0):.2f} of the offsets are late (> 0).", ""]
    # a constant shift, fitted leave-one-trial-out
    rows = []
    shifts = {}
    for i, tr in enumerate(study.trials):
        others = np.concatenate([np.asarray(per_trial[o.name]) for j, o in enumerate(study.trials) if j != i])
        others = others[np.isfinite(others)]
        s = float(np.median(others))
        shifts[tr.name] = s
        b = np.asarray(base["boundaries"][tr.name]) - s
        rows.append({"trial": tr.name, **score(b, tr.labels, tr.duration)})
    p = pooled(rows)
    # where the movement level's boundaries are: does every change have one near it, and could one per activity
    # boundary be chosen? (the oracle knows the labels: an upper bound for choosing, not a method)
    mv_rows, oracle_rows, counts = [], [], []
    for tr in study.trials:
        mv = movement_boundaries(tr, BASE.analysis_fps)
        mv_rows.append(score(mv, tr.labels, tr.duration))
        pick = []
        for t in base["boundaries"][tr.name]:
            near = mv[np.abs(mv - t) <= 1.0]
            counts.append(near.size)
            if near.size:
                pick.append(float(near[np.argmin(np.min(np.abs(near[:, None] - tr.labels[None, :]), axis=1))]))
            else:
                pick.append(float(t))
        oracle_rows.append(score(np.unique(pick), tr.labels, tr.duration))
    pm, po = pooled(mv_rows), pooled(oracle_rows)
    lines += [f"The movement level's preset (MAP, 30 Hz) has a boundary within ±0.25 s of {pm['hit_rate']:.2f} of the "
              f"changes (at {pm['fp_per_s']:.2f} FP/s). Replacing each activity boundary by the movement boundary "
              f"within 1 s that lies nearest to a labelled change (an oracle: it reads the labels) would hit "
              f"{po['hit_rate']:.2f} at {po['fp_per_s']:.3f} FP/s: the place is among the movement boundaries, the "
              f"choice among the {np.mean(counts):.1f} of them (on average) within 1 s of an activity boundary is what "
              "the posture model does not make.", ""]
    lines += ["A constant shift fitted leave-one-trial-out (the median offset of the other four trials, subtracted "
              "from the held-out trial's boundaries):", "",
              "| trial | shift, s | hit |", "|---|---:|---:|"]
    lines += [f"| {r['trial']} | {shifts[r['trial']]:+.2f} | {r['hit_rate']:.2f} |" for r in rows]
    lines += [f"| **all** | | **{p['hit_rate']:.2f}** (FP/s {p['fp_per_s']:.3f}) |", ""]
    return lines, {"offsets": per_trial, "loo_shift": shifts, "loo_shift_score": p, "movement_level": pm,
                   "oracle_choice_among_movement_boundaries": po}


def channels_study(study: Study) -> tuple[list[str], list[dict]]:
    res = [study.run(BASE)]
    res.append(study.run(Recipe("arms, shoulders as rotation vectors", axis_angle=True)))
    for key in ("arms+legs", "body"):
        dims = study.trials[0].X[key].shape[1]
        for f in (0.3, 0.5, 0.7, 1.0, 1.5):
            res.append(study.run(Recipe(f"{key} ({dims} ch), factor {f}", channels=key, noise_factor=f)))
    return ["## Channels", ""] + table(res, [t.name for t in study.trials]) + [""], res


def random_control(study: Study, near: float, draws: int = 50) -> dict:
    """The candidates' count of extra events placed uniformly within +-near s of the activity boundaries, the
    mean over seeded draws: what the spread alone is worth."""
    runs = [study.run(Recipe("random", events="random", near_s=near, seed=k), quiet=True) for k in range(draws)]
    rows = [{k: float(np.mean([run["rows"][i][k] for run in runs])) for k in runs[0]["rows"][i] if k != "trial"}
            for i in range(len(study.trials))]
    out = {"recipe": {"name": f"control: as many events uniformly within {near} s instead (mean of {draws} draws)"},
           "rows": rows, "all": {k: float(np.mean([run["all"][k] for run in runs])) for k in runs[0]["all"]
                                 if k != "per_trial"}}
    out["all"]["hits"] = f"{out['all']['hits']:.1f}"
    out["all"]["n_labels"] = runs[0]["all"]["n_labels"]
    out["all"]["n_events"] = f"{out['all']['n_events']:.0f}"
    print(f"  {out['recipe']['name']}: hit {out['all']['hit_rate']:.2f} FP/s {out['all']['fp_per_s']:.3f}")
    return out


def variants_study(study: Study) -> tuple[list[str], list[dict]]:
    R = []
    R.append(study.run(BASE))
    for f in (0.5, 0.7, 1.5, 2.0):
        R.append(study.run(Recipe(f"noise factor {f}", noise_factor=f)))
    for m in (2.0, 3.0, 8.0):
        R.append(study.run(Recipe(f"mean segment {m} s", mean_segment_s=m)))
    for d in (0.1, 0.2, 0.33, 0.5):
        for f in (0.7, 1.0):
            R.append(study.run(Recipe(f"+ x(t − {d} s) (delay embedding), factor {f}", delay_s=d, noise_factor=f)))
    for first in (10.0, 20.0):
        R.append(study.run(Recipe(f"noise scales from the first {first:g} s only", sd_first_s=first)))
    for nu in (16.0, 32.0, 64.0):
        R.append(study.run(Recipe(f"Wishart dof {nu:.0f} (today 10)", nu=nu)))
    R.append(study.run(Recipe("order 1", order=1)))
    R.append(study.run(Recipe("order 1, coef_var 1e2", order=1, coef_var=1e2)))
    for s in (0.25, 0.5, 1.0):
        R.append(study.run(Recipe(f"+ speed features (EMA {s} s)", speed_features=True, speed_smooth_s=s)))
    R.append(study.run(Recipe("speed features only (EMA 0.5 s)", speed_features=True, speed_only=True)))
    for mn in (1.0, 2.0):
        R.append(study.run(Recipe(f"neg. binomial, min {mn} s, shape 1", min_segment_s=mn)))
    R.append(study.run(Recipe("neg. binomial, min 1 s, shape 2", min_segment_s=1.0, nb_shape=2.0)))
    R.append(study.run(Recipe("analysis rate 10 Hz", analysis_fps=10.0)))
    R.append(study.run(Recipe("analysis rate 120 Hz (as it arrives)", analysis_fps=120.0)))
    for th in (0.1, 0.2, 0.4):
        R.append(study.run(Recipe(f"events at P(boundary) peaks >= {th}", events="peaks", peak_p=th)))
    for th in (0.2, 0.4):
        R.append(study.run(Recipe(f"noise factor 0.7, peaks >= {th}", noise_factor=0.7, events="peaks", peak_p=th)))
    for near in (0.5, 0.75):
        R.append(study.run(Recipe(f"snapped to the nearest movement boundary within {near} s", events="snap",
                                  near_s=near)))
    for near in (0.5, 0.75, 1.0):
        R.append(study.run(Recipe(f"+ every movement boundary within {near} s (several events per change)",
                                  events="candidates", near_s=near)))
    R.append(random_control(study, 0.5))
    R.append(study.run(Recipe("+ the nearest movement boundary before and after, within 0.75 s", events="flanks",
                              near_s=0.75)))
    for step in (0.3, 0.4):
        R.append(study.run(Recipe(f"control: + two events at ±{step} s (no information)", events="spread",
                                  near_s=step)))
    return ["## Variants of the recipe (arms)", ""] + table(R, [t.name for t in study.trials]) + [""], R


def window_study(study: Study) -> tuple[list[str], dict]:
    base = study.run(BASE)
    lines = ["## The baseline at wider windows", "", "| window, s | hit | FP/s | chance |", "|---:|---:|---:|---:|"]
    out = {}
    for w in (0.25, 0.5, 0.75, 1.0):
        rows = [score(base["boundaries"][tr.name], tr.labels, tr.duration, w) for tr in study.trials]
        p = pooled(rows, w)
        out[w] = p
        lines.append(f"| {w:.2f} | {p['hit_rate']:.2f} | {p['fp_per_s']:.3f} | {p['chance']:.3f} |")
    return lines + [""], out


def live_events(trial: Trial, at_s=None, settings=None) -> np.ndarray:
    """Standing (final, confirmed) event times (s) of a live stream of the trial's arms opened with
    granularity="activities" and nothing else, through the daemon's per-stream pipeline in-process; at_s: the
    stream's calibration schedule (None: the built-in one); settings: further `open` settings (e.g. lag)."""
    inp = load_replay_input(trial.path, channels="arms")          # as bench_live_labels.py's rig reads it
    session = local_session(inp, trial.name, {"granularity": "activities", **(settings or {})})
    if at_s is not None:
        session.schedule = Schedule.for_stream("activities", session.dt_analysis, session.dims, at_s=at_s)
    pubs = []
    messages = list(session.open_messages())
    for counter, ts, X, _start, _end in batches(inp, LIVE_BATCH):
        messages += session.process(Frames(trial.name, counter, ts, X)).published
    messages += session.close("close")
    pubs = [m for m in messages if isinstance(m, Boundary)]
    frames = [ev.frame for ev in standing(pubs) if ev.final]
    return np.asarray(frames, dtype=float) * inp.dt


def live_study(study: Study) -> tuple[list[str], dict]:
    lines = ["## The live path (in-process, the daemon's pipeline)", "",
             "Standing events of a stream opened with `granularity=\"activities\"` (preset, then self-calibration) "
             "against the labels at three windows; the offline baseline's hit at the same windows for comparison.", "",
             "| live variant | hit ±0.25 s | FP/s | hit ±0.5 s | hit ±1 s | per trial ±0.25 s |",
             "|---|---:|---:|---:|---:|---|"]
    base = study.run(BASE)
    out = {}
    for name, (at_s, settings) in LIVE_VARIANTS.items():
        times = {tr.name: live_events(tr, at_s, settings) for tr in study.trials}
        by_w = {w: pooled([score(times[tr.name], tr.labels, tr.duration, w) for tr in study.trials], w)
                for w in (0.25, 0.5, 1.0)}
        out[name] = {"at_s": at_s, "settings": settings, "events": {k: v.tolist() for k, v in times.items()},
                     "scores": {str(w): p for w, p in by_w.items()}}
        label = name
        per = ", ".join(f"{h:.2f}" for h in by_w[0.25]["per_trial"])
        lines.append(f"| {label} | {by_w[0.25]['hit_rate']:.2f} | {by_w[0.25]['fp_per_s']:.3f} | "
                     f"{by_w[0.5]['hit_rate']:.2f} | {by_w[1.0]['hit_rate']:.2f} | {per} |")
    off = {w: pooled([score(base["boundaries"][tr.name], tr.labels, tr.duration, w) for tr in study.trials], w)
           for w in (0.25, 0.5, 1.0)}
    lines.append(f"| offline baseline (whole-file s.d.) | {off[0.25]['hit_rate']:.2f} | {off[0.25]['fp_per_s']:.3f} | "
                 f"{off[0.5]['hit_rate']:.2f} | {off[1.0]['hit_rate']:.2f} | "
                 f"{', '.join(f'{h:.2f}' for h in off[0.25]['per_trial'])} |")
    return lines + [""], out


def commit() -> str:
    """The repository's HEAD (and whether the tree had changes), for the results' header."""
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" with uncommitted changes" if dirty else "")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--trials", nargs="+", default=list(TRIALS))
    ap.add_argument("--studies", nargs="+", choices=STUDIES, default=list(STUDIES))
    ap.add_argument("--date", default=datetime.date.today().isoformat())
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    sets = ["arms"] + (["arms+legs", "body", "arms-aa"] if "channels" in args.studies else [])
    trials = [load_trial(args.data, n, sets) for n in args.trials]
    study = Study(trials)
    md = [f"# Activity level: where its boundaries fall and what the recipe's variants do ({args.date})", "",
          f"Machine: {cpu_model()}; command: `{' '.join(['python bench/activity_study.py', *(argv or sys.argv[1:])])}`.",
          f"Commit {commit()}. Every number below is deterministic (nothing is timed; the run time depends on the "
          "machine's load).",
          "Offline MAP boundaries of the exact renewal smoother, the five development trials pooled; hit within "
          "±0.25 s; chance = 1 − exp(−FP/s · 0.5 s). Per-trial columns: hit rate · FP/s.", ""]
    js: dict = {"trials": args.trials, "window_s": WINDOW_S}
    for name, fn in (("offsets", offsets_study), ("channels", channels_study), ("variants", variants_study),
                     ("window", window_study), ("live", live_study)):
        if name in args.studies:
            print(f"{name}:", flush=True)
            lines, data = fn(study)
            md += lines
            js[name] = data
    md.append(f"Run time {time.perf_counter() - t0:.0f} s.")
    js["runs"] = [run for run in study.cache.values() if run["recipe"]["events"] != "random"]
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"activity_study_{args.date}.md"
    kept = path.read_text().split(CONCLUSIONS_MARK, 1) if path.exists() else []
    text = "\n".join(md) + "\n"
    if len(kept) == 2:
        text += "\n" + CONCLUSIONS_MARK + kept[1]
    path.write_text(text)
    (args.out / f"activity_study_{args.date}.json").write_text(json.dumps(js, default=float))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
