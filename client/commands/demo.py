"""`actseg demo`: the service end to end on real motion capture, in one command (what `make demo` runs).

    actseg demo                          # 4x real time, picture in out/demo.png
    actseg demo --speed max --out x.png  # as fast as the daemon takes it

Starts `actseg serve` on free loopback ports, replays the bundled CMU recording (subject 86 trial 01, 30 s of
shoulder and elbow angles, order-3 segments) through it, shows the boundary probabilities and events as they are
published, stops the daemon (SIGTERM) and draws the angle traces, the boundary probability and the detected
boundaries into a PNG. On a terminal the view is live; in a pipe or a log it prints plain lines.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _settings_text(opened) -> str:
    if opened is None:
        return ""
    noise = opened.noise_sd
    noise = f"{float(noise):g}" if getattr(noise, "ndim", 0) == 0 else "per channel"
    lag_s = opened.lag * opened.dt
    inverse = 1.0 / opened.hazard
    hazard = f"1/{inverse:.0f}" if abs(inverse - round(inverse)) < 1e-9 else f"{opened.hazard:.4g}"
    return (f"order {opened.order}, noise s.d. {noise} rad, hazard {hazard} per frame, lag D = {opened.lag} "
            f"frames ({lag_s:.2f} s), at most {opened.max_hypotheses} run lengths")


def run(args) -> int:
    from rich.console import Console

    from actseg.client.demo import DEMO_OFFSET_S, DEMO_RECORDING, DEMO_STREAM
    from actseg.client.demo.display import PlainDisplay, RichDisplay
    from actseg.client.demo.runner import DemoError, _Terminated, run_demo
    from actseg.client.errors import DaemonError, DaemonTimeout
    from actseg.client.model_options import model_settings
    from actseg.client.replay_input import load_replay_input

    t0 = time.perf_counter()
    out = Path(args.out)
    inp = load_replay_input(DEMO_RECORDING)
    settings = model_settings(args)
    settings["order"] = args.order if args.order is not None else 3
    console = Console()
    total = inp.X.shape[0]
    speed_text = "as fast as possible" if args.speed is None else f"at {args.speed:g}x real time"
    print(f"actseg demo: {total * inp.dt:.1f} s of CMU subject 86 trial 01 (shoulders and elbows, {inp.dims} "
          f"channels, {1 / inp.dt:g} Hz) {speed_text}", flush=True)
    print("  data: mocap.cs.cmu.edu (the database was created with funding from NSF EIA-0196217)", flush=True)
    if console.is_terminal and not args.plain:
        display = RichDisplay(total, inp.dt, DEMO_OFFSET_S, console, f"actseg demo: stream {DEMO_STREAM}")
    else:
        display = PlainDisplay(total, inp.dt, DEMO_OFFSET_S)
    try:
        with display:
            result = run_demo(display, inp, DEMO_STREAM, settings, args.speed)
    except (DemoError, DaemonError, DaemonTimeout, RuntimeError) as exc:
        print(f"actseg demo: {exc}", file=sys.stderr)
        return 1
    except (KeyboardInterrupt, _Terminated):
        print("actseg demo: interrupted; the daemon was stopped", file=sys.stderr)
        return 130

    res = result.results
    print(f"daemon (pid {result.daemon_pid}) stopped with SIGTERM, exit status {result.daemon_exit}", flush=True)
    print(f"stream {result.stream}: {res.closed.frames} frames in {result.replay_seconds:.1f} s "
          f"({_settings_text(res.opened)})", flush=True)
    print(f"{len(res.boundaries)} boundaries detected (p >= 0.5 at lag D; times from the excerpt's start):",
          flush=True)
    for b in res.boundaries:
        print(f"  {b.time:6.2f} s  (frame {b.frame}, p = {b.p:.2f})", flush=True)

    from actseg.client.demo.figure import plot_demo
    from actseg.client.plotting import PlottingUnavailable

    out.parent.mkdir(parents=True, exist_ok=True)
    title = (f"actseg demo: CMU subject 86 trial 01 ({DEMO_OFFSET_S:.1f}\u2013{DEMO_OFFSET_S + total * inp.dt:.1f} s), "
             "shoulders and elbows, replayed through actseg serve")
    try:
        plot_demo(out, inp.X, inp.dt, inp.channels, res.boundary_probability(), res.boundaries,
                  lag_s=(res.lag or 0) * inp.dt, title=title, subtitle=_settings_text(res.opened))
    except PlottingUnavailable as exc:
        print(f"actseg demo: no picture: {exc}", file=sys.stderr)
        return 1
    print(f"picture: {out.resolve()}", flush=True)
    print(f"demo finished in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0 if result.daemon_exit == 0 else 1


def add_parser(subparsers) -> None:
    from actseg.client.model_options import add_model_options, replay_speed

    p = subparsers.add_parser("demo", help="start a daemon, replay a real CMU recording through it, draw a PNG",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speed", type=replay_speed, default=4.0, metavar="FACTOR|max",
                   help="replay speed: 4 = four times real time (default), max = as fast as possible")
    p.add_argument("--out", default="out/demo.png", metavar="PNG",
                   help="where to write the picture (default out/demo.png; folders are created)")
    p.add_argument("--plain", action="store_true", help="plain lines even on a terminal (no live view)")
    add_model_options(p)
    p.set_defaults(func=run)
