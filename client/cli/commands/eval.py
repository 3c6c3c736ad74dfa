"""`actseg eval MACHINE --human HUMAN`: hit rate and false positives per second against human segmentations.

The measure of Endres et al. (2011): a machine boundary is a hit if it lies within +-WINDOW s (default 0.25) of a
human boundary not yet matched (we take the maximum matching; see actseg.service.evaluation.matching);
the other machine boundaries are false positives, reported per second of recording; unmatched human
boundaries are misses; hit rate = hits / (hits + misses).

MACHINE  `actseg segment --json` output (MAP boundaries; with --samples N also the posterior expectation),
         the online engine's JSONL ({"type": "boundary", "frame", "time", "p"} lines; --min-p filters), or a
         CSV of boundary times in seconds.
HUMAN    a block label file (one integer label per 12 frames at 120 Hz; a boundary where the label changes),
         a CSV of times, or key presses of several observers as JSON (binned with the Bernoulli-Beta model into
         the human segmentation density; sampled human boundaries are the onsets of bursts whose key-press rate
         is >= --threshold events/s per observer trial).
Expectations over posteriors are sampled until both standard errors are <= --tol (at most --max-samples).
Every row is compared with a Poisson process of boundaries (the line of no discrimination): at the same
number of boundaries per second, and at the same false positives per second.
"""
from __future__ import annotations

import argparse
import json
import sys


def _fmt(x, digits=3):
    if x is None:
        return "-"
    if isinstance(x, float) and x != x:
        return "n/a"
    return f"{x:.{digits}f}"


def _signed(x) -> str:
    return "n/a" if x != x else f"{x:+.3f}"


def _row_cells(row: dict) -> list[str]:
    se = row["n_samples"] > 1
    hr = _fmt(row["hit_rate"]) + (f"±{row['hit_rate_se']:.3f}" if se else "")
    fp = _fmt(row["fp_per_s"]) + (f"±{row['fp_per_s_se']:.3f}" if se else "")
    n = f"{row['n_samples']}" + ("" if row["converged"] or row["n_samples"] == 1 else " cap")
    return [row["label"], f"{row['mean_machine']:.1f}/{row['mean_human']:.1f}", hr, fp,
            _fmt(row["poisson_same_fp"]["hit_rate"]), _signed(row["above_chance"]), n]


def print_report(report: dict, console=None) -> None:
    from rich.console import Console
    from rich.table import Table

    if console is None:
        console = Console()
        if not console.is_terminal:          # piped into a file or a log: do not squeeze the table into 80 cols
            console = Console(width=120)
    h = report["human"]
    m = report["machine"]
    console.print(f"[bold]{m['source'] or 'machine'}[/bold] vs [bold]{h.get('source', 'human')}[/bold] "
                  f"({h['kind']}): ±{report['window']:g} s window, {report['duration']:.2f} s recording")
    from rich import box

    table = Table(box=box.SIMPLE_HEAD, pad_edge=False)
    for col in ("row", "bnd M/H", "hit rate", "FP/s", "chance HR", "HR−chance", "samples"):
        table.add_column(col, justify="left" if col == "row" else "right", no_wrap=True)
    for key in ("point", "density"):
        if key in report:
            table.add_row(*_row_cells(report[key]))
    console.print(table)
    console.print("bnd M/H: (expected) machine / human boundaries. chance HR: hit rate of a Poisson process of "
                  "boundaries making the same FP/s (the line of no discrimination; "
                  f"{report['poisson_line']['method']}).")
    for key in ("point", "density"):
        if key in report:
            c = report[key]["poisson_same_rate"]
            console.print(f"Poisson at the {report[key]['label']} rate ({c['rate']:.3f}/s): hit rate "
                          f"{_fmt(c['hit_rate'])}, FP/s {_fmt(c['fp_per_s'])}")
    if "density" not in report and m["kind"] == "segment":
        console.print("(write the segment JSON with --samples N for the posterior-expectation row)")
    for w in report["warnings"]:
        console.print(f"[yellow]warning:[/yellow] {w}")


def _json_safe(obj):
    """Strict JSON: numpy scalars to Python numbers, NaN/inf (e.g. a hit rate without human boundaries) to null."""
    import math

    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def run(args) -> int:
    from actseg.service.evaluation import evaluate, load_human, load_machine

    try:
        machine = load_machine(args.machine, fps=args.fps, min_p=args.min_p, stream=args.stream)
        human = load_human(args.human, fmt=args.human_format)
        report = evaluate(machine, human, window=args.window, duration=args.duration, fps=args.fps or 120.0,
                          human_fps=args.human_fps,
                          threshold=None if args.threshold <= 0 else args.threshold, anchor=args.anchor,
                          tol=args.tol, max_samples=args.max_samples, seed=args.seed,
                          human_max_segment_s=args.human_max_segment_s or None)
    except (ValueError, OSError) as e:
        print(f"actseg eval: {e}", file=sys.stderr)
        return 1
    report["human"]["source"] = str(args.human)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(_json_safe(report), f, indent=1, allow_nan=False)
    if not args.quiet:
        print_report(report)
        if args.json:
            print(f"wrote {args.json}")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("eval", help="hit rate and false positives/s against human segmentations",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("machine", metavar="MACHINE", help="segment JSON, online JSONL, or CSV of boundary times")
    p.add_argument("--human", required=True, metavar="HUMAN", help="label file, CSV of times, or key-press JSON")
    p.add_argument("--human-format", choices=("auto", "labels", "times", "keypress"), default="auto",
                   help="how to read HUMAN (default: .json key presses, .csv times, integer text labels)")
    p.add_argument("--window", type=float, default=0.25, help="hit window ± seconds (default 0.25)")
    p.add_argument("--json", metavar="OUT", default=None, help="write the full report (with the Poisson line)")
    p.add_argument("--fps", type=float, default=None,
                   help="machine frame rate: the grid of a CSV of times (default 120), the rate of online JSONL "
                        "that does not reveal it; checked against a segment JSON's dt")
    p.add_argument("--human-fps", type=float, default=30.0,
                   help="key presses: grid of the human binning (default 30 Hz)")
    p.add_argument("--duration", type=float, default=None,
                   help="recording length in seconds (needed when neither side carries it)")
    p.add_argument("--min-p", type=float, default=0.0, help="online JSONL: keep boundaries with p >= this")
    p.add_argument("--stream", default=None, help="online JSONL: the stream to evaluate (if it holds several)")
    p.add_argument("--threshold", type=float, default=2.0,
                   help="key presses: burst threshold, events/s per observer trial (default 2; 0 = keep every "
                        "sampled change point)")
    p.add_argument("--anchor", choices=("onset", "centre"), default="onset",
                   help="key presses: place each burst's boundary at its onset (default) or centre")
    p.add_argument("--human-max-segment-s", type=float, default=10.0,
                   help="key presses: longest segment of the human binning, s (default 10; 0 = unbounded)")
    p.add_argument("--tol", type=float, default=1e-3, help="target standard error of sampled expectations")
    p.add_argument("--max-samples", type=int, default=20000, help="cap on joint samples (default 20000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--quiet", action="store_true", help="print nothing (use with --json)")
    p.set_defaults(func=run)
