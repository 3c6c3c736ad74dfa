"""`actseg demo`: the service end to end on labelled motion capture, in one command (what `make demo` runs).

    actseg demo                          # 4x real time, picture in out/demo.png
    actseg demo --speed max --out x.png  # as fast as the daemon takes it

Starts `actseg serve` on free loopback ports, replays the bundled CMU recording (subject 13 trial 31, an exercise
routine: 25 s of shoulder and elbow angles, order-3 segments) through it, shows the boundary probabilities and
the standing events as they are published, stops the daemon (SIGTERM) and draws a PNG: the human action labels
of the trial (mocap6) and their changes beside the daemon's standing events over the angle traces, and the
events' probability p (the boundary probability at lag D summed over an event's 0.5 s span) under them. Every
time is in seconds from the start of the recording. The labels mark exercises; the events mark movements (one per
arm stroke), so there are many more events than label changes; a label change with an event within 0.25 s counts
as found. On a terminal the view is live; in a pipe or a log it prints plain lines.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path


def _settings_text(opened, step: int = 1) -> str:
    if opened is None:
        return ""
    noise = opened.noise_sd
    noise = f"{float(noise):g}" if getattr(noise, "ndim", 0) == 0 else "per channel"
    k = int(opened.decimation or step or 1)
    dta = opened.dt * k
    inverse = 1.0 / opened.hazard
    hazard = f"1/{inverse:.0f}" if abs(inverse - round(inverse)) < 1e-9 else f"{opened.hazard:.4g}"
    rate = f"analysed at {1 / dta:g} Hz (blocks of {k} frames), " if k > 1 else ""
    return (f"{rate}order {opened.order}, noise s.d. {noise} rad, hazard {hazard} per analysis frame, "
            f"lag D = {opened.lag} analysis frames ({opened.lag * dta:.2f} s)")


def run(args) -> int:
    from rich.console import Console

    from actseg.client.demo import ACTIONS, DEMO_RECORDING, DEMO_STREAM, DEMO_TRIAL, demo_labels
    from actseg.client.demo.display import PlainDisplay, RichDisplay
    from actseg.client.demo.runner import DemoError, _Terminated, run_demo
    from actseg.client.errors import DaemonError, DaemonTimeout
    from actseg.client.cli.model_options import model_settings
    from actseg.client.replay_input import load_replay_input
    from actseg.service.evaluation.matching import match_boundaries

    t0 = time.perf_counter()
    out = Path(args.out)
    inp = load_replay_input(DEMO_RECORDING)
    labels = demo_labels()
    settings = model_settings(args)       # left out: the daemon's defaults (preset, then self-calibrated)
    console = Console()
    total = inp.X.shape[0]
    duration = total * inp.dt
    speed_text = "as fast as possible" if args.speed is None else f"at {args.speed:g}x real time"
    print(f"actseg demo: {duration:.1f} s of {DEMO_TRIAL}, shoulders and elbows ({inp.dims} channels, "
          f"{1 / inp.dt:g} Hz) {speed_text}; times in seconds from the start of the recording", flush=True)
    print("  data: mocap.cs.cmu.edu (the database was created with funding from NSF EIA-0196217); labels: mocap6 "
          "(Fox, Hughes, Sudderth, Jordan 2014)", flush=True)
    if console.is_terminal and not args.plain:
        display = RichDisplay(total, inp.dt, console, f"actseg demo: stream {DEMO_STREAM}")
    else:
        display = PlainDisplay(total, inp.dt)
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
    settings_text = _settings_text(res.opened, res.step)
    print(f"daemon (pid {result.daemon_pid}) stopped with SIGTERM, exit status {result.daemon_exit}", flush=True)
    print(f"stream {result.stream}: {res.closed.frames} frames in {result.replay_seconds:.1f} s "
          f"({settings_text})", flush=True)
    stood = res.boundaries
    print(f"{len(stood)} boundaries detected (the standing events: p >= 0.5 at lag D):", flush=True)
    for b in stood:
        print(f"  {b.time:6.2f} s  (frame {b.frame}, p = {b.p:.2f})", flush=True)
    segments = [(a, b, k) for a, b, k in labels.segments() if a < duration]
    changes = [a for a, _b, _k in segments[1:]]
    match = match_boundaries([b.time for b in stood], changes, window=0.25)
    print(f"{len(changes)} human label changes (mocap6 action labels): "
          + ", ".join(f"{a:.1f} s ({ACTIONS.get(k, k)})" for a, _b, k in segments[1:]), flush=True)
    print(f"{match.hits} of {len(changes)} label changes have an event within 0.25 s; the labels mark exercises, "
          "the events movements (each stroke of an exercise), so most events fall inside an exercise", flush=True)

    from actseg.client.demo.collector import window_frames, windowed_probability
    from actseg.client.demo.figure import plot_demo
    from actseg.client.plotting import PlottingUnavailable
    from actseg.service.online.boundary_detector import DEFAULT_WINDOW_S

    dta = inp.dt * res.step
    lag = res.lag or 0
    prob = res.boundary_probability()
    prob[:1] = 0.0          # frame 0 starts a segment by convention and is never announced as an event
    wp = windowed_probability(prob, window_frames(DEFAULT_WINDOW_S, dta, lag))
    out.parent.mkdir(parents=True, exist_ok=True)
    title = (f"actseg demo: {DEMO_TRIAL}, shoulders and elbows, through actseg serve\n"
             f"{len(stood)} standing events; {match.hits} of {len(changes)} human label changes have one within "
             "0.25 s (labels mark exercises, events movements)")
    try:
        plot_demo(out, inp.X, inp.dt, inp.channels, windowed_p_times=res.analysis_times(inp.dt), windowed_p=wp,
                  boundaries=stood, segments=segments, actions=ACTIONS, window_s=DEFAULT_WINDOW_S,
                  lag_s=lag * dta, title=title, subtitle=settings_text)
    except PlottingUnavailable as exc:
        print(f"actseg demo: no picture: {exc}", file=sys.stderr)
        return 1
    print(f"picture: {out.resolve()}", flush=True)
    print(f"demo finished in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0 if result.daemon_exit == 0 else 1


def add_parser(subparsers) -> None:
    from actseg.client.cli.model_options import add_model_options, replay_speed

    p = subparsers.add_parser("demo", help="start a daemon, replay a labelled CMU recording through it, draw a PNG",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--speed", type=replay_speed, default=4.0, metavar="FACTOR|max",
                   help="replay speed: 4 = four times real time (default), max = as fast as possible")
    p.add_argument("--out", default="out/demo.png", metavar="PNG",
                   help="where to write the picture (default out/demo.png; folders are created)")
    p.add_argument("--plain", action="store_true", help="plain lines even on a terminal (no live view)")
    add_model_options(p)
    p.set_defaults(func=run)
