"""The model options of the commands that open streams (`replay`, `bridge`, `demo`; the same names and meanings
as `actseg segment`'s): --order --noise-sd --coef-var --nu --hazard --lag --max-hypotheses --decimation.

Left out, a setting is sent as nil and the daemon's [model] defaults apply; `--local` uses the built-in ones: the
stream is analysed at about 30 Hz, and with no model option it starts on the movement preset and calibrates
itself on its first seconds (protocol/SPEC.md, `open`). Naming any of --order .. --hazard fixes the settings:
the named ones, the paper's priors for the rest (order 3, noise_sd 0.05 rad, coef_var 160, a 1-s mean segment).
"""
from __future__ import annotations

import argparse

import numpy as np


def _noise_sd(text: str):
    """One number for every channel, or one per channel separated by commas."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number or a comma-separated list of numbers: {text!r}") from None
    if any(not v > 0 for v in values):
        raise argparse.ArgumentTypeError("noise s.d. values must be positive")
    return values[0] if len(values) == 1 else np.array(values)


def replay_speed(text: str):
    """`--speed`: a positive factor of real time, or "max" (None: as fast as possible)."""
    if text == "max":
        return None
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed is a positive factor or 'max', not {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError("--speed must be positive")
    return value


def add_model_options(parser: argparse.ArgumentParser, max_hypotheses: bool = True, stream: bool = True) -> None:
    g = parser.add_argument_group("model (left out: the daemon's defaults; with --local the built-in ones; any of "
                                  "--order .. --hazard: fixed settings, no self-calibration)")
    g.add_argument("--order", type=int, default=None,
                   help="polynomial order K of each segment (default 3)")
    g.add_argument("--noise-sd", type=_noise_sd, default=None, metavar="SD[,SD...]",
                   help="expected noise s.d. per analysis frame in data units (radians), one value or one per "
                        "channel (default: the preset's 0.0032, then calibrated; fixed: 0.05)")
    g.add_argument("--coef-var", type=float, default=None,
                   help="prior coefficient variance relative to the noise, B = I/coef_var (default: the preset's "
                        "1.5e5, then calibrated; fixed: 160)")
    g.add_argument("--nu", type=float, default=None, help="Wishart degrees of freedom (default L + 2)")
    g.add_argument("--hazard", type=float, default=None,
                   help="P(a segment ends after an analysis frame) (default: a 1-s mean segment, e.g. 1/30 at 30 Hz)")
    g.add_argument("--lag", type=int, default=None,
                   help="published boundary probabilities q(D) at lag D analysis frames (default: 1.5 s of them)")
    if max_hypotheses:
        g.add_argument("--max-hypotheses", type=int, default=None,
                       help="run-length hypotheses kept per stream (default 192)")
    if stream:
        g.add_argument("--decimation", type=int, default=None, metavar="M",
                       help="input frames per analysis frame, averaged (default: the daemon's analysis rate, about "
                            "30 Hz: 4 at 120 Hz; 1: every frame as it arrives)")


def model_settings(args) -> dict:
    return {"order": args.order, "noise_sd": args.noise_sd, "coef_var": args.coef_var, "nu": args.nu,
            "hazard": args.hazard, "lag": args.lag, "max_hypotheses": args.max_hypotheses,
            "decimation": getattr(args, "decimation", None)}
