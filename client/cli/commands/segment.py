"""`actseg segment INPUT --json OUT`: exact offline segmentation of a recorded session.

Priors (--priors):
  calibrated (default) calibrate on this recording, then segment: the movement level (--granularity movements),
           type-II maximum likelihood of the noise scale per channel, coef_var and the order (see `actseg
           calibrate`), at --analysis-fps (default 30 Hz: the input is decimated), then the renewal method at the
           profile's rate (1 s mean segments). --granularity activities calibrates the activity level instead.
  paper    the paper's raw priors (Endres et al. 2011): order 3, noise_sd 0.05 rad, coef_var 160, Bayesian
           binning, at the input's own rate. These values also fill in whatever is not given when the scales
           are set by hand (--noise-sd or --coef-var without --priors, --profile or --granularity).
  --profile FILE|NAME  a calibrated profile (or a built-in: movements, activities); the input is decimated to
           the profile's rate when it is an integer multiple of it.
Options given explicitly (--order, --noise-sd, --coef-var, --hazard, ...) override the priors' values; with
calibrated priors --order K calibrates that order only.

Methods (--method; default: renewal with calibrated priors or a profile, binning with the paper's priors):
  binning  Endres et al. (2011)'s Bayesian binning: M boundaries uniform on 0..M_max, placements equally likely;
           gives P(M | D), the boundary density, the MAP segmentation for the MAP M.
  renewal  the online engine's constant-hazard prior, smoothed forward-backward (what the online filter's
           boundary probabilities converge to as the lag grows).

The band (longest segment, Lmax) makes the exact computation O(T * Lmax); a cap must not create a boundary, so
without --max-segment-s it is chosen from the recording and the prior (actseg.service.offline.band): renewal:
the shortest band whose prior tail is negligible (expected number of prior segments longer than it <= 1e-3);
binning: the whole recording (the paper's prior gives one segment of all frames probability 1/(M_max+1));
both at most 2^24 table entries (T * Lmax). After the fit the band is doubled while the MAP segmentation has a
segment of exactly Lmax frames or the posterior expects more than 1e-3 of them; what still reaches the cap (the
budget, or a --max-segment-s given) is a warning on stderr and "cap_reached" in the JSON.

Observed data (actseg.client.cli.observed): a frame with any NaN channel is skipped by the model. Fewer than half
of the analysed frames (the input's, or the analysis rate's block means) with every channel observed is an
error naming the file and the fraction (--min-observed F accepts less; no observed frame is always an error);
partially missing frames are reported in the summary and in the JSON ("observed"). Data whose spread is far from
the noise scale (positions in mm under the paper's 0.05 rad; a calibrated noise scale at the search's limit) get
a warning on stderr and in the JSON ("hints").

Time scales follow the recording's rate (mean segment 1 s, the band, --max-seconds). A recording at dt = 1 has
no physical rate (e.g. --fps 1 for a series of samples): it is analysed in frames, with 30 frames per time unit
(a 30-frame mean segment, the polynomial's relative time in units of 30 frames; the isotropic coefficient prior
needs a time unit of about a segment's length), no decimation, and every time printed or written is a frame
count ("time_unit": "frames" in the JSON).
"""
from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

DEFAULT_MAX_BOUNDARIES = 100
PRIORS = ("calibrated", "paper")
# The paper's raw priors (--priors paper), and what fills in priors set by hand.
PAPER_PRIORS = {"order": 3, "noise_sd": 0.05, "coef_var": 160.0, "method": "binning"}
MEAN_SEGMENT_S = 1.0         # without a profile: the renewal method's mean segment (hazard dt / 1 s per frame)
RATE_FREE_FPS = 30.0         # frames per time unit of a recording without a physical rate (dt = 1)
DEFAULTS = {**PAPER_PRIORS, "mean_segment_s": MEAN_SEGMENT_S}


def _finite_or_none(values):
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=float)]


def analysis_clock(dt: float) -> tuple[float, str | None]:
    """The frame interval the model and the time scales use, and a note when it is not the data's own: a
    recording at dt = 1 has no physical rate and is analysed at RATE_FREE_FPS frames per time unit (see the
    module doc)."""
    if dt == 1.0:
        return 1.0 / RATE_FREE_FPS, (f"dt = 1: no physical rate; analysed in frames at {RATE_FREE_FPS:g} frames "
                                     f"per time unit (mean segment {RATE_FREE_FPS * MEAN_SEGMENT_S:g} frames); "
                                     "times are frame counts (give --fps for a real rate)")
    return float(dt), None


def priors_source(args) -> str:
    """Where the model's priors come from: "profile", "calibrated", "paper" or "model" (bernoulli-beta)."""
    if args.model != "gauss-wishart":
        if args.auto or args.profile is not None or args.granularity is not None or args.priors == "calibrated":
            raise ValueError("--priors calibrated, --auto, --profile and --granularity apply to the gauss-wishart "
                             "model")
        return "model"
    if args.auto and args.profile is not None:
        raise ValueError("give --auto or --profile, not both")
    if args.priors is not None and args.profile is not None:
        raise ValueError("give --priors or --profile, not both")
    if args.priors == "paper":
        if args.auto or args.granularity is not None:
            raise ValueError("--priors paper does not calibrate: leave out --auto and --granularity")
        return "paper"
    if args.profile is not None:
        return "profile"
    if args.priors == "calibrated" or args.auto or args.granularity is not None:
        return "calibrated"
    # nothing said: calibrate, unless the scales calibration would choose are set by hand
    return "paper" if (args.noise_sd is not None or args.coef_var is not None) else "calibrated"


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


def segment_recording(X: np.ndarray, dt: float, model, method: str, *, max_segment_len: int | None,
                      max_boundaries: int | None, hazard: float, samples: int = 0, trajectory: bool = False,
                      seed: int = 0, stage=lambda text: None, max_cells: int | None = None) -> dict:
    """Run one method and return the JSON-able result (see the module docstring of the command).

    ``max_segment_len`` None: the band is chosen from the recording and the prior and grown while the fit
    reaches it (actseg.service.offline.band); a number: that band, fixed. ``dt`` is the data's frame interval
    (times in the output); the model carries its own."""
    from actseg.service.offline import BayesianBinning, RenewalSmoother
    from actseg.service.offline.band import MAX_BAND_CELLS, budget_band, cap_report, prior_band
    from actseg.service.offline.table import build_table

    if method not in ("binning", "renewal"):
        raise ValueError(f"unknown method {method!r}")
    T = X.shape[0]
    limit = budget_band(T, MAX_BAND_CELLS if max_cells is None else max_cells)
    if max_segment_len is None:
        rule = prior_band(hazard, T) if method == "renewal" else T
        Lmax = min(rule, limit)
        band = {"chosen_by": "prior tail" if method == "renewal" else "recording", "rule_frames": int(rule),
                "limit_frames": int(limit)}
    else:
        Lmax = max(1, min(int(max_segment_len), T))
        band = {"chosen_by": "option", "rule_frames": None, "limit_frames": int(limit)}
    band["start_frames"] = int(Lmax)
    t_table = t_dp = 0.0
    while True:
        stage(f"segment likelihoods: {T} starts x {Lmax} lengths")
        t0 = time.perf_counter()
        S = build_table(model, X, Lmax)
        t_table += time.perf_counter() - t0
        out: dict = {"T": int(T), "dt": float(dt), "method": method}
        if method == "binning":
            min_needed = max(0, math.ceil(T / Lmax) - 1)       # fewer boundaries leave a segment longer than Lmax
            M = max(DEFAULT_MAX_BOUNDARIES, 2 * min_needed) if max_boundaries is None else int(max_boundaries)
            if M < min_needed:
                raise ValueError(f"{T * dt:.1f} s with segments of at most {Lmax * dt:.2f} s needs at least "
                                 f"{min_needed} boundaries; raise --max-boundaries (now {M}) or --max-segment-s")
            stage(f"Bayesian binning: M_max={M}, sum-product over {T} frames, band {Lmax}")
            res = BayesianBinning(model, max_boundaries=M, max_segment_len=Lmax).fit(X, table=S)
            out.update(posterior_M=res.posterior_M.tolist(), log_evidence_M=_finite_or_none(res.log_evidence_M),
                       map_M=res.map_M, max_boundaries=M)
        else:
            stage(f"renewal smoother: hazard={hazard:.4g}, forward-backward over {T} frames, band {Lmax}")
            res = RenewalSmoother(model, hazard=hazard, max_segment_len=Lmax).fit(X, table=S)
            out.update(hazard=float(hazard))
        t_dp += float(res.timings.get("dp_s", 0.0))
        if band["chosen_by"] == "option" or Lmax >= limit or cap_report(res, dt) is None:
            break
        Lmax = min(limit, 2 * Lmax)            # the fit reaches the band: it must not decide the answer
    out.update(
        boundary_prob=res.boundary_prob.tolist(),
        map_boundaries=list(res.map_boundaries),
        map_boundary_times=[b * dt for b in res.map_boundaries],
        log_evidence=float(res.log_evidence),
        expected_boundaries=float(res.boundary_prob.sum()),
        max_segment_len=int(Lmax),
        model=model.to_dict(),
    )
    drawn = None
    if samples:
        stage(f"{samples} exact posterior samples")
        drawn = res.sample(int(samples), np.random.default_rng(seed))
        out["samples"] = [s.tolist() for s in drawn]
        out["sample_seed"] = int(seed)
    band["frames"] = int(Lmax)
    band["s"] = float(Lmax * dt)
    out["band"] = band
    out["cap_reached"] = cap_report(res, dt, samples=drawn)
    if trajectory:
        stage("posterior predictive trajectory")
        out["trajectory"] = res.predictive_trajectory(X).tolist()
    out["timings"] = {"table_s": t_table, "dp_s": t_dp}
    return out


def cap_warning(out: dict, unit: str = "s") -> str | None:
    """The stderr warning for a fit that reaches its band (None if it does not)."""
    cap = out.get("cap_reached")
    if not cap:
        return None
    what = []
    if cap["map_segments"]:
        spans = ", ".join(f"{a:.2f}-{b:.2f}" for a, b in cap["map_segment_times"][:5])
        what.append(f"{len(cap['map_segments'])} MAP segment(s) ({spans}{' ...' if len(cap['map_segments']) > 5 else ''})")
    if cap["samples_at_cap"]:
        what.append(f"{cap['samples_at_cap']} of {cap['samples']} samples")
    if cap["expected_segments_at_cap"] > 0:
        what.append(f"posterior expects {cap['expected_segments_at_cap']:.3g} segment(s) there")
    band = out.get("band", {})
    why = ("set by --max-segment-s" if band.get("chosen_by") == "option" else
           f"the memory/time limit of {band.get('limit_frames')} frames for {out['T']} frames")
    return (f"segments reach the cap of {cap['max_segment_len']} frames ({cap['max_segment_s']:.4g} {unit}; {why}): "
            f"{'; '.join(what)}; a longer segment may have been cut there: raise --max-segment-s")


def _summary(out: dict, source: str, channels, elapsed: float) -> str:
    T, dt = out["T"], out["dt"]
    frames = out.get("time_unit") == "frames"
    u = "frames" if frames else "s"
    rate = "no physical rate (dt = 1): times in frames" if frames else f"{T * dt:.2f} s at {1 / dt:.6g} Hz"
    lines = [f"{source}: {T} frames, {rate}, {len(channels)} channels"]
    if out.get("missing_note"):
        lines.append(f"  missing: {out['missing_note']}")
    pr = out.get("priors")
    if pr:
        lines.append(f"  priors: {pr['text']}")
    if out["method"] == "binning":
        pm = np.asarray(out["posterior_M"])
        lines.append(f"  Bayesian binning (M_max={out['max_boundaries']}): MAP M = {out['map_M']} "
                     f"(P = {pm[out['map_M']]:.3f}), E[M | D] = {np.dot(np.arange(pm.size), pm):.2f}")
    else:
        lines.append(f"  renewal smoother (hazard {out['hazard']:.4g}/frame): "
                     f"E[#boundaries | D] = {out['expected_boundaries']:.2f}")
    band = out.get("band")
    if band:
        how = {"option": "--max-segment-s", "recording": "the whole recording",
               "prior tail": "prior tail <= 1e-3"}.get(band["chosen_by"], band["chosen_by"])
        if band["frames"] >= T:
            how += ": no cap"
        grown = f", grown from {band['start_frames']}" if band["frames"] > band["start_frames"] else ""
        lines.append(f"  band: segments up to {band['frames']} frames ({band['s']:.4g} {u}; {how}{grown})"
                     + ("; reached, see the warning" if out.get("cap_reached") else ""))
    lines.append(f"  log evidence {out['log_evidence']:.2f}")
    times = out["map_boundary_times"]
    shown = ", ".join(f"{t:.2f}" if not frames else f"{t:g}" for t in times[:40]) + (" ..." if len(times) > 40 else "")
    lines.append(f"  MAP boundaries ({len(times)}) [{u}]: {shown if times else '(none)'}")
    tm = out["timings"]
    lines.append(f"  time: {elapsed:.2f} s (segment table {tm['table_s']:.2f} s, DP {tm['dp_s']:.2f} s)")
    return "\n".join(lines)


def _resolve_profile(args, source: str, rec, dt_model: float, unit_scale: float, stage):
    """The profile to segment with (None: the paper's priors), and the calibration result when one was run."""
    from actseg.service.calibration import find_profile

    if source == "profile":
        return find_profile(args.profile), None
    if source == "calibrated":
        from actseg.client.cli.commands.calibrate import run_calibration

        args.granularity = args.granularity or "movements"
        res = run_calibration(args, rec.X, dt_model, rec.channels, str(args.input), stage, unit_scale=unit_scale)
        if unit_scale != 1.0:
            res.profile.provenance["rate_note"] = analysis_clock(1.0)[1]
        return res.profile, res
    return None, None


def _apply_rate(profile, X, dt, quiet: bool):
    """Decimate to the profile's rate when the input is at an integer multiple of it (see profile.check_rate): NaN-aware
    block means of k frames, the analysis frames a live stream at that rate analyses."""
    k, message = profile.check_rate(dt)
    if message and not quiet:
        print(f"actseg segment: {'note' if k else 'warning'}: {message}", file=sys.stderr)
    if k > 1:
        from actseg.service.online.decimation import block_means
        return block_means(X, k), dt * k, k
    return X, dt, 1


def _priors_text(source: str, args, profile, calibration) -> str:
    hand = [f"--{name.replace('_', '-')}" for name in ("order", "noise_sd", "coef_var", "nu", "velocity_prec")
            if getattr(args, name, None) is not None]
    by_hand = f"; {', '.join(hand)} by hand" if hand else ""
    if source == "calibrated":
        return f"calibrated on this recording ({profile.granularity} level, type-II maximum likelihood){by_hand}"
    if source == "profile":
        return f"profile {profile.name or args.profile} ({profile.granularity}){by_hand}"
    if source == "paper":
        text = "the paper's (order 3, noise_sd 0.05 rad, coef_var 160; not calibrated)"
        return text + (by_hand if args.priors == "paper" else f"{by_hand}, the rest the paper's (--priors paper)")
    return "the model's own (--gamma, --delta)"


def _observed(args, source: str, X, dt: float, rec):
    """The coverage of the input and of the frames the model will see (the analysis rate's block means when the
    input is decimated), checked against --min-observed before any calibration (see actseg.client.cli.observed)."""
    from actseg.client.cli.observed import check_observed, coverage
    from actseg.service.online.decimation import block_means, decimation_for

    k = 1
    if source == "calibrated":
        k = decimation_for(dt, args.analysis_fps or None)
    elif source == "profile":
        from actseg.service.calibration import find_profile
        k = find_profile(args.profile).check_rate(dt)[0] or 1
    cov_input = coverage(X)
    cov_model = coverage(block_means(X, k)) if k > 1 else cov_input
    check_observed(str(args.input), cov_input, cov_model, rec.channels, k, args.min_observed)
    return cov_input, cov_model, k


def _scale_hint(source: str, X, model, calibration, channels, by_hand: bool = False) -> str | None:
    """The scale hint of actseg.client.cli.observed: the noise scale of priors not fitted to this recording
    against the data's spread; a calibrated noise scale against the limits of the calibration's search."""
    from actseg.client.cli import observed

    noise = model.to_dict().get("noise_sd")
    if noise is None:              # bernoulli-beta: 0/1 data, no scale
        return None
    if calibration is not None:
        if calibration.profile.granularity != "movements":     # activities: noise = a multiple of the data's s.d.
            return None
        import math
        from actseg.service.calibration.search import LOG_SD_BOUNDS
        noise = np.atleast_1d(calibration.profile.noise_sd_for(len(channels)))
        return observed.calibration_edge_hint(noise, channels, tuple(math.exp(b) for b in LOG_SD_BOUNDS))
    where = "--noise-sd" if by_hand else {"paper": "the paper's priors, radians",
                                          "profile": "the profile's"}.get(source, "as given")
    return observed.scale_hint(X, noise, where)


def run(args) -> int:
    from actseg.client.cli.observed import missing_text
    from actseg.client.readers import load_recording
    from actseg.service.calibration import ProfileError

    try:
        from actseg.client.cli.reading_options import reading_kwargs
        rec = load_recording(args.input, channels=args.channels, fps=args.fps, asf=args.asf,
                             **reading_kwargs(args, "actseg segment"))
    except (ValueError, OSError) as e:
        print(f"actseg segment: {e}", file=sys.stderr)
        return 1
    X = rec.X
    if X.shape[0] < 1 or X.shape[1] < 1:
        print(f"actseg segment: {args.input}: no frames or no channels", file=sys.stderr)
        return 1
    dt, clock_note = analysis_clock(rec.dt)        # the model's frame interval; the data's is rec.dt
    unit = rec.dt / dt                             # the data's time unit per model second (1 with a real rate)
    if clock_note and not args.quiet:
        print(f"actseg segment: note: {clock_note}", file=sys.stderr)
    t0 = time.perf_counter()
    profile = calibration = None
    hints = []
    try:
        source = priors_source(args)
        cov_input, cov_model, planned = _observed(args, source, X, dt, rec)
        with _progress(args.quiet) as progress:
            stage = _Stages(progress)
            if source in ("profile", "calibrated"):
                stage("calibrating" if source == "calibrated" else "reading the profile")
                profile, calibration = _resolve_profile(args, source, rec, dt, 1.0 / unit, stage)
            decimation = 1
            if profile is not None:
                if profile.channels and list(profile.channels) != list(rec.channels) and not args.quiet:
                    print(f"actseg segment: warning: the profile's channels ({', '.join(profile.channels)}) differ "
                          f"from the input's ({', '.join(rec.channels)})", file=sys.stderr)
                X, dt, decimation = _apply_rate(profile, X, dt, args.quiet)
            method = args.method or ("renewal" if profile is not None else DEFAULTS["method"])
            hazard = args.hazard if args.hazard is not None else (
                profile.hazard(dt) if profile is not None else min(0.5, dt / DEFAULTS["mean_segment_s"]))
            dt_data = dt * unit
            max_seg_frames = None if args.max_segment_s is None else max(1, int(round(args.max_segment_s / dt_data)))
            model = _build_model(args, X.shape[1], dt, profile)
            hint = _scale_hint(source, X, model, calibration, rec.channels, by_hand=args.noise_sd is not None)
            if hint:
                hints.append(hint)
            out = segment_recording(X, dt_data, model, method, max_segment_len=max_seg_frames,
                                    max_boundaries=args.max_boundaries, hazard=hazard, samples=args.samples,
                                    trajectory=args.trajectory, seed=args.seed, stage=stage)
    except (ValueError, ProfileError) as e:
        print(f"actseg segment: {e}", file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - t0
    out.update(source=rec.source, channels=list(rec.channels), max_segment_s=float(out["max_segment_len"] * dt_data),
               elapsed_s=elapsed, time_unit="frames" if clock_note else "s",
               priors={"source": source, "text": _priors_text(source, args, profile, calibration)})
    if clock_note:
        out["rate_note"] = clock_note
    out["observed"] = {"input": cov_input.to_dict(), "analysis": cov_model.to_dict(), "decimation": planned}
    missing = missing_text(cov_input, cov_model, planned)
    if missing:
        out["missing_note"] = missing
    if hints:
        out["hints"] = hints
    if profile is not None:
        settings = profile.settings(X.shape[1], dt)
        settings["noise_sd"] = np.atleast_1d(settings["noise_sd"]).tolist()
        out["profile"] = {k: v for k, v in settings.items() if k != "channels"}
        out["decimation"] = int(decimation)
        if calibration is not None:
            out["calibration"] = {"log_evidence": float(calibration.best.log_evidence),
                                  "evaluations": int(calibration.evaluations), "seconds": float(calibration.seconds),
                                  "orders": [f.order for f in calibration.fits],
                                  "order_log_evidence": [float(f.log_evidence) for f in calibration.fits],
                                  "band": calibration.extra.get("band")}
    if calibration is not None and args.save_profile:
        calibration.profile.save(args.save_profile)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, allow_nan=False)
    for hint in hints:      # even with --quiet: data at the wrong scale give a confident wrong answer
        print(f"actseg segment: warning: {hint}", file=sys.stderr)
    warning = cap_warning(out, "frames" if clock_note else "s")
    if warning:       # even with --quiet: a capped answer must not pass unnoticed
        print(f"actseg segment: warning: {warning}", file=sys.stderr)
    band = (calibration.extra.get("band") or {}) if calibration is not None else {}
    if band.get("reached"):
        print(f"actseg segment: warning: the calibration's evidence band ({band['frames']} frames) is reached at "
              f"order(s) {band['orders_at_cap']} ({band['chosen_by']}); raise --max-segment-s", file=sys.stderr)
    if not args.quiet:
        if calibration is not None:
            from actseg.client.cli.commands.calibrate import print_calibration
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
    p.add_argument("--priors", choices=PRIORS, default=None,
                   help="calibrated: calibrate on this recording, movement level (the default; --granularity "
                        "picks the level); paper: the paper's raw priors (order 3, noise_sd 0.05 rad, coef_var "
                        "160, binning), also the default for what is not given when --noise-sd or --coef-var is")
    p.add_argument("--method", choices=("binning", "renewal"), default=None,
                   help="binning: the paper's prior on the number of boundaries (default with the paper's priors); "
                        "renewal: the online engine's constant-hazard prior (default when calibrated or with "
                        "--profile)")
    p.add_argument("--json", metavar="OUT", default=None,
                   help="write T, dt, boundary_prob, map_boundaries, log_evidence, band, cap_reached, priors, "
                        "posterior_M (binning), ... here")
    g = p.add_argument_group("observation model (the parameters of GaussWishartPoly)")
    g.add_argument("--model", choices=("gauss-wishart", "bernoulli-beta"), default="gauss-wishart",
                   help="gauss-wishart: polynomial segments of joint angles (default); bernoulli-beta: 0/1 event "
                        "series such as observers' key presses")
    g.add_argument("--order", type=int, default=None,
                   help="polynomial order K (default: calibrated: chosen by evidence, and --order K calibrates that "
                        "order only; the profile's; paper: 3)")
    g.add_argument("--noise-sd", type=float, default=None,
                   help="expected noise s.d. per channel, in data units (radians; default: calibrated, the "
                        "profile's, or paper: 0.05). Given without --priors/--profile/--granularity: priors by hand")
    g.add_argument("--coef-var", type=float, default=None,
                   help="prior coefficient variance relative to the noise, B = I/coef_var (default: calibrated, "
                        "the profile's, or paper: 160). Given without --priors/--profile/--granularity: priors by "
                        "hand")
    g.add_argument("--nu", type=float, default=None, help="Wishart degrees of freedom (default L + 2)")
    g.add_argument("--gamma", type=float, default=1.0, help="bernoulli-beta: Beta prior gamma (default 1)")
    g.add_argument("--delta", type=float, default=1.0, help="bernoulli-beta: Beta prior delta (default 1)")
    g = p.add_argument_group("segmentation prior")
    g.add_argument("--hazard", type=float, default=None,
                   help="renewal: P(a segment ends after a frame) (default: a 1 s mean segment at the analysis "
                        "rate, dt / 1 s; with a profile: its mean segment duration; dt = 1: 1/30)")
    g.add_argument("--max-boundaries", type=int, default=None, metavar="M",
                   help=f"binning: M_max (default {DEFAULT_MAX_BOUNDARIES}, or twice the fewest boundaries "
                        "the band allows, if more)")
    g.add_argument("--max-segment-s", type=float, default=None, metavar="X",
                   help="longest possible segment in seconds (frames at dt = 1), fixed (default: chosen from the "
                        "recording and the prior, and grown while the fit reaches it; see above)")
    g = p.add_argument_group("automatic settings (profiles; see actseg calibrate)")
    g.add_argument("--profile", metavar="FILE|NAME", default=None,
                   help="segment with a profile written by actseg calibrate (or a built-in: movements, activities)")
    g.add_argument("--auto", action="store_true", help="calibrate on this recording, then segment (the default now; "
                   "the same as --priors calibrated)")
    g.add_argument("--granularity", choices=("movements", "activities"), default=None,
                   help="level of detail when calibrating: movements (the paper's; the default) or activities")
    g.add_argument("--save-profile", metavar="FILE", default=None,
                   help="when calibrating: also write the profile")
    g = p.add_argument_group("input")
    g.add_argument("--channels", metavar="SPEC", default=None,
                   help="channel selection: names, globs or presets (shoulders, elbows, arms, hips, knees, legs)")
    g.add_argument("--fps", type=float, default=None, help="frame rate override (AMC default: 120)")
    g.add_argument("--asf", default=None, help="ASF skeleton for an AMC file (default: found beside it)")
    from actseg.client.cli.observed import MIN_OBSERVED, min_observed_type
    g.add_argument("--min-observed", type=min_observed_type, default=MIN_OBSERVED, metavar="F",
                   help=f"refuse a recording in which fewer than this fraction of the analysed frames have every "
                        f"channel observed (a frame with any NaN channel is skipped; default {MIN_OBSERVED:g}; a "
                        f"recording with no observed frame is always refused)")
    from actseg.client.cli.reading_options import add_reading_options
    add_reading_options(g)
    g = p.add_argument_group("extras")
    g.add_argument("--samples", type=int, default=0, metavar="N",
                   help="also write N exact posterior samples of whole segmentations (boundary frames)")
    g.add_argument("--seed", type=int, default=0, help="random seed for --samples (default 0)")
    g.add_argument("--trajectory", action="store_true",
                   help="also write the posterior predictive trajectory (T x L, the fitted piecewise model)")
    g.add_argument("--quiet", action="store_true", help="no progress display and no summary")
    from actseg.client.cli.commands.calibrate import calibration_options
    calibration_options(p, include_granularity=False)
    p.set_defaults(func=run)
