"""Live boundaries against human action labels: every development trial streamed through a real daemon as a
120 Hz capture rig would stream it, scored next to offline `actseg segment` on the same files.

    .venv/bin/python bench/bench_live_labels.py                  # real time: ~2 min (2 x 40 s live, offline)
    .venv/bin/python bench/bench_live_labels.py --speed 8        # a quick check (delays scale, see below)
    .venv/bin/python bench/bench_live_labels.py --configs activities --trials 13_29 14_14 --no-offline

Data (read at run time, never bundled): ../shared/data relative to the repository root (--data), i.e. the CMU
exercise routines cmu/subjects13-14/<trial>.amc (120 Hz, skeleton from SkeletonJoints.key) and their mocap6
action labels labels/subjects13-14/<trial>.txt (one label per 12 frames = 0.1 s; a labelled change is where
the label changes). Channels: the preset "arms" (shoulders and elbows, 8 angles in radians, as the paper),
loaded exactly as `actseg replay --channels arms` loads them.

Live. `actseg serve` runs as a child process on loopback (client/daemon_process.py) with its own defaults. For
each configuration the rig opens one stream per trial, all trials at once:
  defaults     `open` with dims, dt and channel names only (the daemon chooses everything else)
  activities   the same plus granularity="activities"
  movements    the same plus granularity="movements" (not in the default set; shows whether a 120 Hz stream
               naming it is accepted)
Each trial has its own AsyncRigPublisher (its own DEALER socket, as separate rigs would) that sends frame i at
i*dt/speed seconds after the common start, one frame per message (--batch N: N frames per message, sent when
the last of them is due), with the rig's counters and timestamps, then closes the stream. Nothing is computed
from the whole file beforehand. One Subscriber (in a thread) records every publication with the time it was
received.

Scores per trial, the paper's way (service/evaluation): the standing events at the end (client/boundary_events
standing(): the latest revision of every event id, confirmed; here also final) against the labelled changes:
  hit          hits / labelled changes; a hit is an event within +-0.25 s of a change not matched yet
               (the maximum matching of service/evaluation/matching.py)
  FP/s         events that hit nothing, per second of recording
  chance       the Poisson line 1 - exp(-FP/s * 0.5 s): what events placed at random at that FP/s would hit
  hit-chance   how far above chance
  first / conf delay from a labelled change to the first publication (any revision) of the event that ends up
               matching it, and to its first final, confirmed publication: the receive time minus the time the
               rig sent the labelled frame, times --speed (seconds of stream time; at --speed 1 these are the
               wall-clock delays; at other speeds the daemon's own processing time is scaled too). Median and
               maximum over the matched changes. Negative: announced before the labelled frame was sent (the
               event lies up to 0.25 s early).
Event and update `frame` fields are taken as the stream's input frame counters (frame i at i*dt s): one helper,
event_seconds(), holds that assumption. The "all" rows pool the trials (hits over all changes, false positives
over the total duration, delays over all matched changes).

Offline. `actseg segment` (its CLI entry point, in this process) on the same files and channels: with no
options, with --granularity movements and with --granularity activities; its MAP boundaries scored the same way
(no delays: offline sees the whole file). A profile may analyse at its own rate (the granularity presets
decimate 120 Hz to 30 Hz); the notes under the table say at which rate and segment cap each row ran.

Outputs in --out (default bench/results; with --speed other than 1 the names end in _x<speed>):
live_labels_<date>.md (the table, with the machine's CPU),
live_labels_<date>.json (every number: settings, per-trial scores, matched pairs, every boundary publication,
update latencies, subscriber counters), live_labels_<date>.png (per trial: label changes, live standing
events and offline MAP boundaries on one time line).
"""
from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime
import io
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from actseg.client.boundary_events import standing
from actseg.service.evaluation import match_boundaries, read_label_file

REPO = Path(__file__).resolve().parent.parent
DATA = REPO.parent / "shared" / "data"
OUT = Path(__file__).resolve().parent / "results"
TRIALS = ("13_29", "13_30", "13_31", "14_14", "14_20")
CHANNELS = "arms"
WINDOW_S = 0.25
# mocap6 label numbers 1..12 (shared/data/README.md), for the figure
ACTIONS = ("JumpJack", "Jog", "Squat", "KneeRaise", "ArmCircle", "Twist", "SideReach", "Box", "UpDown",
           "ToeTouchOneHand", "SideBend", "ToeTouchTwoHands")

# configuration name -> extra `open` settings (dims, dt and channels are always given)
LIVE_CONFIGS = {"defaults": {}, "activities": {"granularity": "activities"},
                "movements": {"granularity": "movements"}}
DEFAULT_CONFIGS = ("defaults", "activities")
# row name -> `actseg segment` options after INPUT
OFFLINE_VARIANTS = {"segment": [], "segment --granularity movements": ["--granularity", "movements"],
                    "segment --granularity activities": ["--granularity", "activities"]}


# ---- scoring helpers (tests/bench/test_bench_live_labels.py) ---------------------------------------------------------

def event_seconds(frame, dt: float):
    """Seconds on the stream's time axis of an event's or update's `frame`: today the daemon speaks in the
    stream's input frame counters (first_counter 0), frame i at i*dt. The one place to change if it does not."""
    return np.asarray(frame, dtype=np.float64) * dt if np.ndim(frame) else float(frame) * dt


def frame_at(t: float, dt: float) -> int:
    """The input frame at t seconds (the inverse of event_seconds; a label block k starts at frame 12k)."""
    return int(round(t / dt))


def chance_hit_rate(fp_per_s: float, window: float = WINDOW_S) -> float:
    """The Poisson line: events at random at rate FP/s hit a change with probability 1 - exp(-FP/s * 2w)."""
    return 1.0 - math.exp(-fp_per_s * 2.0 * window)


def standing_events(publications) -> list:
    """What stands at the end: standing() (latest revision per id, confirmed) that is also final."""
    return [ev for ev in standing(publications) if _get(ev, "final", True)]


def _get(ev, name, default=None):
    return ev.get(name, default) if isinstance(ev, dict) else getattr(ev, name, default)


def score_times(machine_times, label_times, duration: float, window: float = WINDOW_S) -> dict:
    """Hit rate, FP/s, the chance line and hit minus chance of one point set against the labelled changes."""
    r = match_boundaries(machine_times, label_times, window)
    fp_per_s = r.false_positives / duration
    chance = chance_hit_rate(fp_per_s, window)
    return {"n_labels": int(r.human_times.size), "n_events": int(r.machine_times.size), "hits": r.hits,
            "misses": r.misses, "false_positives": r.false_positives, "duration_s": float(duration),
            "hit_rate": r.hit_rate, "fp_per_s": fp_per_s, "chance": chance, "above_chance": r.hit_rate - chance,
            "pairs": [(float(r.machine_times[i]), float(r.human_times[j])) for i, j in r.pairs]}


def score_live(publications, label_times, dt: float, duration: float, send_time, *, speed: float = 1.0,
               window: float = WINDOW_S) -> dict:
    """score_times() of the standing events, plus the delays of the matched changes.

    publications: every boundary publication of one stream, in arrival order, each with `id`, `frame`,
    `revision`, `final`, `confirmed` and `recv` (the receive time, same clock as send_time). send_time[i]: when
    the rig sent input frame i. Delays (stream seconds) = (receive - send of the labelled frame) * speed, to the
    event's first publication and to its first final, confirmed one."""
    events = standing_events(publications)
    times = event_seconds([_get(ev, "frame") for ev in events], dt) if events else np.zeros(0)
    out = score_times(times, label_times, duration, window)
    # match_boundaries sorts; standing() is already in frame order, so sorted index i is events[i] (events at
    # the same frame have the same time, and either is the same answer)
    order = np.argsort(times, kind="stable")
    r = match_boundaries(times, label_times, window)
    first: dict = {}
    confirm: dict = {}
    for ev in publications:
        key = _get(ev, "id")
        first.setdefault(key, _get(ev, "recv"))
        if _get(ev, "final", True) and _get(ev, "confirmed", True):
            confirm.setdefault(key, _get(ev, "recv"))
    matched = []
    for i, j in r.pairs:
        ev = events[order[i]]
        h = float(r.human_times[j])
        sent = float(send_time[min(frame_at(h, dt), len(send_time) - 1)])
        key = _get(ev, "id")
        c = confirm.get(key)
        matched.append({"label_s": h, "event_s": float(times[order[i]]), "id": key,
                        "first_delay_s": (first[key] - sent) * speed,
                        "confirm_delay_s": None if c is None else (c - sent) * speed})
    out["matched"] = matched
    out["first_delay_s"] = [m["first_delay_s"] for m in matched]
    out["confirm_delay_s"] = [m["confirm_delay_s"] for m in matched if m["confirm_delay_s"] is not None]
    return out


def pool(rows: list[dict], window: float = WINDOW_S) -> dict:
    """The 'all' row: hits over all changes, false positives over the total duration, delays over all pairs."""
    n_labels = sum(r["n_labels"] for r in rows)
    hits = sum(r["hits"] for r in rows)
    fps = sum(r["false_positives"] for r in rows)
    duration = sum(r["duration_s"] for r in rows)
    hit_rate = hits / n_labels if n_labels else float("nan")
    fp_per_s = fps / duration if duration else float("nan")
    chance = chance_hit_rate(fp_per_s, window)
    out = {"n_labels": n_labels, "n_events": sum(r["n_events"] for r in rows), "hits": hits,
           "misses": n_labels - hits, "false_positives": fps, "duration_s": duration, "hit_rate": hit_rate,
           "fp_per_s": fp_per_s, "chance": chance, "above_chance": hit_rate - chance,
           "min_trial_hit_rate": min((r["hit_rate"] for r in rows), default=float("nan"))}
    if any("first_delay_s" in r for r in rows):
        out["first_delay_s"] = [d for r in rows for d in r.get("first_delay_s", [])]
        out["confirm_delay_s"] = [d for r in rows for d in r.get("confirm_delay_s", [])]
    return out


def delay_text(delays) -> str:
    """'median (max)' in seconds, or a dash when nothing matched."""
    if not delays:
        return "—"
    d = np.asarray(delays, dtype=float)
    return f"{np.median(d):.2f} ({d.max():.2f})"


# ---- data ------------------------------------------------------------------------------------------------------

@dataclass
class Trial:
    name: str
    X: np.ndarray = field(repr=False)
    dt: float
    channels: list
    path: Path
    labels: np.ndarray          # labelled change times (s) inside the recording
    segments: list = field(default_factory=list, repr=False)   # (start s, end s, label number)

    @property
    def T(self) -> int:
        return self.X.shape[0]

    @property
    def duration(self) -> float:
        return self.T * self.dt


def load_trial(data: Path, name: str) -> Trial:
    from actseg.client.replay_input import load_replay_input

    path = data / "cmu" / "subjects13-14" / f"{name}.amc"
    inp = load_replay_input(path, channels=CHANNELS)       # as `actseg replay --channels arms` reads it
    ann = read_label_file(data / "labels" / "subjects13-14" / f"{name}.txt")
    # a change at the very end (block floor(T/12) starting at frame T) names a frame the rig never sends
    labels = np.asarray([t for t in ann.boundary_times if frame_at(t, inp.dt) < inp.X.shape[0]])
    return Trial(name, inp.X, inp.dt, list(inp.channels), path, labels, ann.segments())


# ---- live --------------------------------------------------------------------------------------------------------

class Recorder:
    """One Subscriber in a thread: every publication with its receive time (time.monotonic, the rigs' clock).

    Message types this script does not know (the daemon will publish new ones, e.g. stream_profile) are counted
    by type and otherwise skipped. Today's Subscriber already drops a type the protocol package cannot decode
    (counted in bad_messages, and the seq it skipped then shows as a gap), so nothing here can raise for them."""

    def __init__(self, endpoint: str, streams: list[str], subscriber=None):
        from actseg.client.subscriber import Subscriber

        self.streams = set(streams)
        # rcvhwm=0: never drop a publication however far the thread falls behind
        self.sub = subscriber if subscriber is not None else Subscriber(endpoint, streams, rcvhwm=0)
        self.boundaries: dict[str, list[dict]] = {s: [] for s in streams}
        self.updates: dict[str, list[tuple[float, int, int]]] = {s: [] for s in streams}   # (recv, frame, n)
        self.closed: dict[str, dict] = {}
        self.opened: dict[str, dict] = {}
        self.types: dict[str, int] = {}
        self.unknown: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "Recorder":
        if not self.sub.wait_ready(15.0):
            raise RuntimeError("no daemon heartbeat on the publish socket within 15 s")
        self._thread.start()
        return self

    def _run(self) -> None:
        from actseg.protocol import Boundary, StreamClosed, StreamOpened, Update

        while not self._stop.is_set() and self.closed.keys() != self.streams:
            msg = self.sub.recv(timeout=0.2)
            if msg is None:
                continue
            now = time.monotonic()
            kind = type(msg).__name__
            self.types[kind] = self.types.get(kind, 0) + 1
            if isinstance(msg, Update):
                self.updates[msg.stream].append((now, int(msg.frame), int(msg.p.shape[0])))
            elif isinstance(msg, Boundary):
                self.boundaries[msg.stream].append(
                    {"id": msg.id, "frame": int(msg.frame), "time": float(msg.time), "p": float(msg.p),
                     "revision": int(msg.revision), "final": bool(msg.final), "confirmed": bool(msg.confirmed),
                     "seq": int(msg.seq), "recv": now})
            elif isinstance(msg, StreamOpened):
                self.opened[msg.stream] = {k: getattr(msg, k) for k in (
                    "dims", "dt", "order", "coef_var", "nu", "hazard", "lag", "max_hypotheses", "profile",
                    "granularity")} | {"noise_sd": np.asarray(msg.noise_sd).tolist()}
            elif isinstance(msg, StreamClosed):
                self.closed[msg.stream] = {"frames": int(msg.frames), "reason": msg.reason, "recv": now}
            else:
                self.unknown[kind] = self.unknown.get(kind, 0) + 1

    def wait_closed(self, streams, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not set(streams) <= self.closed.keys():
            time.sleep(0.05)
        return set(streams) <= self.closed.keys()

    def stop(self) -> dict:
        self._stop.set()
        if self._thread.ident is not None:
            self._thread.join(5.0)
        counters = {"types": self.types, "unknown_types": self.unknown, "bad_messages": self.sub.bad_messages,
                    "gaps": [(g.stream, g.expected, g.received) for g in self.sub.gaps]}
        self.sub.close()
        return counters


async def stream_trial(ingest: str, stream: str, trial: Trial, settings: dict, *, start: float, speed: float,
                       batch: int, send_time: np.ndarray, ctx) -> dict:
    """One rig: open, send the trial paced from `start` (time.monotonic), close. Returns what happened."""
    from actseg.client.errors import DaemonError
    from actseg.client.rig import AsyncRigPublisher

    rig = AsyncRigPublisher(ingest, context=ctx, timeout=30.0)
    try:
        try:
            opened = await rig.open(stream, trial.X.shape[1], trial.dt, trial.channels, **settings)
        except DaemonError as exc:
            return {"refused": f"{type(exc).__name__}: {exc}"}
        epoch = time.time() - time.monotonic()       # source timestamps in Unix seconds, as a rig would send
        late = 0.0
        for lo in range(0, trial.T, batch):
            hi = min(lo + batch, trial.T)
            due = start + (hi - 1) * trial.dt / speed   # a batch leaves when its last frame has been captured
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            else:
                late = max(late, -wait)
            ts = epoch + start + np.arange(lo, hi) * trial.dt / speed
            send_time[lo:hi] = time.monotonic()
            await rig.send_batch(stream, trial.X[lo:hi], ts)
        closed = await rig.close_stream(stream, timeout=60.0)
        return {"opened": {"resumed": opened.resumed, "next_counter": opened.next_counter},
                "closed_frames": int(closed.frames), "max_send_late_s": late, "warnings": len(rig.warnings)}
    finally:
        rig.close()


async def run_config(ingest: str, names: dict[str, str], trials: list[Trial], settings: dict, speed: float,
                     batch: int, send_times: dict) -> dict:
    import zmq.asyncio

    ctx = zmq.asyncio.Context()
    try:
        start = time.monotonic() + 0.5       # every rig opens first, then all start on the same tick
        jobs = [stream_trial(ingest, names[t.name], t, settings, start=start, speed=speed, batch=batch,
                             send_time=send_times[t.name], ctx=ctx) for t in trials]
        results = await asyncio.gather(*jobs)
    finally:
        ctx.term()
    return {t.name: r for t, r in zip(trials, results)}


def run_live(daemon, config: str, trials: list[Trial], args) -> dict:
    settings = LIVE_CONFIGS[config]
    names = {t.name: f"{config}-{t.name}" for t in trials}
    send_times = {t.name: np.full(t.T, np.nan) for t in trials}
    rec = Recorder(daemon.publish, list(names.values())).start()
    t0 = time.monotonic()
    try:
        rigs = asyncio.run(run_config(daemon.ingest, names, trials, settings, args.speed, args.batch, send_times))
        opened = [names[n] for n, r in rigs.items() if "refused" not in r]
        all_closed = rec.wait_closed(opened, 30.0)
    finally:
        counters = rec.stop()
    wall = time.monotonic() - t0
    out = {"settings": settings, "wall_s": wall, "all_closed": all_closed, "subscriber": counters, "trials": {}}
    for t in trials:
        s, r = names[t.name], rigs[t.name]
        entry = {"stream": s, "rig": r}
        if "refused" in r:
            out["trials"][t.name] = entry
            continue
        pubs = rec.boundaries[s]
        score = score_live(pubs, t.labels, t.dt, t.duration, send_times[t.name], speed=args.speed)
        sent = send_times[t.name]
        upd = rec.updates[s]
        # an update's latency: from sending its last row's frame to receiving it
        lat = [(recv - sent[min(frame_at(event_seconds(f + n - 1, t.dt), t.dt), t.T - 1)]) * 1e3
               for recv, f, n in upd]
        entry.update(score=score, resolved=rec.opened.get(s), closed=rec.closed.get(s),
                     publications=pubs, n_updates=len(upd),
                     not_final=len(standing(pubs)) - len(standing_events(pubs)),
                     update_latency_ms={"p50": float(np.percentile(lat, 50)) if lat else None,
                                        "p99": float(np.percentile(lat, 99)) if lat else None,
                                        "max": float(np.max(lat)) if lat else None})
        out["trials"][t.name] = entry
    scored = [e["score"] for e in out["trials"].values() if "score" in e]
    out["all"] = pool(scored) if scored else None
    return out


# ---- offline -----------------------------------------------------------------------------------------------------

def run_offline(trial: Trial, options: list[str]) -> dict:
    """`actseg segment INPUT --channels arms OPTIONS --json ... --quiet` through the CLI's own entry point."""
    from actseg.client.cli.main import main as cli

    with tempfile.TemporaryDirectory(prefix="live-labels-") as tmp:
        out = Path(tmp) / "segment.json"
        argv = ["segment", str(trial.path), "--channels", CHANNELS, *options, "--json", str(out), "--quiet"]
        err = io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stderr(err):
            rc = cli(argv)
        seconds = time.perf_counter() - t0
        if rc != 0 or not out.exists():
            return {"argv": argv, "error": err.getvalue().strip() or f"exit {rc}", "seconds": seconds}
        res = json.loads(out.read_text())
    times = np.asarray(res["map_boundary_times"], dtype=float)
    return {"argv": ["actseg", *argv[:-3]], "seconds": seconds, "stderr": err.getvalue().strip(),
            "map_boundary_times": times.tolist(), "method": res.get("method"),
            "max_segment_s": res.get("max_segment_s"), "dt": res.get("dt"),
            "score": score_times(times, trial.labels, trial.duration)}


# ---- report ------------------------------------------------------------------------------------------------------

def fmt(x, spec: str = ".2f") -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, spec)


def table(results: dict) -> list[str]:
    lines = ["| run | trial | changes | events | hit | FP/s | chance | hit − chance | first delay s, median (max) "
             "| confirmed delay s, median (max) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]

    def row(run, trial, s, live):
        first = delay_text(s.get("first_delay_s", [])) if live else ""
        conf = delay_text(s.get("confirm_delay_s", [])) if live else ""
        lines.append(f"| {run} | {trial} | {s['n_labels']} | {s['n_events']} | {fmt(s['hit_rate'])} | "
                     f"{fmt(s['fp_per_s'])} | {fmt(s['chance'])} | {fmt(s['above_chance'], '+.2f')} | {first} | "
                     f"{conf} |")

    for config, live in results["live"].items():
        run = f"live {config}"
        for name, e in live["trials"].items():
            if "score" in e:
                row(run, name, e["score"], True)
            else:
                lines.append(f"| {run} | {name} | | | refused: {e['rig']['refused']} | | | | | |")
        if live["all"]:
            row(f"**{run}**", "**all**", live["all"], True)
    for variant, per in results["offline"].items():
        run = f"offline `{variant}`"
        scored = []
        for name, e in per.items():
            if "score" in e:
                row(run, name, e["score"], False)
                scored.append(e["score"])
            else:
                lines.append(f"| {run} | {name} | | | failed: {e['error'][:80]} | | | | | |")
        if scored:
            row(f"**{run}**", "**all**", pool(scored), False)
    return lines


def markdown(results: dict) -> str:
    m = results["machine"]
    lines = [f"# Live standing events vs human action labels ({results['date']})", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; commit {results['commit']}.  ",
             f"Command: `{results['command']}` ({results['seconds']:.0f} s).  ",
             f"Live: trials streamed concurrently (one stream each) through `actseg serve` (daemon "
             f"defaults), speed x{results['speed']:g}, {results['batch']} frame(s) per message; channels "
             f"`{CHANNELS}`; hit within ±{WINDOW_S:g} s; chance = 1 − exp(−FP/s · {2 * WINDOW_S:g} s); delays in "
             "seconds of stream time from the labelled change to the first publication / the confirmation of the "
             "event that matches it.", ""]
    lines += table(results)
    lines.append("")
    for config, live in results["live"].items():
        lat = [e["update_latency_ms"]["p99"] for e in live["trials"].values()
               if "update_latency_ms" in e and e["update_latency_ms"]["p99"] is not None]
        resolved = next((e["resolved"] for e in live["trials"].values() if e.get("resolved")), None)
        sub = live["subscriber"]
        notes = [f"update latency p99 ≤ {max(lat):.1f} ms" if lat else "no updates",
                 f"subscriber: {sub['bad_messages']} undecodable, {len(sub['gaps'])} seq gaps"
                 + (f", skipped types {sub['unknown_types']}" if sub["unknown_types"] else "")]
        if resolved:
            noise = resolved["noise_sd"]
            noise = f"{noise:g}" if isinstance(noise, float) else "per channel"
            notes.insert(0, f"resolved: order {resolved['order']}, noise_sd {noise}, coef_var "
                            f"{fmt(resolved['coef_var'], 'g')}, hazard {fmt(resolved['hazard'], '.4g')}, lag "
                            f"{resolved['lag']}, max_hypotheses {resolved['max_hypotheses']}")
        if not any("score" in e for e in live["trials"].values()):
            notes = ["every stream was refused at open"]
        lines.append(f"- live {config}: " + "; ".join(notes) + ".")
    for variant, per in results["offline"].items():
        done = [e for e in per.values() if "score" in e]
        if not done:
            continue
        rates = sorted({f"{1 / e['dt']:g} Hz" for e in done if e.get("dt")})
        caps = sorted({f"{e['max_segment_s']:g} s" for e in done if e.get("max_segment_s") is not None})
        warned = sum(1 for e in done if e.get("stderr"))
        lines.append(f"- offline `{variant}`: {done[0]['method']} at {', '.join(rates)}, segments at most "
                     f"{', '.join(caps)}, {sum(e['seconds'] for e in done):.0f} s for {len(done)} trials"
                     + (f"; {warned} trial(s) printed warnings (in the JSON)" if warned else "") + ".")
    return "\n".join(lines) + "\n"


def figure(results: dict, trials: list[Trial], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(f"live {c}", {n: e for n, e in live["trials"].items()}) for c, live in results["live"].items()]
    rows += [(f"offline {v.replace('segment', '').strip() or 'no options'}", per)
             for v, per in results["offline"].items()]
    fig, axes = plt.subplots(len(trials), 1, figsize=(11, 1.0 + 0.42 * (len(rows) + 1) * len(trials)),
                             squeeze=False)
    for ax, t in zip(axes[:, 0], trials):
        for h in t.labels:
            ax.axvspan(h - WINDOW_S, h + WINDOW_S, color="tab:green", alpha=0.12, lw=0)
            ax.axvline(h, color="tab:green", lw=1.0)
        ax.plot(t.labels, np.full(t.labels.size, len(rows)), "v", color="tab:green", ms=7)
        for a, b, lab in t.segments:
            mid = 0.5 * (a + min(b, t.duration))
            name = ACTIONS[lab - 1] if 1 <= lab <= len(ACTIONS) else str(lab)
            ax.text(mid, len(rows) + 0.35, name, ha="center", va="bottom", fontsize=6.5, color="tab:green")
        for k, (label, per) in enumerate(rows):
            y = len(rows) - 1 - k
            e = per.get(t.name, {})
            s = e.get("score")
            if s is None:
                ax.text(0.2, y, "refused" if "rig" in e else "failed", va="center", fontsize=7, color="tab:red")
                continue
            times = [p["event_s"] for p in s["matched"]] if "matched" in s else [a for a, _ in s["pairs"]]
            all_times = (event_seconds([ev["frame"] for ev in standing_events(e["publications"])], t.dt)
                         if "publications" in e else np.asarray(e["map_boundary_times"]))
            hit = np.isin(np.round(np.asarray(all_times, float), 9), np.round(np.asarray(times, float), 9))
            ax.plot(np.asarray(all_times)[~hit], np.full((~hit).sum(), y), "|", color="0.45", ms=9, mew=1.2)
            ax.plot(np.asarray(all_times)[hit], np.full(hit.sum(), y), "|",
                    color="tab:blue" if label.startswith("live") else "tab:orange", ms=12, mew=2.2)
        ax.set_yticks(range(len(rows) + 1), [lb for lb, _ in rows][::-1] + ["label changes"], fontsize=7.5)
        ax.set_ylim(-0.7, len(rows) + 1.1)
        ax.set_xlim(0, t.duration)
        ax.set_title(f"{t.name}: {t.labels.size} labelled changes, {t.duration:.1f} s", fontsize=9, loc="left")
        ax.tick_params(axis="x", labelsize=7.5)
        ax.grid(axis="x", color="0.92")
    axes[-1, 0].set_xlabel("seconds (stream time)")
    fig.suptitle("Label changes (green, ±0.25 s shaded) vs live standing events and offline MAP boundaries "
                 "(thick: a hit, grey: a false positive)", fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.985))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def machine_info() -> dict:
    from machine import cpu_model      # bench/machine.py (this script's folder is on sys.path)
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version()}


def git_commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DATA, help=f"the shared data folder (default {DATA})")
    p.add_argument("--trials", nargs="+", default=list(TRIALS), metavar="TRIAL",
                   help=f"trials of cmu/subjects13-14 (default: all, {' '.join(TRIALS)})")
    p.add_argument("--configs", nargs="+", default=list(DEFAULT_CONFIGS), choices=list(LIVE_CONFIGS),
                   metavar="CONFIG", help=f"live configurations, of {', '.join(LIVE_CONFIGS)} (default: "
                                         f"{' '.join(DEFAULT_CONFIGS)})")
    p.add_argument("--speed", type=float, default=1.0,
                   help="pacing: 1 = real time (default); 8 = eight times faster, for quick checks")
    p.add_argument("--batch", type=int, default=1, metavar="N",
                   help="frames per message (default 1; a rig sending N-frame packets sends each when its last "
                        "frame is due)")
    p.add_argument("--no-offline", action="store_true", help="skip the offline `actseg segment` rows")
    p.add_argument("--out", type=Path, default=OUT, help=f"output folder (default {OUT})")
    p.add_argument("--date", default=datetime.date.today().isoformat(),
                   help="date in the output file names (default today)")
    args = p.parse_args(argv)
    if not args.speed > 0:
        p.error("--speed must be > 0")
    if args.batch < 1:
        p.error("--batch must be >= 1")
    from actseg.client.daemon_process import DaemonProcess

    t_start = time.perf_counter()
    trials = [load_trial(args.data, name) for name in args.trials]
    for t in trials:
        print(f"{t.name}: {t.T} frames, {t.duration:.1f} s at {1 / t.dt:g} Hz, {t.X.shape[1]} channels, "
              f"{t.labels.size} labelled changes", file=sys.stderr)
    results = {"date": args.date, "machine": machine_info(), "commit": git_commit(),
               "command": " ".join(["python bench/bench_live_labels.py", *(sys.argv[1:] if argv is None else argv)]),
               "speed": args.speed, "batch": args.batch, "window_s": WINDOW_S, "channels": CHANNELS,
               "trials": {t.name: {"T": t.T, "dt": t.dt, "labels_s": t.labels.tolist(), "channels": t.channels}
                          for t in trials},
               "live": {}, "offline": {}}
    if args.configs:
        with DaemonProcess() as daemon:
            for config in args.configs:
                print(f"live {config}: streaming {len(trials)} trials at x{args.speed:g} ...", file=sys.stderr)
                results["live"][config] = run_live(daemon, config, trials, args)
                a = results["live"][config]["all"]
                print(f"  {results['live'][config]['wall_s']:.0f} s" +
                      (f"; hit {a['hit_rate']:.2f} at {a['fp_per_s']:.2f} FP/s" if a else "; every stream refused"),
                      file=sys.stderr)
    if not args.no_offline:
        for variant, options in OFFLINE_VARIANTS.items():
            print(f"offline {variant} ...", file=sys.stderr)
            results["offline"][variant] = {t.name: run_offline(t, options) for t in trials}
    results["seconds"] = time.perf_counter() - t_start
    args.out.mkdir(parents=True, exist_ok=True)
    # a paced-up run measures other delays: it never overwrites the real-time result of the same day
    stem = args.out / (f"live_labels_{args.date}" + ("" if args.speed == 1 else f"_x{args.speed:g}"))
    md = markdown(results)
    stem.with_suffix(".md").write_text(md)
    stem.with_suffix(".json").write_text(json.dumps(results, indent=1, default=_json_default))
    figure(results, trials, stem.with_suffix(".png"))
    print(md)
    print(f"wrote {stem}.md, .json, .png ({results['seconds']:.0f} s)", file=sys.stderr)
    return 0


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


if __name__ == "__main__":
    sys.exit(main())
