"""`actseg calibrate INPUT --out PROFILE.toml`: choose the prior scales from the recording itself.

movements (default) type-II maximum likelihood: the noise scale of every channel, the coefficient variance and the
           polynomial order (0..4) that maximise the exact log evidence of the renewal prior (the prior the online
           service runs; the renewal smoother computes it banded, in O(T * Lmax)). A coarse log grid per order,
           then L-BFGS-B on the log scales of the two best orders, at most ~150 evaluations each.
activities a segment is a distribution of postures: order 0, each channel's noise scale = its s.d. over the
           recording, 5 s mean segments (a recipe measured on the CMU labels, not a fit; see
           bench/results/granularity_report.md).

The recording is first decimated to --analysis-fps (default 30 Hz; 0 keeps its rate): the evidence-optimal
noise scale is per frame and depends on the rate, so the profile records its rate and `segment`/`replay
--profile` decimate an input at an integer multiple of it. The printed evidence surface (and the profile's
[evidence] table, and --json) show how peaked the choice is.

    actseg calibrate 14_14.amc --channels arms --out 14_14.toml
    actseg segment 14_14.amc --channels arms --profile 14_14.toml --json seg.json
"""
from __future__ import annotations

import argparse
import json
import math
import sys


def _console(stderr: bool = False):
    from rich.console import Console

    console = Console(stderr=stderr)
    if not console.is_terminal:
        console = Console(stderr=stderr, width=120)
    return console


def _sd_text(sd) -> str:
    sd = [float(v) for v in sd]
    if max(sd) <= min(sd) * 1.0001:
        return f"{sd[0]:.4g}"
    return f"{min(sd):.4g}..{max(sd):.4g}"


def print_calibration(res, console=None) -> None:
    """Rich tables: the per-order optima and the coarse evidence grid of the chosen order."""
    from rich import box
    from rich.table import Table

    from actseg.service.calibration import summary_rows

    console = console or _console()
    prof = res.profile
    if prof.provenance.get("rate_note"):     # no physical rate: the seconds below are units of 30 frames
        console.print(f"note: {prof.provenance['rate_note']}; below, 1 s = {1 / res.dt:.4g} frames")
    console.print(f"[bold]calibration[/bold] ({prof.granularity}): {res.T} frames at {1 / res.dt:.4g} Hz"
                  + (f" (decimated by {res.decimation})" if res.decimation > 1 else "")
                  + f", {res.evaluations} evidence evaluations in {res.seconds:.1f} s")
    if prof.granularity == "movements":
        console.print("log evidence by order (renewal prior, nats; * = chosen):")
        t = Table(box=box.SIMPLE_HEAD, pad_edge=False)
        for col in ("order", "log evidence", "grid best", "noise_sd [rad]", "coef_var", "refined", "evals"):
            t.add_column(col, justify="right", no_wrap=True)
        for r in summary_rows(res):
            mark = " *" if r["best"] else ""
            t.add_row(f"{r['order']}{mark}", f"{r['log_evidence']:.1f}", f"{r['grid_log_evidence']:.1f}",
                      _sd_text(r["noise_sd"]), f"{r['coef_var']:.3g}", "yes" if r["refined"] else "-",
                      str(r["evaluations"]))
        console.print(t)
        g = res.surface
        a = g["orders"].index(prof.order)
        console.print(f"evidence grid, order {prof.order}: rows noise_sd (all channels), columns coef_var; "
                      "nats relative to the grid's best:")
        t = Table(box=box.SIMPLE_HEAD, pad_edge=False)
        t.add_column("noise_sd", justify="right")
        for cv in g["coef_var_grid"]:
            t.add_column(f"{cv:.0e}", justify="right")
        grid = g["log_evidence"][a]
        top = max(max(row) for row in grid)
        for sd, row in zip(g["noise_grid"], grid):
            t.add_row(f"{sd:.4g}", *[("[bold]0[/bold]" if v == top else f"{v - top:.0f}") if math.isfinite(v)
                                     else "-inf" for v in row])
        console.print(t)
    else:
        g = res.surface
        console.print("activity recipe (not a fit): log evidence by noise factor, noise_sd = factor x channel s.d.:")
        t = Table(box=box.SIMPLE_HEAD, pad_edge=False)
        t.add_column("factor", justify="right")
        t.add_column("log evidence", justify="right")
        for f, v in zip(g["noise_factors"], g["log_evidence"]):
            t.add_row(f"{f:g}", f"{v:.1f}")
        console.print(t)
    sd = prof.noise_sd if isinstance(prof.noise_sd, list) else [prof.noise_sd]
    band = res.extra.get("band")
    if band:
        grown = f", grown from {band['start_frames']}" if band["frames"] > band["start_frames"] else ""
        text = f"evidence band: segments up to {band['frames']} frames ({band['s']:.4g} s; {band['chosen_by']}{grown})"
        if "expected_segments_at_cap" in band:
            text += (f"; at the chosen settings the posterior expects {band['expected_segments_at_cap']:.2g} "
                     "segments of that length")
        if band.get("reached"):
            text += f" [bold yellow]- reached at order(s) {band['orders_at_cap']}[/bold yellow]"
        console.print(text)
    console.print(f"profile: order {prof.order}, noise_sd {', '.join(f'{v:.4g}' for v in sd)}, "
                  f"coef_var {prof.coef_var:.4g}, mean segment {prof.mean_segment_s:g} s, "
                  f"max segment {prof.max_segment_s:g} s, at {prof.fps:.4g} Hz")


def calibration_options(p, *, include_granularity: bool = True) -> None:
    """The calibration options shared by `calibrate` and `segment --auto`."""
    g = p.add_argument_group("calibration")
    if include_granularity:
        g.add_argument("--granularity", choices=("movements", "activities"), default="movements",
                       help="movements: the paper's level, scales by evidence (default); activities: one segment "
                            "per activity (order 0, data-scaled covariance, 5 s mean)")
    g.add_argument("--analysis-fps", type=float, default=30.0, metavar="F",
                   help="calibrate (and later segment) at about this rate, decimating the input (default 30; "
                        "0: the input's rate)")
    g.add_argument("--orders", type=int, nargs="+", default=None, metavar="K",
                   help="candidate polynomial orders, chosen by evidence (default 0 1 2 3 4; segment --order K: K)")
    g.add_argument("--fit-hazard", action="store_true",
                   help="also choose the hazard (mean segment duration) by evidence (default: 1 s mean)")
    g.add_argument("--velocity-prec", type=float, default=None, metavar="F",
                   help="zero-velocity prior: multiply the velocity coefficient's prior precision by F (default 1: "
                        "the paper's prior; with --profile: the profile's)")
    g.add_argument("--refine-evals", type=int, default=150, metavar="N",
                   help="evidence evaluations allowed to the local refinement of each of the two best orders "
                        "(default 150; 0: the coarse grid only)")
    g.add_argument("--max-seconds", type=float, default=None, metavar="S",
                   help="calibrate on the first S seconds only (frames at dt = 1; default: all)")


def run_calibration(args, X, dt, channels, source, stage=lambda text: None, unit_scale: float = 1.0):
    """Calibrate X at the model's frame interval dt; ``unit_scale``: model seconds per unit of the data's own
    time (--max-seconds), 1 unless the recording has no physical rate (segment.analysis_clock)."""
    from actseg.service.calibration import calibrate
    from actseg.service.calibration.search import DEFAULT_ORDERS

    orders = args.orders
    if orders is None:
        order = getattr(args, "order", None)       # segment --order K: calibrate order K only
        orders = DEFAULT_ORDERS if order is None else (order,)
    max_seconds = None if args.max_seconds is None else args.max_seconds * unit_scale
    band = getattr(args, "max_segment_s", None)
    extra = {} if band is None or args.granularity != "movements" else {"max_segment_s": band * unit_scale}
    return calibrate(X, dt, granularity=args.granularity, analysis_fps=args.analysis_fps or None, **extra,
                     max_seconds=max_seconds, orders=tuple(orders), fit_hazard=args.fit_hazard,
                     refine_orders=2 if args.refine_evals > 0 else 0, max_refine_evals=max(1, args.refine_evals),
                     velocity_prec=1.0 if args.velocity_prec is None else args.velocity_prec, channels=list(channels), source=source, progress=stage)


def run(args) -> int:
    from actseg.client.readers import load_recording
    from actseg.service.calibration import ProfileError

    try:
        from actseg.client.cli.reading_options import reading_kwargs
        rec = load_recording(args.input, channels=args.channels, fps=args.fps, asf=args.asf,
                             **reading_kwargs(args, "actseg calibrate"))
    except (ValueError, OSError) as e:
        print(f"actseg calibrate: {e}", file=sys.stderr)
        return 1
    if rec.X.shape[0] < 2 or rec.X.shape[1] < 1:
        print(f"actseg calibrate: {args.input}: too few frames or no channels", file=sys.stderr)
        return 1
    from actseg.client.cli.commands.segment import _progress, _Stages, analysis_clock
    from actseg.client.cli.observed import check_observed, coverage
    from actseg.service.online.decimation import block_means, decimation_for

    dt, clock_note = analysis_clock(rec.dt)
    k = decimation_for(dt, args.analysis_fps or None)
    cov_input = coverage(rec.X)
    try:
        check_observed(str(args.input), cov_input, coverage(block_means(rec.X, k)) if k > 1 else cov_input,
                       rec.channels, k, args.min_observed)
    except ValueError as e:
        print(f"actseg calibrate: {e}", file=sys.stderr)
        return 1
    if clock_note and not args.quiet:
        print(f"actseg calibrate: note: {clock_note}", file=sys.stderr)
    try:
        with _progress(args.quiet) as progress:
            res = run_calibration(args, rec.X, dt, rec.channels, str(args.input), _Stages(progress),
                                  unit_scale=dt / rec.dt)
        if clock_note:
            res.profile.provenance["rate_note"] = clock_note
        band = res.extra.get("band") or {}
        if band.get("reached"):     # even with --quiet
            print(f"actseg calibrate: warning: the evidence band ({band['frames']} frames, {band['s']:.4g} s) is "
                  f"reached at order(s) {band['orders_at_cap']} ({band['chosen_by']}); raise --max-segment-s",
                  file=sys.stderr)
        if res.profile.granularity == "movements":     # a noise scale at the search's limit: data far from radians
            from actseg.client.cli.observed import calibration_edge_hint
            from actseg.service.calibration.search import LOG_SD_BOUNDS
            hint = calibration_edge_hint(res.profile.noise_sd_for(len(rec.channels)), rec.channels,
                                         tuple(math.exp(b) for b in LOG_SD_BOUNDS))
            if hint:   # even with --quiet, like the band warning
                print(f"actseg calibrate: warning: {hint}", file=sys.stderr)
        if args.name:
            res.profile.name = args.name
        res.profile.save(args.out)
    except (ValueError, ProfileError, OSError) as e:
        print(f"actseg calibrate: {e}", file=sys.stderr)
        return 1
    if args.json:
        from actseg.service.calibration.profile import profile_dict

        with open(args.json, "w") as f:
            json.dump(_json_safe({"profile": profile_dict(res.profile), "fits": [x.to_dict() for x in res.fits],
                                  "surface": res.surface, "evaluations": res.evaluations, "seconds": res.seconds,
                                  "T": res.T, "dt": res.dt, "decimation": res.decimation}), f, allow_nan=False)
    if not args.quiet:
        print_calibration(res)
        print(f"wrote {args.out}" + (f" and {args.json}" if args.json else ""))
    return 0


def _json_safe(obj):
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):
        return _json_safe(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="choose the model's prior scales by evidence; write a profile",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="INPUT", help="capture file (.npz with X and dt, .amc, .bvh, .c3d, .csv)")
    p.add_argument("--out", metavar="PROFILE.toml", required=True, help="write the profile here")
    p.add_argument("--json", metavar="OUT", default=None, help="also write the profile, fits and surface as JSON")
    p.add_argument("--name", default=None, help="profile name (default: the output file's name)")
    g = p.add_argument_group("input")
    g.add_argument("--channels", metavar="SPEC", default=None,
                   help="channel selection: names, globs or presets (shoulders, elbows, arms, hips, knees, legs)")
    g.add_argument("--fps", type=float, default=None, help="frame rate override (AMC default: 120)")
    g.add_argument("--asf", default=None, help="ASF skeleton for an AMC file (default: found beside it)")
    from actseg.client.cli.observed import MIN_OBSERVED, min_observed_type
    g.add_argument("--min-observed", type=min_observed_type, default=MIN_OBSERVED, metavar="F",
                   help=f"refuse a recording in which fewer than this fraction of the analysed frames have every "
                        f"channel observed (default {MIN_OBSERVED:g}; no observed frame is always refused)")
    from actseg.client.cli.reading_options import add_reading_options
    add_reading_options(g)
    calibration_options(p)
    p.add_argument("--max-segment-s", type=float, default=None, metavar="X",
                   help="movements: band the evidence at segments of at most X seconds (frames at dt = 1), fixed "
                        "(default: from the prior's tail, doubled while the fit reaches it)")
    p.add_argument("--quiet", action="store_true", help="no progress display and no tables")
    p.set_defaults(func=run)
