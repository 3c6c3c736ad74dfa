"""Granularity and automatic priors on real data: movements vs activities vs the CMU 13/14 action labels, and the
zero-velocity prior.

    .venv/bin/python bench/granularity_report.py      # ~2.5 min on 2 cores; writes bench/results/granularity_*

For each trial of /work/shared/data/cmu/subjects13-14/ (13_29, 13_30, 13_31, 14_14, 14_20): shoulder and elbow
angles (preset "arms", 8 channels, radians), every 4th frame (120 -> 30 Hz, the calibration's default analysis
rate). Every row is a *recipe* applied identically to every trial (nothing is tuned per file except what the
recipe itself computes from that file):

  movements         `actseg calibrate` (type-II ML): noise_sd per channel, coef_var and order in 0..4 by the exact
                    renewal-prior evidence (hazard: 1 s mean segments, segments <= 4 s)
  movements, ord 3  the same with the order fixed at the paper's 3
  paper defaults    order 3, noise_sd 0.05, coef_var 160 (the engine's hand-set defaults), same hazard
  activities        `actseg calibrate --granularity activities`: order 0, noise_sd = each channel's s.d. over the
                    recording, 5 s mean segments, segments <= 20 s
  activities x0.5 / x1.5 / x0.2   the activity recipe with the noise factor 0.5, 1.5, 0.2 (the choice of 1.0)
  activities, merged  activity boundaries restricted to the movement level's MAP boundaries (merging movement
                    segments into activities), the activity model otherwise as above
  zero-velocity xF  movements, order 3, with the velocity coefficient's prior precision multiplied by F (the
                    paper's zero-velocity prior), scales re-calibrated by evidence under it
  paper, zero-velocity xF   the paper defaults with the same zero-velocity prior

Each recipe's profile is segmented with the exact renewal smoother (the prior the profile was calibrated under)
and scored against the label boundaries the paper's way: a machine boundary is a hit within +-0.25 s of a label
boundary not yet matched; expectations over exact posterior samples until both s.e. <= --tol; chance = the
Poisson line of no discrimination read at the same FP/s. For the zero-velocity rows also: the boundary density
near the labels relative to its mean (enrichment: expected machine boundaries within +-0.25 s of a label per
label, divided by what a uniform density with the same total would put there) and the median distance from a
label boundary to the nearest MAP boundary, and the joint-space speed at the boundaries relative to the mean
speed (the mechanism: the prior should put boundaries at still moments).

Outputs: granularity_report.md (the README tables), granularity_report.json (every number, the profiles'
settings, Poisson lines), granularity_hit_fp.png (hit rate vs FP/s over the Poisson lines).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from actseg.client.readers import load_recording
from actseg.service.calibration import Profile, activities_profile, calibrate
from actseg.service.evaluation import (PosteriorBoundaries, expected_scores, poisson_at_fp, poisson_line,
                                       read_label_file, score_point_sets)
from actseg.service.offline import RenewalSmoother, fit_renewal_table
from actseg.service.offline.table import build_table

TRIALS = ("13_29", "13_30", "13_31", "14_14", "14_20")
DATA = Path("/work/shared/data/cmu/subjects13-14")
LABELS = Path("/work/shared/data/labels/subjects13-14")
OUT = Path(__file__).resolve().parent / "results"
ZERO_VELOCITY_FACTORS = (10.0, 100.0, 1000.0, 10000.0)
PAPER_ZERO_VELOCITY_FACTORS = (10.0, 100.0, 1000.0)
WIDE_WINDOWS = (0.5, 1.0)


def zero_velocity_mechanism() -> list[dict]:
    """The option on a clean case: a 0.7 Hz sinusoid (one channel, 10 s at 30 Hz, noise 0.01), order 3: where do
    boundaries fall relative to the speed? (tests/service/calibration/test_calibration_search.py asserts the same
    numbers.)"""
    from actseg.service.calibration import make_model

    dt = 1 / 30
    t = np.arange(300) * dt
    X = np.sin(2 * np.pi * 0.7 * t + 0.3)[:, None] + np.random.default_rng(0).normal(0, 0.01, (300, 1))
    speed = np.abs(np.cos(2 * np.pi * 0.7 * t + 0.3))
    out = []
    for f in (1.0, 10.0, 100.0, 1000.0):
        res = RenewalSmoother(make_model(1, dt, 3, 0.01, 1e4, None, f), hazard=dt, max_segment_len=120).fit(X)
        p = res.boundary_prob
        out.append({"velocity_prec": f, "expected_boundaries": float(p.sum()),
                    "speed_ratio": float(p @ speed / p.sum() / speed.mean()), "log_evidence": res.log_evidence})
    return out


def load_trial(trial: str, args):
    rec = load_recording(args.data / f"{trial}.amc", channels=args.channels)
    step = max(1, int(round(1 / (rec.dt * args.fps))))
    X, dt = rec.X[::step].astype(float), rec.dt * step
    human = read_label_file(args.labels / f"{trial}.txt").boundary_times
    return rec, X, dt, human[human < X.shape[0] * dt]


def restrict_to(S: np.ndarray, allowed_starts: np.ndarray) -> np.ndarray:
    """The segment table with segments allowed only between consecutive allowed boundaries (merging)."""
    T, Lmax = S.shape
    ok = np.zeros(T + 1, dtype=bool)
    ok[np.asarray(allowed_starts, dtype=int)] = True
    ok[0] = ok[T] = True
    c = np.arange(T)[:, None]
    end = np.minimum(c + np.arange(Lmax)[None, :] + 1, T)
    S = S.copy()
    S[~ok[:T][:, None] | ~ok[end]] = -np.inf
    return S


def score(res, X, dt, human, args) -> dict:
    T = X.shape[0]
    duration = T * dt
    e = expected_scores(PosteriorBoundaries(res, dt), human, duration, args.window, tol=args.tol,
                        max_samples=args.max_samples, rng=args.seed)
    lam, chance = poisson_at_fp(e.fp_per_s, human, T, dt, args.window)
    mp = score_point_sets(np.asarray(res.map_boundaries) * dt, human, duration, args.window)
    p = np.asarray(res.boundary_prob)
    half = int(round(args.window / dt))
    near = [p[max(1, int(round(h / dt)) - half):int(round(h / dt)) + half + 1].sum() for h in human]
    uniform = p.sum() / max(1, T - 1) * (2 * half + 1)
    mb = np.asarray(res.map_boundaries) * dt
    dist = [float(np.min(np.abs(mb - h))) if mb.size else np.inf for h in human]
    # joint-space speed at the boundaries (posterior-weighted) relative to the recording's mean speed: < 1 means
    # boundaries sit at still moments, which is what the zero-velocity prior asks for
    speed = np.zeros(T)
    speed[1:] = np.linalg.norm(np.diff(X, axis=0), axis=1) / dt
    speed[0] = speed[1] if T > 1 else 0.0
    speed_ratio = float((p @ speed) / p.sum() / speed.mean()) if p.sum() > 0 and speed.mean() > 0 else float("nan")
    return {"expected_boundaries": e.mean_machine, "hit_rate": e.hit_rate, "hit_rate_se": e.hit_rate_se,
            "fp_per_s": e.fp_per_s, "fp_per_s_se": e.fp_per_s_se, "n_samples": e.n_samples, "converged": e.converged,
            "chance_hit_rate": chance, "chance_rate": lam, "above_chance": e.hit_rate - chance,
            "map_boundaries": len(res.map_boundaries), "map_hit_rate": mp.hit_rate, "map_fp_per_s": mp.fp_per_s,
            "enrichment": float(np.mean(near) / uniform) if uniform > 0 else float("nan"),
            "median_label_distance_s": float(np.median(dist)), "log_evidence": float(res.log_evidence),
            "boundary_speed_ratio": speed_ratio,
            "n_human": int(len(human)), "duration": duration, "T": T, "dt": dt}


def smooth(prof: Profile, X, dt, table=None):
    m = prof.model(X.shape[1], dt)
    return RenewalSmoother(m, hazard=prof.hazard(dt), max_segment_len=prof.max_segment_len(dt)).fit(X, table=table)


def settings_of(prof: Profile) -> dict:
    return {"order": prof.order, "noise_sd": prof.noise_sd, "coef_var": prof.coef_var, "nu": prof.nu,
            "velocity_prec": prof.velocity_prec, "mean_segment_s": prof.mean_segment_s,
            "max_segment_s": prof.max_segment_s}


def evaluate_trial(trial, args):
    rec, X, dt, human = load_trial(trial, args)
    L = X.shape[1]
    rows = []

    def add(name, prof, res, extra=None):
        r = {"trial": trial, "recipe": name, **score(res, X, dt, human, args), "settings": settings_of(prof),
             **(extra or {})}
        rows.append(r)
        print(f"  {trial} {name:22s} E[#b]={r['expected_boundaries']:6.1f} HR={r['hit_rate']:.3f} "
              f"FP/s={r['fp_per_s']:.3f} chance={r['chance_hit_rate']:.3f} enrich={r['enrichment']:.2f} "
              f"order={prof.order}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    cal = calibrate(X, dt, granularity="movements", analysis_fps=None, refine_orders=2)
    mov = cal.profile
    mov_res = smooth(mov, X, dt)
    add("movements", mov, mov_res, {"calibration_s": cal.seconds, "evaluations": cal.evaluations,
                                    "order_log_evidence": [f.log_evidence for f in cal.fits]})
    cal3 = calibrate(X, dt, granularity="movements", analysis_fps=None, orders=(3,), refine_orders=1)
    add("movements, order 3", cal3.profile, smooth(cal3.profile, X, dt), {"calibration_s": cal3.seconds})
    paper = Profile(order=3, noise_sd=0.05, coef_var=160.0, fps=1 / dt, mean_segment_s=mov.mean_segment_s,
                    max_segment_s=mov.max_segment_s)
    add("paper defaults", paper, smooth(paper, X, dt))
    for f in PAPER_ZERO_VELOCITY_FACTORS:
        pz = Profile(order=3, noise_sd=0.05, coef_var=160.0, velocity_prec=f, fps=1 / dt,
                     mean_segment_s=mov.mean_segment_s, max_segment_s=mov.max_segment_s)
        add(f"paper, zero-velocity x{f:g}", pz, smooth(pz, X, dt))

    act = calibrate(X, dt, granularity="activities", analysis_fps=None).profile
    act_table = build_table(act.model(L, dt), X, act.max_segment_len(dt))
    act_res = fit_renewal_table(act_table, act.hazard(dt))
    wide = {}
    for w in WIDE_WINDOWS:        # activity changes are gradual: are they found, just not within +-0.25 s?
        e = expected_scores(PosteriorBoundaries(act_res, dt), human, X.shape[0] * dt, w, tol=args.tol,
                            max_samples=args.max_samples, rng=args.seed)
        wide[f"{w:g}"] = {"hit_rate": e.hit_rate, "fp_per_s": e.fp_per_s}
    add("activities", act, act_res, {"wider_windows": wide})
    for factor in (0.2, 0.5, 1.5):
        p = activities_profile(X, dt, noise_factor=factor)
        add(f"activities x{factor:g}", p, smooth(p, X, dt))
    merged = fit_renewal_table(restrict_to(act_table, mov_res.map_boundaries), act.hazard(dt))
    add("activities, merged", act, merged)

    for f in ZERO_VELOCITY_FACTORS:
        c = calibrate(X, dt, granularity="movements", analysis_fps=None, orders=(3,), refine_orders=1,
                      velocity_prec=f)
        add(f"zero-velocity x{f:g}", c.profile, smooth(c.profile, X, dt), {"calibration_s": c.seconds})
    line = poisson_line(human, X.shape[0], dt, args.window, rates=np.linspace(0, 3.0, 61))
    print(f"  {trial}: {time.perf_counter() - t0:.0f} s", file=sys.stderr, flush=True)
    return rows, {"trial": trial, **line.to_dict()}


RECIPE_ORDER = ["movements", "movements, order 3", "paper defaults", "activities", "activities x0.2",
                "activities x0.5", "activities x1.5", "activities, merged"] + \
               [f"zero-velocity x{f:g}" for f in ZERO_VELOCITY_FACTORS] + \
               [f"paper, zero-velocity x{f:g}" for f in PAPER_ZERO_VELOCITY_FACTORS]


def _mean(rows, key):
    return float(np.mean([r[key] for r in rows]))


def markdown(rows, args, mechanism=()) -> str:
    recipes = [r for r in RECIPE_ORDER if any(x["recipe"] == r for x in rows)]
    trials = sorted({r["trial"] for r in rows})
    n_h = sum(r["n_human"] for r in rows if r["recipe"] == recipes[0])
    out = [f"Shoulder + elbow angles (8 channels) of CMU subjects 13/14 at {args.fps:g} Hz vs the mocap6 action labels "
           f"({n_h} label boundaries in {len(trials)} trials), exact renewal smoother with each recipe's profile; "
           f"±{args.window:g} s window; posterior expectations (s.e. ≤ {args.tol:g}); chance = Poisson line at the "
           "same FP/s. Means over the trials:", "",
           "| recipe | order | E[#bnd] | hit rate | FP/s | chance HR | HR − chance | MAP HR | MAP FP/s |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name in recipes:
        rs = [r for r in rows if r["recipe"] == name]
        orders = sorted({r["settings"]["order"] for r in rs})
        out.append(f"| {name} | {'/'.join(map(str, orders))} | {_mean(rs, 'expected_boundaries'):.1f} | "
                   f"{_mean(rs, 'hit_rate'):.3f} | {_mean(rs, 'fp_per_s'):.3f} | {_mean(rs, 'chance_hit_rate'):.3f} | "
                   f"{_mean(rs, 'above_chance'):+.3f} | {_mean(rs, 'map_hit_rate'):.3f} | "
                   f"{_mean(rs, 'map_fp_per_s'):.3f} |")
    out += ["", "Per trial (hit rate / FP/s; chance hit rate at that FP/s in brackets):", "",
            "| recipe | " + " | ".join(trials) + " |", "|---|" + "---:|" * len(trials)]
    for name in recipes:
        cells = []
        for t in trials:
            r = next(x for x in rows if x["recipe"] == name and x["trial"] == t)
            cells.append(f"{r['hit_rate']:.2f} / {r['fp_per_s']:.2f} ({r['chance_hit_rate']:.2f})")
        out.append(f"| {name} | " + " | ".join(cells) + " |")
    blocks = [("evidence-calibrated scales (re-calibrated under each F)", "movements, order 3", "zero-velocity x",
               ZERO_VELOCITY_FACTORS),
              ("the paper's defaults (noise_sd 0.05, coef_var 160)", "paper defaults", "paper, zero-velocity x",
               PAPER_ZERO_VELOCITY_FACTORS)]
    header = False
    for title, base, prefix, factors in blocks:
        names = [base] + [f"{prefix}{f:g}" for f in factors]
        names = [z for z in names if z in recipes]
        if len(names) < 2:
            continue
        if not header:
            out += ["", "Zero-velocity prior (order 3; the velocity coefficient's prior precision x F): does it move "
                    "boundaries toward the labelled ones? enrichment = boundary density within ±0.25 s of a label "
                    "relative to its mean; speed ratio = joint-space speed at the boundaries (posterior-weighted) "
                    "relative to the mean speed.", "",
                    "| scales | F | E[#bnd] | hit rate | FP/s | HR − chance | enrichment | median label→MAP [s] "
                    "| speed ratio | log evidence |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
            header = True
        for name in names:
            rs = [r for r in rows if r["recipe"] == name]
            f = "1" if name == base else name[len(prefix):]
            out.append(f"| {title if name == base else ''} | {f} | {_mean(rs, 'expected_boundaries'):.1f} | "
                       f"{_mean(rs, 'hit_rate'):.3f} | {_mean(rs, 'fp_per_s'):.3f} | {_mean(rs, 'above_chance'):+.3f} "
                       f"| {_mean(rs, 'enrichment'):.2f} | {_mean(rs, 'median_label_distance_s'):.3f} | "
                       f"{_mean(rs, 'boundary_speed_ratio'):.2f} | {_mean(rs, 'log_evidence'):.1f} |")
    if mechanism:
        out += ["", "The mechanism on a clean case (a 0.7 Hz sinusoid, one channel, order 3, 10 s at 30 Hz): speed ratio "
                "by F — " + ", ".join(f"F={m['velocity_prec']:g}: {m['speed_ratio']:.2f}" for m in mechanism)
                + " (1 = boundaries anywhere; without the prior cubic segments start where the speed is highest)."]
    acts = [r for r in rows if r["recipe"] == "activities" and "wider_windows" in r]
    if acts:
        cells = []
        for w in WIDE_WINDOWS:
            hr = np.mean([r["wider_windows"][f"{w:g}"]["hit_rate"] for r in acts])
            fp = np.mean([r["wider_windows"][f"{w:g}"]["fp_per_s"] for r in acts])
            cells.append(f"±{w:g} s: hit rate {hr:.3f} at {fp:.3f} FP/s")
        out += ["", f"Activities with wider windows (the label changes are gradual): {'; '.join(cells)} "
                f"(±{args.window:g} s: {_mean(acts, 'hit_rate'):.3f} at {_mean(acts, 'fp_per_s'):.3f})."]
    movs = [r for r in rows if r["recipe"] == "movements"]
    if movs:
        orders = [r["settings"]["order"] for r in movs]
        chosen = ", ".join(f"{r['trial']}: {o}" for r, o in zip(movs, orders))
        out += ["", f"Order chosen by evidence (movements): {chosen}; "
                f"calibration {np.mean([r['calibration_s'] for r in movs]):.1f} s per trial on average "
                f"({np.mean([r['evaluations'] for r in movs]):.0f} evidence evaluations)."]
    return "\n".join(out)


def figure(rows, lines, path):
    from actseg.client.plotting import plot_hit_fp

    shown = ["movements", "movements, order 3", "paper defaults", "activities", "activities, merged",
             "zero-velocity x100"]
    points = []
    for name in shown:
        rs = [r for r in rows if r["recipe"] == name]
        if not rs:
            continue
        points += [{"fp_per_s": r["fp_per_s"], "hit_rate": r["hit_rate"], "group": name, "ms": 3} for r in rs]
        points.append({"fp_per_s": _mean(rs, "fp_per_s"), "hit_rate": _mean(rs, "hit_rate"), "group": name,
                       "marker": "D", "ms": 8})
    lines = [{"fp_per_s": np.asarray(ln["fp_per_s"]), "hit_rate": np.asarray(ln["hit_rate"]),
              "rates": np.asarray(ln["rates"])} for ln in lines]
    plot_hit_fp(points, lines, out=path, width=6.0, height=4.2, xmax=3.0, annotate=False,
                title="CMU 13/14 arms vs action labels: granularity (small: trials; ◆: mean)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--labels", type=Path, default=LABELS)
    p.add_argument("--trials", nargs="+", default=list(TRIALS))
    p.add_argument("--channels", default="arms")
    p.add_argument("--fps", type=float, default=30.0, help="analysis rate (120 Hz decimated; default 30)")
    p.add_argument("--window", type=float, default=0.25)
    p.add_argument("--tol", type=float, default=1e-3)
    p.add_argument("--max-samples", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", type=Path, default=OUT)
    args = p.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows, lines = [], []
    for trial in args.trials:
        r, ln = evaluate_trial(trial, args)
        rows += r
        lines.append(ln)
    mechanism = zero_velocity_mechanism()
    md = markdown(rows, args, mechanism)
    (args.out_dir / "granularity_report.md").write_text(md + "\n")
    (args.out_dir / "granularity_report.json").write_text(
        json.dumps({"rows": rows, "poisson_lines": lines, "zero_velocity_mechanism": mechanism,
                    "args": {k: str(v) for k, v in vars(args).items()}},
                   indent=1))
    figure(rows, lines, args.out_dir / "granularity_hit_fp.png")
    print(md)
    print(f"\nwrote {args.out_dir}/granularity_report.md, .json, granularity_hit_fp.png "
          f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
