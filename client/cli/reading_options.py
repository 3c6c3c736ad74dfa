"""The options every command that reads capture files shares: the angle unit, which columns are angles, and
unwrapping; and the printer of what the readers took as what (stderr).

    g = parser.add_argument_group("input")
    add_reading_options(g)
    rec = load_recording(path, ..., **reading_kwargs(args, "actseg segment"))
"""
from __future__ import annotations

import sys

READING_HELP = """Angles are radians internally, unwrapped along time. Which channels are angles: AMC/ASF dofs
(all but tx ty tz l), BVH rotation channels, C3D angle points; CSV/NPZ columns named as rotations
('knee.rx', 'Hips.Zrotation', 'LKneeAngles.x', 'elbow_angle', 'elbow (deg)') or an NPZ's angle_mask. Other
CSV/NPZ columns are left exactly as they are unless --angles SPEC or --unwrap says they are angles (or a unit
is given and no column is named as an angle). The unit: AMC ':DEGREES'/ASF, BVH (degrees), C3D, CSV column
units ('(deg)'), NPZ angle_unit; a file that does not say is radians, and is refused when an angle channel is
beyond +-2*pi in most frames (it looks like degrees: pass --degrees). CSV 'frame'/'index' columns are frame
numbers and 'time'/'Time (ms)'/'t_us' columns the time (s, ms, us, ns), not channels. What was taken as what
and what was unwrapped is said on stderr."""


def add_reading_options(container) -> None:
    """Add the options to a parser (in a group of their own) or to an argument group (which gets the help)."""
    import argparse
    if isinstance(container, argparse.ArgumentParser):
        group = container.add_argument_group("reading the file", READING_HELP)
    else:
        group = container
        group.description = group.description or READING_HELP
    unit = group.add_mutually_exclusive_group()
    unit.add_argument("--degrees", dest="angle_degrees", action="store_const", const=True, default=None,
                      help="the file's angle channels are in degrees (overrides the file's own unit)")
    unit.add_argument("--radians", dest="angle_degrees", action="store_const", const=False,
                      help="the file's angle channels are in radians (also accepts angles beyond +-2*pi)")
    group.add_argument("--angles", metavar="SPEC", default=None,
                       help="CSV/NPZ: these columns are angles too (names, globs such as '*', presets)")
    wrap = group.add_mutually_exclusive_group()
    wrap.add_argument("--unwrap", dest="unwrap", action="store_const", const=True, default=None,
                      help="CSV/NPZ: take every column not named as a length as an angle and unwrap it "
                           "(default: unwrap only the angle channels)")
    wrap.add_argument("--no-unwrap", dest="unwrap", action="store_const", const=False,
                      help="unwrap nothing: the file's angle values as they are (converted to radians)")


def reporter(prog: str, quiet: bool = False):
    """report(level, text) for load_recording: notes (suppressed when quiet) and warnings on stderr."""
    def report(level: str, text: str) -> None:
        if level != "note" or not quiet:
            print(f"{prog}: {level}: {text}", file=sys.stderr, flush=True)
    return report


def reading_kwargs(args, prog: str) -> dict:
    """load_recording / load_replay_input keywords from the parsed options (see add_reading_options)."""
    return {"degrees": getattr(args, "angle_degrees", None), "angles": getattr(args, "angles", None),
            "unwrap": getattr(args, "unwrap", None), "report": reporter(prog, bool(getattr(args, "quiet", False)))}
