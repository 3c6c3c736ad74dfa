"""`actseg segment INPUT --json OUT`: exact offline segmentation of a recorded session.

Two methods over the same observation models as the online engine:
  binning  (default) Endres et al. (2011)'s Bayesian binning: M boundaries uniform on 0..M_max, placements
           equally likely; gives P(M | D), the boundary density, the MAP segmentation for the MAP M.
  renewal  the online engine's constant-hazard prior, smoothed forward-backward (what the online filter's
           boundary probabilities converge to as the lag grows).
A maximum segment length (--max-segment-s, default 2 s) bands the computation to O(M_max * T * Lmax): a 40 s
recording at 120 Hz with 8 channels takes a few seconds.

Settings without hand tuning (see `actseg calibrate`):
  --profile FILE|NAME  use a calibrated profile (order, noise_sd per channel, coef_var, hazard, max segment); the
                       input is decimated to the profile's rate when it is an integer multiple of it
  --auto               calibrate on this recording first (type-II maximum likelihood), then segment
  --granularity LEVEL  movements | activities: the level of detail; implies --auto unless --profile is given
With a profile the method defaults to renewal (the prior the profile was calibrated under); options given
explicitly (--order, --noise-sd, --hazard, ...) override the profile's values.
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

DEFAULT_MAX_SEGMENT_S = 2.0
DEFAULT_MAX_BOUNDARIES = 100


def _finite_or_none(values):
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=float)]


DEFAULTS = {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "hazard": 1 / 120, "max_segment_s": DEFAULT_MAX_SEGMENT_S,
            "method": "binning"}


def _build_model(args, dims: int, dt: float, profile=None):
    from actseg.service import BernoulliBeta
    from actseg.service.calibration import make_model

    if args.model == "bernoulli-beta":
        return BernoulliBeta(dims=dims, gamma=args.gamma, delta=args.delta)
    if profile is not None:   # the profile's settings, each overridden by an option given explicitly
        noise = profile.noise_sd_for(dims) if args.noise_sd is None else args.noise_sd
        return make_model(dims, dt, profile.order if args.order is None else args.order, noise,
                          profile.coef_var if args.coef_var is None else args.coef_var,
                          profile.nu if args.nu is None else args.nu,
                          profile.velocity_prec if args.velocity_prec is None else args.velocity_prec)
    return make_model(dims, dt, _given(args.order, "order"), _given(args.noise_sd, "noise_sd"),
                      _given(args.coef_var, "coef_var"), args.nu,
                      1.0 if args.velocity_prec is None else args.velocity_prec)


def _given(value, name):
    return DEFAULTS[name] if value is None else value


def _progress(quiet: bool):
    """A rich spinner with the current stage and elapsed time on stderr (nothing when --quiet or when stderr is
    not a terminal, so logs and pipes stay clean)."""
    from contextlib import nullcontext

    if quiet:
        return nullcontext(None)
    from rich.console import Console
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    if not console.is_terminal:
        return nullcontext(None)
    return Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                    console=console, transient=True)


class _Stages:
    """Names the stage being worked on in the progress display."""

    def __init__(self, progress):
        self.progress = progress
        self.task = None

    def __call__(self, text: str) -> None:
        if self.progress is None:
            return
        if self.task is None:
            self.task = self.progress.add_task(text, total=None)
        else:
            self.progress.update(self.task, description=text)


def segment_recording(X: np.ndarray, dt: float, model, method: str, *, max_segment_len: int,
                      max_boundaries: int | None, hazard: float, samples: int = 0, trajectory: bool = False,
                      seed: int = 0, stage=lambda text: None) -> dict:
    """Run one method and return the JSON-able result (see the module docstring of the command)."""
    from actseg.service.offline import BayesianBinning, RenewalSmoother
    from actseg.service.offline.table import build_table

    T = X.shape[0]
    Lmax = min(int(max_segment_len), T)
    stage(f"segment likelihoods: {T} starts x {Lmax} lengths")
    t0 = time.perf_counter()
    S = build_table(model, X, Lmax)
    t_table = time.perf_counter() - t0
    out: dict = {"T": int(T), "dt": float(dt), "method": method}
    if method == "binning":
        min_needed = max(0, math.ceil(T / Lmax) - 1)       # fewer boundaries leave a segment longer than Lmax
        M = max(DEFAULT_MAX_BOUNDARIES, 2 * min_needed) if max_boundaries is None else int(max_boundaries)
        if M < min_needed:
            raise ValueError(f"{T * dt:.1f} s with segments of at most {Lmax * dt:.2f} s needs at least "
                             f"{min_needed} boundaries; raise --max-boundaries (now {M}) or --max-segment-s")
        stage(f"Bayesian binning: M_max={M}, sum-product over {T} frames")
        res = BayesianBinning(model, max_boundaries=M, max_segment_len=Lmax).fit(X, table=S)
        out.update(posterior_M=res.posterior_M.tolist(), log_evidence_M=_finite_or_none(res.log_evidence_M),
                   map_M=res.map_M, max_boundaries=M)
    elif method == "renewal":
        stage(f"renewal smoother: hazard={hazard:.4g}, forward-backward over {T} frames")
        res = RenewalSmoother(model, hazard=hazard, max_segment_len=Lmax).fit(X, table=S)
        out.update(hazard=float(hazard))
    else:
        raise ValueError(f"unknown method {method!r}")
    out.update(
        boundary_prob=res.boundary_prob.tolist(),
        map_boundaries=list(res.map_boundaries),
        map_boundary_times=[b * dt for b in res.map_boundaries],
        log_evidence=float(res.log_evidence),
        expected_boundaries=float(res.boundary_prob.sum()),
        max_segment_len=int(Lmax),
        model=model.to_dict(),
    )
    if samples:
        stage(f"{samples} exact posterior samples")
        out["samples"] = [s.tolist() for s in res.sample(int(samples), np.random.default_rng(seed))]
        out["sample_seed"] = int(seed)
    if trajectory:
        stage("posterior predictive trajectory")
        out["trajectory"] = res.predictive_trajectory(X).tolist()
    out["timings"] = {"table_s": t_table, "dp_s": float(res.timings.get("dp_s", float("nan")))}
    return out


def _summary(out: dict, source: str, channels, elapsed: float) -> str:
    T, dt = out["T"], out["dt"]
    lines = [f"{source}: {T} frames, {T * dt:.2f} s at {1 / dt:.6g} Hz, {len(channels)} channels"]
    if out["method"] == "binning":
        pm = np.asarray(out["posterior_M"])
        lines.append(f"  Bayesian binning (M_max={out['max_boundaries']}): MAP M = {out['map_M']} "
                     f"(P = {pm[out['map_M']]:.3f}), E[M | D] = {np.dot(np.arange(pm.size), pm):.2f}")
    else:
        lines.append(f"  renewal smoother (hazard {out['hazard']:.4g}/frame): "
                     f"E[#boundaries | D] = {out['expected_boundaries']:.2f}")
    lines.append(f"  log evidence {out['log_evidence']:.2f}")
    times = out["map_boundary_times"]
    shown = ", ".join(f"{t:.2f}" for t in times[:40]) + (" ..." if len(times) > 40 else "")
    lines.append(f"  MAP boundaries ({len(times)}) [s]: {shown if times else '(none)'}")
    tm = out["timings"]
    lines.append(f"  time: {elapsed:.2f} s (segment table {tm['table_s']:.2f} s, DP {tm['dp_s']:.2f} s)")
    return "\n".join(lines)


def _resolve_profile(args, rec, stage):
    """The profile to segment with (None: plain options), and the calibration result when one was run."""
    from actseg.service.calibration import find_profile

    if args.profile is not None:
        return find_profile(args.profile), None
    if args.auto or args.granularity is not None:
        from actseg.client.commands.calibrate import run_calibration

        args.granularity = args.granularity or "movements"
        res = run_calibration(args, rec.X, rec.dt, rec.channels, str(args.input), stage)
        return res.profile, res


def _apply_rate(profile, X, dt, quiet: bool):
    """Decimate to the profile's rate when the input is at an integer multiple of it (see profile.check_rate)."""
    k, message = profile.check_rate(dt)
    if message and not quiet:
        print(f"actseg segment: {'note' if k else 'warning'}: {message}", file=sys.stderr)
    if k > 1:
        return X[::k], dt * k, k
    return X, dt, 1


def run(args) -> int:
    from actseg.client.readers import load_recording
    from actseg.service.calibration import ProfileError

    try:
        from actseg.client.reading_options import reading_kwargs
        rec = load_recording(args.input, channels=args.channels, fps=args.fps, asf=args.asf,
                             **reading_kwargs(args, "actseg segment"))
    except (ValueError, OSError) as e:
        print(f"actseg segment: {e}", file=sys.stderr)
        return 1
    X, dt = rec.X, rec.dt
    if X.shape[0] < 1 or X.shape[1] < 1:
        print(f"actseg segment: {args.input}: no frames or no channels", file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    profile = calibration = None
    try:
        with _progress(args.quiet) as progress:
            stage = _Stages(progress)
            if args.model == "gauss-wishart":
                if args.auto and args.profile is not None:
                    raise ValueError("give --auto or --profile, not both")
                if args.auto or args.profile is not None or args.granularity is not None:
                    stage("calibrating" if args.profile is None else "reading the profile")
                    profile, calibration = _resolve_profile(args, rec, stage)
            elif args.auto or args.profile is not None or args.granularity is not None:
                raise ValueError("--auto, --profile and --granularity apply to the gauss-wishart model")
            decimation = 1
            if profile is not None:
                if profile.channels and list(profile.channels) != list(rec.channels) and not args.quiet:
                    print(f"actseg segment: warning: the profile's channels ({', '.join(profile.channels)}) differ "
                          f"from the input's ({', '.join(rec.channels)})", file=sys.stderr)
                X, dt, decimation = _apply_rate(profile, X, dt, args.quiet)
            method = args.method or ("renewal" if profile is not None else DEFAULTS["method"])
            hazard = args.hazard if args.hazard is not None else (
                profile.hazard(dt) if profile is not None else DEFAULTS["hazard"])
            max_segment_s = args.max_segment_s if args.max_segment_s is not None else (
                profile.max_segment_s if profile is not None else DEFAULTS["max_segment_s"])
            max_seg_frames = max(1, int(round(max_segment_s / dt)))
            model = _build_model(args, X.shape[1], dt, profile)
            out = segment_recording(X, dt, model, method, max_segment_len=max_seg_frames,
                                    max_boundaries=args.max_boundaries, hazard=hazard, samples=args.samples,
                                    trajectory=args.trajectory, seed=args.seed, stage=stage)
    except (ValueError, ProfileError) as e:
        print(f"actseg segment: {e}", file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - t0
    out.update(source=rec.source, channels=list(rec.channels), max_segment_s=float(max_segment_s),
               elapsed_s=elapsed)
    if profile is not None:
        settings = profile.settings(X.shape[1], dt)
        settings["noise_sd"] = np.atleast_1d(settings["noise_sd"]).tolist()
        out["profile"] = {k: v for k, v in settings.items() if k != "channels"}
        out["decimation"] = int(decimation)
        if calibration is not None:
            out["calibration"] = {"log_evidence": float(calibration.best.log_evidence),
                                  "evaluations": int(calibration.evaluations), "seconds": float(calibration.seconds),
                                  "orders": [f.order for f in calibration.fits],
                                  "order_log_evidence": [float(f.log_evidence) for f in calibration.fits]}
    if calibration is not None and args.save_profile:
        calibration.profile.save(args.save_profile)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, allow_nan=False)
    if not args.quiet:
        if calibration is not None:
            from actseg.client.commands.calibrate import print_calibration
            print_calibration(calibration)
        print(_summary(out, rec.source, rec.channels, elapsed))
        if args.json:
            print(f"  wrote {args.json}")
        if calibration is not None and args.save_profile:
            print(f"  wrote {args.save_profile}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "segment", help="exact offline segmentation of a recording (Bayesian binning or renewal smoother)",
        description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="INPUT", help="capture file (.npz with X and dt, .amc, .bvh, .c3d, .csv)")
    p.add_argument("--method", choices=("binning", "renewal"), default=None,
                   help="binning: the paper's prior on the number of boundaries (default without a profile); "
                        "renewal: the online engine's constant-hazard prior (default with --profile/--auto)")
    p.add_argument("--json", metavar="OUT", default=None,
                   help="write T, dt, boundary_prob, map_boundaries, log_evidence, posterior_M (binning), ... here")
    g = p.add_argument_group("observation model (the parameters of GaussWishartPoly)")
    g.add_argument("--model", choices=("gauss-wishart", "bernoulli-beta"), default="gauss-wishart",
                   help="gauss-wishart: polynomial segments of joint angles (default); bernoulli-beta: 0/1 event "
                        "series such as observers' key presses")
    g.add_argument("--order", type=int, default=None, help="polynomial order K (default 3, or the profile's)")
    g.add_argument("--noise-sd", type=float, default=None,
                   help="expected noise s.d. per channel, in data units (radians; default 0.05, or the profile's)")
    g.add_argument("--coef-var", type=float, default=None,
                   help="prior coefficient variance relative to the noise, B = I/coef_var (default 160, or the "
                        "profile's)")
    g.add_argument("--nu", type=float, default=None, help="Wishart degrees of freedom (default L + 2)")
    g.add_argument("--gamma", type=float, default=1.0, help="bernoulli-beta: Beta prior gamma (default 1)")
    g.add_argument("--delta", type=float, default=1.0, help="bernoulli-beta: Beta prior delta (default 1)")
    g = p.add_argument_group("segmentation prior")
    g.add_argument("--hazard", type=float, default=None,
                   help="renewal: P(a segment ends after a frame) (default 1/120: 1 s mean at 120 Hz; with a "
                        "profile: its mean segment duration)")
    g.add_argument("--max-boundaries", type=int, default=None, metavar="M",
                   help=f"binning: M_max (default {DEFAULT_MAX_BOUNDARIES}, or twice the fewest boundaries "
                        "--max-segment-s allows, if more)")
    g.add_argument("--max-segment-s", type=float, default=None, metavar="X",
                   help=f"longest possible segment in seconds (default {DEFAULT_MAX_SEGMENT_S:g}, or the profile's)")
    g = p.add_argument_group("automatic settings (profiles; see actseg calibrate)")
    g.add_argument("--profile", metavar="FILE|NAME", default=None,
                   help="segment with a profile written by actseg calibrate (or a built-in: movements, activities)")
    g.add_argument("--auto", action="store_true", help="calibrate on this recording, then segment")
    g.add_argument("--granularity", choices=("movements", "activities"), default=None,
                   help="level of detail: movements (the paper's) or activities; implies --auto without --profile")
    g.add_argument("--save-profile", metavar="FILE", default=None, help="with --auto: also write the profile")
    g = p.add_argument_group("input")
    g.add_argument("--channels", metavar="SPEC", default=None,
                   help="channel selection: names, globs or presets (shoulders, elbows, arms, hips, knees, legs)")
    g.add_argument("--fps", type=float, default=None, help="frame rate override (AMC default: 120)")
    g.add_argument("--asf", default=None, help="ASF skeleton for an AMC file (default: found beside it)")
    from actseg.client.reading_options import add_reading_options
    add_reading_options(g)
    g = p.add_argument_group("extras")
    g.add_argument("--samples", type=int, default=0, metavar="N",
                   help="also write N exact posterior samples of whole segmentations (boundary frames)")
    g.add_argument("--seed", type=int, default=0, help="random seed for --samples (default 0)")
    g.add_argument("--trajectory", action="store_true",
                   help="also write the posterior predictive trajectory (T x L, the fitted piecewise model)")
    g.add_argument("--quiet", action="store_true", help="no progress display and no summary")
    from actseg.client.commands.calibrate import calibration_options
    calibration_options(p, include_granularity=False)
    p.set_defaults(func=run)
