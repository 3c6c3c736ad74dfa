"""Real-data check: Bayesian binning of CMU exercise routines vs the human action labels, orders 0..4.

    .venv/bin/python bench/real_data_report.py            # ~1 min on 2 cores; writes bench/results/real_data_*

Outputs: real_data_report.md (the README table), real_data_report.json (every number, Poisson lines),
real_data_hit_fp.png (hit rate vs FP/s, Poisson lines; paper Fig. 4 style) and real_data_segmentation.png
(one trial's traces, posterior predictive trajectory, boundary density and label boundaries; paper Fig. 3 style).

For each trial of /work/shared/data/cmu/subjects13-14/ (13_29, 13_30, 13_31, 14_14, 14_20) we read the shoulder
and elbow angles (channel preset "arms": rhumerus rx ry rz, rradius rx, and the left ones; 8 channels, radians),
keep every 4th frame (120 Hz -> 30 Hz, for speed; a decimation, the angles are smooth at that rate), and run
the exact Bayesian binning of Endres et al. (2011) with GaussWishartPoly of polynomial order 0..4 (engine
defaults: coef_var 160, noise_sd 0.05 rad, nu = L + 2) and M_max = 200, no maximum segment length (exact).
Human boundaries: where the mocap6 action label changes (labels/subjects13-14/<trial>.txt, 0.1 s blocks).
Scores: the paper's measure with a +-0.25 s window, expected over exact posterior samples of the machine
segmentation until both standard errors are <= 1e-3 (cap 200000 samples), and for the MAP segmentation.
Chance: the exact Poisson line of no discrimination of each trial (frame-grid Poisson process), read at the
machine's FP/s. NB the labels are action-level (5 changes per ~40 s trial, one exercise holds many movement
repetitions), much coarser than the movement-level human segmentations of the paper, so FP/s here counts
movement boundaries inside an exercise as false positives.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from actseg.client.readers import load_recording
from actseg.service import GaussWishartPoly
from actseg.service.evaluation import (PosteriorBoundaries, expected_scores, poisson_at_fp, poisson_line,
                                       read_label_file, score_point_sets)
from actseg.service.offline import BayesianBinning

TRIALS = ("13_29", "13_30", "13_31", "14_14", "14_20")
DATA = Path("/work/shared/data/cmu/subjects13-14")
LABELS = Path("/work/shared/data/labels/subjects13-14")
OUT = Path(__file__).resolve().parent / "results"


def evaluate_trial(trial: str, orders, args) -> tuple[list[dict], dict]:
    rec = load_recording(args.data / f"{trial}.amc", channels=args.channels)
    step = int(round(1 / (rec.dt * args.fps)))
    X, dt = rec.X[::step], rec.dt * step
    T = X.shape[0]
    duration = T * dt
    human = read_label_file(args.labels / f"{trial}.txt").boundary_times
    human = human[human < duration]
    line = poisson_line(human, T, dt, args.window, rates=np.linspace(0, 3.0, 61))
    rows = []
    for order in orders:
        t0 = time.perf_counter()
        model = GaussWishartPoly(dims=X.shape[1], order=order, dt=dt)
        res = BayesianBinning(model, max_boundaries=args.max_boundaries, max_segment_len=None).fit(X)
        fit_s = time.perf_counter() - t0
        e = expected_scores(PosteriorBoundaries(res, dt), human, duration, args.window, tol=args.tol,
                            max_samples=args.max_samples, rng=args.seed)
        m = score_point_sets(np.asarray(res.map_boundaries) * dt, human, duration, args.window)
        if trial == args.figure_trial and order == args.figure_order:
            segmentation_figure(rec, X, dt, res, human, order, args)
        lam, chance = poisson_at_fp(e.fp_per_s, human, T, dt, args.window)
        rows.append({"trial": trial, "order": order, "T": T, "dt": dt, "duration": duration,
                     "n_human": int(human.size), "expected_boundaries": e.mean_machine,
                     "p_M_at_max": float(res.posterior_M[-1]), "hit_rate": e.hit_rate, "hit_rate_se": e.hit_rate_se,
                     "fp_per_s": e.fp_per_s, "fp_per_s_se": e.fp_per_s_se, "n_samples": e.n_samples,
                     "converged": e.converged, "chance_hit_rate": chance, "chance_rate": lam,
                     "above_chance": e.hit_rate - chance, "map_boundaries": len(res.map_boundaries),
                     "map_hit_rate": m.hit_rate, "map_fp_per_s": m.fp_per_s, "fit_s": fit_s,
                     "eval_s": time.perf_counter() - t0 - fit_s})
        print(f"  {trial} order {order}: E[#b]={e.mean_machine:6.1f} HR={e.hit_rate:.3f}±{e.hit_rate_se:.4f} "
              f"FP/s={e.fp_per_s:.3f}±{e.fp_per_s_se:.4f} chance={chance:.3f} n={e.n_samples} "
              f"({fit_s:.1f}+{rows[-1]['eval_s']:.1f} s)", file=sys.stderr)
    return rows, {"trial": trial, **line.to_dict()}


def segmentation_figure(rec, X, dt, res, human, order, args):
    from actseg.client.plotting import plot_segmentation

    path = args.out_dir / "real_data_segmentation.png"
    plot_segmentation(X, dt, rec.channels, res.boundary_prob, map_boundaries=res.map_boundaries,
                      trajectory=res.predictive_trajectory(X), human_times=human, window=args.window,
                      start=0.0, end=args.figure_seconds, out=path,
                      title=f"CMU {args.figure_trial} arms, order {order} binning ({1 / dt:g} Hz) vs action labels")
    print(f"  wrote {path}", file=sys.stderr)


def markdown(rows: list[dict], args) -> str:
    out = [f"Shoulder + elbow angles (8 channels) of CMU subjects 13/14 at {args.fps:g} Hz, exact Bayesian binning "
           f"(M_max {args.max_boundaries}), vs the mocap6 action labels; ±{args.window:g} s window; posterior "
           f"expectations (s.e. ≤ {args.tol:g}); chance = Poisson line at the same FP/s.", "",
           "| trial | order | E[#bnd] | hit rate | FP/s | chance HR | HR − chance | MAP HR | MAP FP/s |",
           "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        cap = "" if r["converged"] else " (cap)"
        out.append(f"| {r['trial']} | {r['order']} | {r['expected_boundaries']:.1f} | {r['hit_rate']:.3f}{cap} | "
                   f"{r['fp_per_s']:.3f} | {r['chance_hit_rate']:.3f} | {r['above_chance']:+.3f} | "
                   f"{r['map_hit_rate']:.3f} | {r['map_fp_per_s']:.3f} |")
    out += ["", "Mean over the trials:", "",
            "| order | E[#bnd] | hit rate | FP/s | chance HR | HR − chance |", "|---:|---:|---:|---:|---:|---:|"]
    for order in sorted({r["order"] for r in rows}):
        rs = [r for r in rows if r["order"] == order]
        mean = {k: float(np.mean([r[k] for r in rs]))
                for k in ("expected_boundaries", "hit_rate", "fp_per_s", "chance_hit_rate", "above_chance")}
        out.append(f"| {order} | {mean['expected_boundaries']:.1f} | {mean['hit_rate']:.3f} | {mean['fp_per_s']:.3f} "
                   f"| {mean['chance_hit_rate']:.3f} | {mean['above_chance']:+.3f} |")
    n_h = sum(r["n_human"] for r in rows if r["order"] == rows[0]["order"])
    out += ["", f"({n_h} human boundaries in {len({r['trial'] for r in rows})} trials; "
                f"{max(r['n_samples'] for r in rows)} posterior samples at most.)"]
    return "\n".join(out)


def figure(rows, lines, path, args):
    from actseg.client.plotting import plot_hit_fp

    points = [{"fp_per_s": r["fp_per_s"], "hit_rate": r["hit_rate"], "group": f"order {r['order']}",
               "ms": 4} for r in rows]
    for order in sorted({r["order"] for r in rows}):
        rs = [r for r in rows if r["order"] == order]
        points.append({"fp_per_s": np.mean([r["fp_per_s"] for r in rs]),
                       "hit_rate": np.mean([r["hit_rate"] for r in rs]), "group": f"order {order}",
                       "label": f"{order}", "marker": "D", "ms": 8})
    lines = [{"fp_per_s": np.asarray(ln["fp_per_s"]), "hit_rate": np.asarray(ln["hit_rate"]),
              "rates": np.asarray(ln["rates"])} for ln in lines]
    plot_hit_fp(points, lines, out=path, width=5.0, height=3.8, xmax=3.0,
                title="CMU 13/14 arms vs action labels (small: trials; ◆: mean)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--labels", type=Path, default=LABELS)
    p.add_argument("--trials", nargs="+", default=list(TRIALS))
    p.add_argument("--orders", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    p.add_argument("--channels", default="arms")
    p.add_argument("--fps", type=float, default=30.0, help="analysis rate (120 Hz decimated; default 30)")
    p.add_argument("--window", type=float, default=0.25)
    p.add_argument("--max-boundaries", type=int, default=200)
    p.add_argument("--tol", type=float, default=1e-3)
    p.add_argument("--max-samples", type=int, default=200_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out-dir", type=Path, default=OUT)
    p.add_argument("--figure-trial", default="14_14", help="trial drawn in real_data_segmentation.png")
    p.add_argument("--figure-order", type=int, default=3)
    p.add_argument("--figure-seconds", type=float, default=20.0)
    args = p.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    rows, lines = [], []
    t0 = time.perf_counter()
    for trial in args.trials:
        r, ln = evaluate_trial(trial, args.orders, args)
        rows += r
        lines.append(ln)
    md = markdown(rows, args)
    (args.out_dir / "real_data_report.md").write_text(md + "\n")
    (args.out_dir / "real_data_report.json").write_text(json.dumps({"rows": rows, "poisson_lines": lines}, indent=1))
    figure(rows, lines, args.out_dir / "real_data_hit_fp.png", args)
    print(md)
    print(f"\nwrote {args.out_dir}/real_data_report.md, .json, real_data_hit_fp.png, real_data_segmentation.png "
          f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
