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

from actseg.protocol.fields import FloatOrArray, Int, Optional
from actseg.protocol.settings import FIELDS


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


# Hand-written per flag: its help (and a metavar); which settings have a flag, their names and types come from
# the declaration (protocol/settings.py, ``flag``).
_HELP = {
    "order": "polynomial order K of each segment (default 3)",
    "noise_sd": "expected noise s.d. per analysis frame in data units (radians), one value or one per channel "
                "(default: the preset's 0.0032, then calibrated; fixed: 0.05)",
    "coef_var": "prior coefficient variance relative to the noise, B = I/coef_var (default: the preset's 1.5e5, "
                "then calibrated; fixed: 160)",
    "nu": "Wishart degrees of freedom (default L + 2)",
    "hazard": "P(a segment ends after an analysis frame) (default: a 1-s mean segment, e.g. 1/30 at 30 Hz)",
    "lag": "published boundary probabilities q(D) at lag D analysis frames (default: 1.5 s of them)",
    "max_hypotheses": "run-length hypotheses kept per stream (default 192)",
    "decimation": "input frames per analysis frame, averaged (default: the daemon's analysis rate, about 30 Hz: 4 "
                  "at 120 Hz; 1: every frame as it arrives)",
}
_METAVAR = {"noise_sd": "SD[,SD...]", "decimation": "M"}


def _flag_type(kind):
    """The argparse type of a setting's wire kind (Optional of Int, Float, or the noise_sd kind)."""
    inner = kind.inner if isinstance(kind, Optional) else kind
    if isinstance(inner, FloatOrArray):
        return _noise_sd
    return int if isinstance(inner, Int) else float


def flag_settings() -> dict:
    """{setting name: its wire kind} of the settings with a CLI flag, in declaration order."""
    return {f.name: f.metadata["kind"] for f in FIELDS if f.metadata["flag"]}


def add_model_options(parser: argparse.ArgumentParser, max_hypotheses: bool = True, stream: bool = True) -> None:
    """--order .. --decimation (max_hypotheses=False: without --max-hypotheses; stream=False: without
    --decimation)."""
    g = parser.add_argument_group("model (left out: the daemon's defaults; with --local the built-in ones; any of "
                                  "--order .. --hazard: fixed settings, no self-calibration)")
    omit = set() if max_hypotheses else {"max_hypotheses"}
    if not stream:
        omit.add("decimation")
    for name, kind in flag_settings().items():
        if name in omit:
            continue
        g.add_argument("--" + name.replace("_", "-"), type=_flag_type(kind), default=None,
                       metavar=_METAVAR.get(name), help=_HELP[name])


def model_settings(args) -> dict:
    """The settings of the model options (None where left out), as `open` names them."""
    return {name: getattr(args, name, None) for name in flag_settings()}
