"""`actseg plot`: PNG figures of segmentations and of the human comparison (matplotlib, an optional extra).

  actseg plot segmentation INPUT --json SEG --out fig.png [--human HUMAN] [--start S --end S]
      joint-angle traces (degrees) with the fitted piecewise polynomial (SEG's "trajectory" from
      `actseg segment --trajectory`, else the posterior-mean fit of SEG's MAP segmentation), the machine's
      boundary density beneath, and the human segmentation: label/CSV boundaries with their +-window hit
      zones, or, for key presses, the human segmentation density with its +-1 s.d. band (paper Fig. 1C).
      A segmentation at an analysis rate (a profile or a calibration: SEG's "decimation" k, block means of k
      input frames at SEG's dt) is drawn over the input's own frames, on the input's time base.
  actseg plot hit-fp EVAL.json [EVAL.json ...] --out roc.png      (alias: roc)
      hit rate against false positives per second for `actseg eval --json` reports, over the Poisson line of
      no discrimination (paper Fig. 4).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _map_fit(seg: dict, X: np.ndarray) -> np.ndarray:
    """Posterior-mean piecewise fit on the MAP segmentation (the offline trajectory code, all mass on the MAP)."""
    from actseg.service import model_from_dict
    from actseg.service.offline.trajectory import predictive_trajectory_from_segments

    T = X.shape[0]
    edges = np.concatenate([[0], np.asarray(seg["map_boundaries"], dtype=np.int64), [T]])
    edges = np.unique(edges)
    lengths = np.diff(edges)
    logpost = np.full((T, int(lengths.max())), -np.inf)
    logpost[edges[:-1], lengths - 1] = 0.0
    return predictive_trajectory_from_segments(model_from_dict(seg["model"]), X, logpost)


def analysis_decimation(seg: dict, T: int, dt: float, input_name, json_name) -> int:
    """The decimation k that maps the input (T frames at dt) to the segmentation's frames: SEG's own
    "decimation" (written by `segment` with a profile or a calibration: block means of k frames, at dt * k),
    else 1 or, for output without the field, the integer ratio of the two frame intervals. Raises ValueError
    when SEG was not computed from this input (T frames at dt, decimated by k, give ceil(T / k) frames at
    dt * k)."""
    seg_T, seg_dt = int(seg["T"]), float(seg["dt"])
    k = seg.get("decimation")
    if k is None:
        ratio = seg_dt / dt
        k = int(round(ratio)) if round(ratio) >= 1 and abs(ratio - round(ratio)) <= 1e-6 * ratio else 1
    k = int(k)
    expected_T = -(-T // k)
    if k < 1 or expected_T != seg_T or abs(dt * k - seg_dt) > 1e-9 * seg_dt:
        at = f", decimated by {k} to {expected_T} frames at dt={dt * k:g} s," if k > 1 else ""
        raise ValueError(f"{input_name} has {T} frames at dt={dt:g} s{at} but {json_name} was computed for "
                         f"T={seg_T} at dt={seg_dt:g} s" + (f" (decimation {seg['decimation']})"
                                                            if "decimation" in seg else "")
                         + " (same input, --channels and --fps?)")
    return k


def run_segmentation(args) -> int:
    from actseg.client.plotting import PlottingUnavailable, plot_segmentation
    from actseg.client.readers import load_recording
    from actseg.service.online.decimation import block_means
    from actseg.service.evaluation import HumanSegmentation, KeyPresses, LabelAnnotation, load_human

    try:
        seg = json.loads(Path(args.json).read_text())
        channels = args.channels if args.channels is not None else seg.get("channels")
        from actseg.client.cli.reading_options import reading_kwargs
        rec = load_recording(args.input, channels=channels, fps=args.fps, **reading_kwargs(args, "actseg plot"))
        X, dt = rec.X, rec.dt
        k = analysis_decimation(seg, X.shape[0], dt, args.input, args.json)
        Xa = X if k == 1 else block_means(X, k)      # the frames the segmentation was computed on
        if "trajectory" in seg:
            traj, traj_label = np.asarray(seg["trajectory"], dtype=float), "posterior predictive"
        elif "model" in seg and seg.get("model", {}).get("model") != "bernoulli_beta":
            traj, traj_label = _map_fit(seg, Xa), "MAP-segmentation fit"
        else:
            traj, traj_label = None, None
        kwargs = {}
        if args.human:
            human = load_human(args.human, fmt=args.human_format)
            if isinstance(human, KeyPresses):
                dt_h = 1.0 / args.human_fps
                hs = HumanSegmentation.fit(human, dt_h, int(round(X.shape[0] * dt / dt_h)),
                                           threshold=args.threshold or None)
                kwargs.update(human=hs, human_boundary_density=hs.boundary_density(2000, rng=0))
            else:
                kwargs["human_times"] = human.boundary_times if isinstance(human, LabelAnnotation) else human
        title = args.title if args.title is not None else _default_title(seg, rec)
        plot_segmentation(X, dt, rec.channels, seg["boundary_prob"], map_boundaries=seg.get("map_boundaries"),
                          trajectory=traj, trajectory_label=traj_label or "", window=args.window,
                          start=args.start, end=args.end, title=title, degrees=not args.show_radians, out=args.out,
                          width=args.width, decimation=k, **kwargs)
    except PlottingUnavailable as e:
        print(f"actseg plot: {e}", file=sys.stderr)
        return 3
    except (ValueError, OSError, KeyError) as e:
        print(f"actseg plot: {e}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}")
    return 0


def _default_title(seg: dict, rec) -> str:
    model = seg.get("model", {})
    bits = [Path(rec.source).name]
    if "order" in model:
        bits.append(f"order {model['order']}")
    bits.append(seg.get("method", "binning"))
    return ", ".join(bits)


def run_hit_fp(args) -> int:
    from actseg.client.plotting import PlottingUnavailable, plot_hit_fp

    points, lines = [], []
    try:
        labels = args.labels or [Path(p).stem for p in args.reports]
        if len(labels) != len(args.reports):
            raise ValueError(f"{len(labels)} --labels for {len(args.reports)} reports")
        for path, label in zip(args.reports, labels):
            rep = json.loads(Path(path).read_text())
            for key in ("point", "density"):
                if key in rep:
                    row = rep[key]
                    points.append({"fp_per_s": row["fp_per_s"], "hit_rate": row["hit_rate"],
                                   "fp_per_s_se": row["fp_per_s_se"] or None,
                                   "hit_rate_se": row["hit_rate_se"] or None, "label": label,
                                   "group": row["label"], "marker": "o" if key == "density" else "s"})
            ln = rep["poisson_line"]
            lines.append({"fp_per_s": np.asarray(ln["fp_per_s"]), "hit_rate": np.asarray(ln["hit_rate"]),
                          "rates": np.asarray(ln["rates"])})
        plot_hit_fp(points, lines, title=args.title, out=args.out, xmax=args.xmax)
    except PlottingUnavailable as e:
        print(f"actseg plot: {e}", file=sys.stderr)
        return 3
    except (ValueError, OSError, KeyError) as e:
        print(f"actseg plot: {e}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("plot", help="PNG figures: segmentation over the traces, hit rate vs FP/s",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="figure", metavar="FIGURE")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])

    s = sub.add_parser("segmentation", help="traces, fitted trajectory, boundary densities",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("input", metavar="INPUT", help="the recording that was segmented (.npz, .amc, .bvh, ...)")
    s.add_argument("--json", required=True, metavar="SEG", help="`actseg segment --json` output for INPUT")
    s.add_argument("--out", required=True, help="PNG file to write")
    s.add_argument("--human", default=None, help="label file, CSV of times, or key-press JSON")
    s.add_argument("--human-format", choices=("auto", "labels", "times", "keypress"), default="auto")
    s.add_argument("--threshold", type=float, default=2.0, help="key presses: burst threshold, events/s")
    s.add_argument("--human-fps", type=float, default=30.0, help="key presses: grid of the human binning (Hz)")
    s.add_argument("--window", type=float, default=0.25, help="hit window ± s shown around human boundaries")
    s.add_argument("--channels", default=None, help="channel selection (default: the channels SEG names)")
    s.add_argument("--fps", type=float, default=None, help="frame rate override, as given to segment")
    s.add_argument("--start", type=float, default=None, help="first second shown")
    s.add_argument("--end", type=float, default=None, help="last second shown")
    s.add_argument("--show-radians", action="store_true", help="draw angles in radians (default degrees)")
    from actseg.client.cli.reading_options import add_reading_options
    add_reading_options(s.add_argument_group("reading INPUT (as given to segment)"))
    s.add_argument("--title", default=None)
    s.add_argument("--width", type=float, default=7.0, help="figure width in inches (default 7)")
    s.set_defaults(func=run_segmentation)

    r = sub.add_parser("hit-fp", aliases=["roc"], help="hit rate vs false positives/s with the Poisson line",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("reports", nargs="+", metavar="EVAL", help="`actseg eval --json` reports")
    r.add_argument("--out", required=True, help="PNG file to write")
    r.add_argument("--labels", nargs="+", default=None, help="one label per report (default: file names)")
    r.add_argument("--title", default=None)
    r.add_argument("--xmax", type=float, default=None, help="right end of the FP/s axis")
    r.set_defaults(func=run_hit_fp)
