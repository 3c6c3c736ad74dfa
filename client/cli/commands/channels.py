"""`actseg channels FILE`: show what a capture file holds (channels, frame count, dt, duration).

Useful before streaming or segmenting a file: it shows the channel names a --channels selection can use,
and with --channels SPEC which channels that selection picks.
"""
from __future__ import annotations

import sys


def _groups(channels: list[str]):
    """Consecutive channels of one joint: [(first_index, joint, [suffixes])]."""
    groups = []
    for i, name in enumerate(channels):
        joint, _, suffix = name.rpartition(".")
        if not joint:
            joint, suffix = name, ""
        if groups and groups[-1][1] == joint and suffix:
            groups[-1][2].append(suffix)
        else:
            groups.append((i, joint, [suffix] if suffix else []))
    return groups


def run(args) -> int:
    from actseg.client.readers import load_recording     # imported here: `actseg --help` stays fast
    from actseg.client.cli.reading_options import reading_kwargs

    try:
        rec = load_recording(args.file, channels=args.channels, fps=args.fps, asf=args.asf,
                             axis_angle=args.axis_angle, **reading_kwargs(args, "actseg channels"))
    except (ValueError, OSError, ImportError) as e:
        print(f"actseg channels: {e}", file=sys.stderr)
        return 1
    T = rec.n_frames
    print(f"{rec.source}")
    print(f"  frames    {T}")
    print(f"  dt        {rec.dt:.6g} s ({rec.fps:.6g} Hz)")
    print(f"  duration  {rec.duration:.3f} s")
    print(f"  channels  {len(rec.channels)}" + (f" (selected by '{args.channels}')" if args.channels else ""))
    missing = int((~(rec.X == rec.X).all(axis=1)).sum()) if T else 0
    if missing:
        print(f"  missing   {missing} frames with NaN")
    for first, joint, suffixes in _groups(rec.channels):
        label = f"{joint}: {' '.join(suffixes)}" if suffixes else joint
        print(f"  {first:4d}  {label}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "channels", help="list the channels, frame count, dt and duration of a capture file",
        description="Read a capture file (.amc with its ASF, .bvh, .c3d, .csv, .npz) and list its channels "
                    "(grouped by joint, with the index of each group's first channel), frame count, dt and "
                    "duration.")
    p.add_argument("file", help="capture file")
    p.add_argument("--channels", metavar="SPEC", default=None,
                   help="selection: comma-separated names, globs ('*humerus.*') or presets "
                        "(shoulders, elbows, arms, hips, knees, legs)")
    p.add_argument("--fps", type=float, default=None, help="frame rate override (AMC default: 120, CMU)")
    p.add_argument("--asf", default=None, help="ASF skeleton for an AMC file (default: found beside it)")
    p.add_argument("--axis-angle", action="store_true",
                   help="show 3-DOF joints as rotation vectors (joint.ax/.ay/.az)")
    from actseg.client.cli.reading_options import add_reading_options
    add_reading_options(p)
    p.set_defaults(func=run)
