"""`actseg hypotheses INPUT`: how many run-length hypotheses (max_hypotheses) a recording needs.

Runs the exact online filter (every run length kept) beside bounded ones with 32 .. 512 hypotheses and prints,
for each count, the largest difference of the published probabilities q_t(0..D) from the exact ones, the
engine time per frame and the memory per stream, then the smallest count within --tolerance. Fewer hypotheses
mean more streams per daemon (the README's service table: 45 streams at 256, 50 at 192 on a 2-core machine),
but how few are exact depends on the data — check on recordings like the ones you will stream (one of the
bundled CMU trials needs 512).
"""
from __future__ import annotations

import sys

DEFAULT_TOLERANCE = 1e-9
DEFAULT_MAX_SECONDS = 30.0


def _counts(text: str) -> tuple[int, ...]:
    import argparse
    try:
        values = tuple(sorted({int(v) for v in text.split(",")}))
    except ValueError:
        raise argparse.ArgumentTypeError(f"comma-separated integers, not {text!r}") from None
    if not values or values[0] < 1:
        raise argparse.ArgumentTypeError("hypothesis counts must be >= 1")
    return values


def run(args) -> int:
    from actseg.client.cli.commands.segment import _progress, _Stages
    from actseg.client.readers import load_recording
    from actseg.service.calibration import make_model
    from actseg.client.cli.model_options import model_settings
    from actseg.protocol import StreamSettings
    from actseg.service.daemon.config import Limits, ModelDefaults
    from actseg.service.stream.errors import SessionError
    from actseg.service.stream.settings import engine_bytes, resolve_settings
    from actseg.service.online.decimation import block_means
    from actseg.service.online.pruning import compare_with_exact, smallest_within

    try:
        from actseg.client.cli.reading_options import reading_kwargs
        rec = load_recording(args.input, channels=args.channels, fps=args.fps, asf=args.asf,
                             **reading_kwargs(args, "actseg hypotheses"))
    except (ValueError, OSError, ImportError) as e:
        print(f"actseg hypotheses: {e}", file=sys.stderr)
        return 1
    X = rec.X[:max(1, int(round(args.max_seconds / rec.dt)))]
    if X.shape[0] < 2 or X.shape[1] == 0:
        print(f"actseg hypotheses: {args.input}: too few frames or no channels", file=sys.stderr)
        return 1
    # a setting left out: what the daemon would start a stream on (its analysis rate, the preset or the paper's
    # priors; a self-calibrating stream's later settings depend on its data, see `actseg calibrate`)
    try:
        requested = StreamSettings(X.shape[1], rec.dt, **model_settings(args))   # (--candidates: max_hypotheses)
        s = resolve_settings(requested, ModelDefaults(), Limits(max_hypotheses=2**16, max_stream_bytes=2**40))
        dta = s.dt_analysis
        X = block_means(X, s.decimation)
        order, lag, hazard = s.order, s.lag, s.hazard
        model = make_model(X.shape[1], dta, order, s.noise_sd, s.coef_var, s.nu, s.velocity_prec)
    except (ValueError, TypeError, SessionError) as e:
        print(f"actseg hypotheses: {getattr(e, 'message', e)}", file=sys.stderr)
        return 1
    with _progress(args.quiet) as progress:
        exact_us, rows = compare_with_exact(model, X, hazard=hazard, lag=lag, candidates=args.candidates,
                                            stage=_Stages(progress))
    print(f"{rec.source}: {X.shape[0]} analysis frames ({X.shape[0] * dta:.1f} s at {1 / dta:.4g} Hz, decimation "
          f"{s.decimation}), {X.shape[1]} channels, order {order}, lag {lag}; exact filter {exact_us:.0f} us/frame")
    print(f"{'max_hypotheses':>14}  {'max |q - exact|':>15}  {'us/frame':>8}  {'memory/stream':>13}")
    for r in rows:
        mem = engine_bytes(s.replace(max_hypotheses=r.max_hypotheses, calibrate=False))   # the filter alone
        print(f"{r.max_hypotheses:>14}  {r.max_error:>15.1e}  {r.us_per_frame:>8.1f}  {mem / 2**20:>10.2f} MB")
    best = smallest_within(rows, args.tolerance)
    if best is None:
        print(f"no count up to {rows[-1].max_hypotheses} is within {args.tolerance:g} of the exact filter "
              f"(try larger --candidates)")
        return 2
    print(f"smallest within {args.tolerance:g}: max_hypotheses = {best.max_hypotheses}")
    return 0


def add_parser(subparsers) -> None:
    from actseg.client.cli.model_options import add_model_options

    p = subparsers.add_parser(
        "hypotheses", help="how many run-length hypotheses a recording needs (bounded filter vs exact)",
        description=__doc__.split("\n", 2)[2].strip())
    p.add_argument("input", help="recording (.amc with its ASF, .bvh, .c3d, .csv, .npz)")
    p.add_argument("--channels", metavar="SPEC", default=None, help="channel selection (see `actseg channels`)")
    p.add_argument("--fps", type=float, default=None, help="frame rate override (AMC default: 120, CMU)")
    p.add_argument("--asf", default=None, help="ASF skeleton for an AMC file (default: found beside it)")
    from actseg.client.cli.reading_options import add_reading_options
    add_reading_options(p)
    p.add_argument("--candidates", type=_counts, default=(32, 64, 96, 128, 160, 192, 224, 256, 384, 512),
                   metavar="N,N,...", help="hypothesis counts to try (default 32,64,...,512)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help=f"largest acceptable |q - exact q| (default {DEFAULT_TOLERANCE:g})")
    p.add_argument("--max-seconds", type=float, default=DEFAULT_MAX_SECONDS,
                   help=f"use the first this many seconds (the exact filter grows with the square of the length; "
                        f"default {DEFAULT_MAX_SECONDS:g})")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    add_model_options(p, max_hypotheses=False)   # --candidates says which counts
    p.set_defaults(func=run)
