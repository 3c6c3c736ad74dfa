"""The accuracy-latency curve of the live service on real data: how well the online output at lag D agrees with
the offline exact segmentation, and how long after a boundary it is announced.

    .venv/bin/python bench/bench_latency.py            # ~1-2 min on 2 cores; writes bench/results/latency_curve.*
    .venv/bin/python bench/bench_latency.py --fps 30   # one rate only

Data: the five CMU exercise routines of /work/shared/data/cmu/subjects13-14 (13_29, 13_30, 13_31, 14_14, 14_20),
shoulder and elbow angles (channel preset "arms", 8 channels, radians), at 30 Hz (every 4th frame) and at the
native 120 Hz. Model: GaussWishartPoly order 3 with the engine defaults (coef_var 160, noise_sd 0.05 rad,
nu = L + 2; there is no calibration module in service/ yet), constant hazard dt / 1 s (1 s mean segments at
either rate). Online: OnlineSegmenter with the daemon's max_hypotheses (192), one pass at the largest lag (q_t(d)
for d <= D does not depend on the engine's lag, so one pass serves every D). Reference: the MAP segmentation of
the exact renewal smoother with the same model and hazard (max segment 10 s; at 30 Hz that changes nothing).
boundary_prob > 0.5 is not used as the reference: the posterior of a clear boundary is spread over neighbouring
frames (at 120 Hz only a handful of frames per trial exceed 0.5 although ~60 boundaries are near-certain).

For each lag D (0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5 s, and 2, 3 s to see where it levels off):
  q_t(D) >= 0.5   the daemon's first rule: frame t - D is a boundary when q_t(D) >= 0.5 (at the end of the stream
                  the last D frames are decided with q_{T-1}); its delay is D. Also scored against the offline
                  boundary_prob > 0.5 frames (the rule's own limit for D -> infinity).
  events          actseg.service.online.boundary_detector.BoundaryEventDetector with its defaults (trigger "scan", window
                  0.5 s, thresholds 0.5): final, confirmed events; delay = first publication of the event -
                  reference boundary (matched pairs), and final publication - reference boundary.
  recent          the same detector with the trigger of issue 7's example (P(r_t < W) >= 0.5), for comparison.
Agreement: precision, recall and F1 of the maximum matching within +-0.1 s (actseg.service.evaluation), pooled
over the trials. Then, at the default lag, a sweep of the window and of on_threshold.
Outputs: latency_curve.md (tables), latency_curve.json (every number), latency_curve.png (F1 vs lag, delays).
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from actseg.client.readers import load_recording
from actseg.service import GaussWishartPoly, OnlineSegmenter
from actseg.service.evaluation import match_boundaries
from actseg.service.offline import RenewalSmoother
from actseg.service.online.boundary_detector import (DEFAULT_LAG_S, DEFAULT_WINDOW_S, BoundaryEventDetector,
                                          EventSettings)

TRIALS = ("13_29", "13_30", "13_31", "14_14", "14_20")
DATA = Path("/work/shared/data/cmu/subjects13-14")
OUT = Path(__file__).resolve().parent / "results"
LAGS_S = (0.0, 0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0)


@dataclass
class Trial:
    name: str
    dt: float
    T: int
    X: np.ndarray = field(repr=False)
    model: object = field(repr=False)
    hazard: float
    Q: np.ndarray            # (T, Dmax+1) online q vectors
    ref: np.ndarray          # offline MAP boundary frames
    ref_half: np.ndarray     # frames with offline boundary_prob > 0.5 (second reference, q_t(D) rule only)
    seconds: dict = field(default_factory=dict)


@dataclass
class Tally:
    """Pooled counts over trials for one configuration."""
    hits: int = 0
    n_machine: int = 0
    n_ref: int = 0
    opened: int = 0
    retracted: int = 0
    publications: int = 0
    first_delay: list = field(default_factory=list)
    final_delay: list = field(default_factory=list)
    duration: float = 0.0
    detector_s: float = 0.0
    frames: int = 0

    def add_match(self, machine_frames, trial: Trial, tol: float, ref: np.ndarray | None = None):
        ref = trial.ref if ref is None else ref
        m = match_boundaries(np.asarray(machine_frames) * trial.dt, ref * trial.dt, tol)
        self.hits += m.hits
        self.n_machine += len(machine_frames)
        self.n_ref += ref.size
        self.duration += trial.T * trial.dt
        return m

    def summary(self) -> dict:
        P = self.hits / self.n_machine if self.n_machine else 0.0
        R = self.hits / self.n_ref if self.n_ref else 0.0
        F = 2 * P * R / (P + R) if P + R else 0.0
        q = lambda a, k: float(np.percentile(a, k)) if len(a) else float("nan")  # noqa: E731
        return {"precision": P, "recall": R, "f1": F, "hits": self.hits, "n_machine": self.n_machine,
                "n_ref": self.n_ref, "opened_per_s": self.opened / self.duration if self.duration else 0.0,
                "retracted_frac": self.retracted / self.opened if self.opened else 0.0,
                "publications_per_event": self.publications / self.opened if self.opened else 0.0,
                "first_delay_median": q(self.first_delay, 50), "first_delay_p90": q(self.first_delay, 90),
                "final_delay_median": q(self.final_delay, 50), "final_delay_p90": q(self.final_delay, 90),
                "us_per_frame": 1e6 * self.detector_s / self.frames if self.frames else float("nan"),
                "first_delays": [round(float(x), 4) for x in self.first_delay]}


_PROFILES: dict = {}


def prepare(name: str, fps: float, args) -> Trial:
    rec = load_recording(args.data / f"{name}.amc", channels=args.channels)
    step = max(1, int(round(1 / (rec.dt * fps))))
    X, dt = rec.X[::step], rec.dt * step
    info = {}
    if args.calibrated:      # type-II ML priors of this recording (actseg.service.calibration, its defaults)
        from actseg.service.calibration import calibrate
        t0 = time.perf_counter()
        if name not in _PROFILES:        # it analyses at its own rate (30 Hz): once per recording
            _PROFILES[name] = calibrate(rec.X, rec.dt).profile
        prof = _PROFILES[name]
        model, hazard = prof.model(X.shape[1], dt), prof.hazard(dt)
        info = {"calibration_s": time.perf_counter() - t0, "order": prof.order,
                "noise_sd_mean": float(np.mean(prof.noise_sd)), "coef_var": prof.coef_var}
    else:
        hazard = dt / args.mean_segment_s
        model = GaussWishartPoly(dims=X.shape[1], order=args.order, dt=dt)
    t0 = time.perf_counter()
    res = RenewalSmoother(model, hazard=hazard, max_segment_len=int(round(args.max_segment_s / dt))).fit(X)
    t1 = time.perf_counter()
    dmax = int(round(max(args.lags) / dt))
    Q = OnlineSegmenter(model, hazard=hazard, lag=dmax, max_hypotheses=args.max_hypotheses).run(X)
    t2 = time.perf_counter()
    return Trial(name, dt, X.shape[0], X, model, hazard, Q, np.asarray(res.map_boundaries, dtype=np.int64),
                 np.flatnonzero(res.boundary_prob > 0.5), {"offline_s": t1 - t0, "online_s": t2 - t1, **info})


def threshold_at_lag(trial: Trial, D: int, tally: Tally, tally_half: Tally, tol: float) -> None:
    """The daemon's first rule, with its end-of-stream flush; scored against both references."""
    Q, T = trial.Q, trial.T
    frames = [b for b in range(1, T - D) if Q[b + D, D] >= 0.5]
    frames += [b for b in range(max(1, T - D), T) if Q[T - 1, T - 1 - b] >= 0.5]
    tally_half.add_match(frames, trial, tol, ref=trial.ref_half)
    m = tally.add_match(frames, trial, tol)
    for i, j in m.pairs:
        b = frames[i]                       # frames are increasing, so sorted index = list index
        emitted = b + D if b + D < T else T - 1
        tally.first_delay.append((emitted - trial.ref[j]) * trial.dt)
        tally.final_delay.append((emitted - trial.ref[j]) * trial.dt)


def run_events(trial: Trial, settings: EventSettings, tally: Tally, tol: float) -> None:
    det = BoundaryEventDetector(settings)
    t0 = time.perf_counter()
    pubs = det.feed_block(0, trial.Q[:, :settings.lag + 1]) + det.flush()
    tally.detector_s += time.perf_counter() - t0
    tally.frames += trial.T
    first, final = {}, {}
    for e in pubs:
        first.setdefault(e.id, e)
        if e.final:
            final[e.id] = e
    confirmed = sorted((e for e in final.values() if e.confirmed), key=lambda e: e.frame)
    tally.opened += len(first)
    tally.retracted += len(first) - len(confirmed)
    tally.publications += len(pubs)
    m = tally.add_match([e.frame for e in confirmed], trial, tol)
    for i, j in m.pairs:
        e = confirmed[i]
        tally.first_delay.append((first[e.id].emitted_at - trial.ref[j]) * trial.dt)
        tally.final_delay.append((e.emitted_at - trial.ref[j]) * trial.dt)


def settings_for(dt: float, lag_s: float, window_s: float, **kw) -> EventSettings:
    return EventSettings.from_seconds(dt, lag_s=lag_s, window_s=window_s, **kw)


def engine_us_per_frame(trial: Trial, D: int, max_hypotheses: int) -> float:
    """What the lag costs the engine: OnlineSegmenter.run at lag D on one trial (best of 2), µs per frame."""
    best = float("inf")
    for _ in range(2):
        seg = OnlineSegmenter(trial.model, hazard=trial.hazard, lag=D, max_hypotheses=max_hypotheses)
        t0 = time.perf_counter()
        seg.run(trial.X)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / trial.T


def curve(trials: list[Trial], args) -> list[dict]:
    rows = []
    timing = next((t for t in trials if t.name == args.timing_trial), trials[0])
    for lag_s in args.lags:
        row = {"lag_s": lag_s, "lag_frames": int(round(lag_s / trials[0].dt))}
        row["engine_us_per_frame"] = engine_us_per_frame(timing, row["lag_frames"], args.max_hypotheses)
        tq, tq_half, te, tr = Tally(), Tally(), Tally(), Tally()
        for tr_ in trials:
            D = int(round(lag_s / tr_.dt))
            threshold_at_lag(tr_, D, tq, tq_half, args.tol)
            run_events(tr_, settings_for(tr_.dt, lag_s, args.window), te, args.tol)
            run_events(tr_, settings_for(tr_.dt, lag_s, args.window, trigger="recent"), tr, args.tol)
        row["q_at_lag"], row["events"], row["recent"] = tq.summary(), te.summary(), tr.summary()
        row["q_at_lag_vs_prob_half"] = tq_half.summary()
        row["window_frames"] = settings_for(trials[0].dt, lag_s, args.window).window
        rows.append(row)
        e = row["events"]
        print(f"  lag {lag_s:4.2f} s: q_t(D) F1 {row['q_at_lag']['f1']:.3f}  events F1 {e['f1']:.3f} "
              f"(first {e['first_delay_median']:.2f}/{e['first_delay_p90']:.2f} s)  recent F1 "
              f"{row['recent']['f1']:.3f}", file=sys.stderr)
    return rows


def sweep(trials: list[Trial], args) -> list[dict]:
    rows = []
    for lag_s in args.sweep_lags:
        for trigger in ("scan", "recent"):
            for window_s in args.sweep_windows:
                for on in args.sweep_on:
                    t = Tally()
                    for tr_ in trials:
                        run_events(tr_, settings_for(tr_.dt, lag_s, window_s, on_threshold=on,
                                                     off_threshold=min(0.2, on), trigger=trigger), t, args.tol)
                    summary = t.summary()
                    del summary["first_delays"]          # (kept for the curve only)
                    rows.append({"lag_s": lag_s, "trigger": trigger, "window_s": window_s, "on_threshold": on,
                                 **summary})
    return rows


def fmt(x, spec=".3f"):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def defaults_section(results: dict, args) -> list[str]:
    """The choice of defaults and what it costs, in numbers from this run."""
    out = ["## Defaults and what they cost", "",
           f"`EventSettings.from_seconds(dt)`: lag {DEFAULT_LAG_S:g} s, window {DEFAULT_WINDOW_S:g} s (a boundary is "
           "one event within ±W/2 = ±0.25 s, the paper's matching window), on/confirm thresholds 0.5, trigger "
           "\"scan\". The first publication of an event does not wait for the lag (it comes when the data make the "
           "boundary probable: median 0.1-0.3 s after it, see the delay columns), so the lag buys accuracy of the "
           "final answer and costs only the time to the final publication and the engine's O(D²) lag table. The "
           "window and on_threshold rows below are from the sweep at the default lag (trigger scan).", ""]
    for fps_key, block in results["rates"].items():
        rows = {r["lag_s"]: r for r in block["curve"]}
        d = rows.get(DEFAULT_LAG_S)
        if d is None:
            continue
        e = d["events"]
        line = (f"- {fps_key}: at {DEFAULT_LAG_S:g} s events F1 {e['f1']:.3f} (P {e['precision']:.3f}, R "
                f"{e['recall']:.3f}) vs {d['q_at_lag']['f1']:.3f} for q_t(D) ≥ 0.5; first publication median "
                f"{e['first_delay_median']:.2f} s (p90 {e['first_delay_p90']:.2f} s), final "
                f"{e['final_delay_median']:.2f} s; {100 * e['retracted_frac']:.0f}% of opened events retracted, "
                f"{e['publications_per_event']:.1f} publications per event.")
        for other in (0.75, 1.0, 3.0):
            o = rows.get(other)
            if o is not None and other != DEFAULT_LAG_S:
                line += (f" Lag {other:g} s: F1 {o['events']['f1']:.3f} ({o['events']['f1'] - e['f1']:+.3f}), final "
                         f"{o['events']['final_delay_median']:.2f} s.")
        lo = rows.get(0.25)
        if lo is not None:
            line += (f" Engine: {d['engine_us_per_frame']:.0f} µs/frame at {DEFAULT_LAG_S:g} s vs "
                     f"{lo['engine_us_per_frame']:.0f} at 0.25 s.")
        out.append(line)
        sw = [r for r in block["sweep"] if r["lag_s"] == DEFAULT_LAG_S and r["trigger"] == "scan"]
        by_w = [r for r in sw if r["on_threshold"] == 0.5]
        by_on = [r for r in sw if r["window_s"] == DEFAULT_WINDOW_S]
        if by_w:
            out.append("  - window (on 0.5): " + "; ".join(
                f"{r['window_s']:g} s F1 {r['f1']:.3f}, {100 * r['retracted_frac']:.0f}% retracted" for r in by_w))
        if by_on:
            out.append(f"  - on_threshold (window {DEFAULT_WINDOW_S:g} s): " + "; ".join(
                f"{r['on_threshold']:g} F1 {r['f1']:.3f}, {100 * r['retracted_frac']:.0f}% retracted, first "
                f"publication median {r['first_delay_median']:.2f} s" for r in by_on))
    return out + [""]


def model_text(results: dict, args) -> str:
    if not args.calibrated:
        return (f"GaussWishartPoly order {args.order} with the engine's default priors (coef_var 160, noise_sd "
                f"0.05 rad), constant hazard dt/{args.mean_segment_s:g} s")
    first = next(iter(results["rates"].values()))["trial_seconds"]
    per = "; ".join(f"{k}: order {v['order']}, noise_sd {v['noise_sd_mean']:.4f} rad (mean), coef_var "
                    f"{v['coef_var']:.3g}" for k, v in first.items())
    return ("priors and order calibrated per recording by actseg.service.calibration.calibrate (its defaults: "
            f"movements granularity, type-II ML of the renewal evidence at 30 Hz, hazard dt/1 s) — {per}")


def markdown(results: dict, args) -> str:
    out = ["# Accuracy–latency curve (bench/bench_latency.py)", "",
           f"CMU subjects 13/14 ({', '.join(args.trials)}), arms (8 channels), {model_text(results, args)}, "
           f"online max_hypotheses {args.max_hypotheses}. Reference: MAP segmentation of the exact renewal smoother "
           f"(same model and hazard). Agreement: maximum matching within ±{args.tol:g} s, pooled over the trials. "
           f"Events: BoundaryEventDetector, window {args.window:g} s, on/confirm threshold 0.5, final confirmed "
           "events only; delays over matched pairs (first = first publication, final = final publication).", "",
           f"Machine: {results['machine']}; command: `{results['command']}`; {results['seconds']:.0f} s in total.", ""]
    out += defaults_section(results, args)
    for fps_key, block in results["rates"].items():
        rows = block["curve"]
        out += [f"## {fps_key} ({block['n_ref']} reference boundaries in {block['duration_s']:.0f} s; "
                f"offline boundary_prob > 0.5 on {block['n_prob_gt_half']} frames)", "",
                "| lag (s) | W (frames) | q_t(D)≥0.5 P | R | F1 | events P | R | F1 | first delay median | p90 | "
                "final delay median | opened/s | retracted | pubs/event | issue-7 trigger F1 | q_t(D) F1 vs prob>0.5 "
                "| engine µs/frame |",
                "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            q, e, rc = r["q_at_lag"], r["events"], r["recent"]
            out.append(f"| {r['lag_s']:g} | {r['window_frames']} | {fmt(q['precision'])} | {fmt(q['recall'])} | "
                       f"**{fmt(q['f1'])}** | {fmt(e['precision'])} | {fmt(e['recall'])} | **{fmt(e['f1'])}** | "
                       f"{fmt(e['first_delay_median'], '.2f')} s | {fmt(e['first_delay_p90'], '.2f')} s | "
                       f"{fmt(e['final_delay_median'], '.2f')} s | {e['opened_per_s']:.2f} | "
                       f"{100 * e['retracted_frac']:.0f}% | {e['publications_per_event']:.1f} | {fmt(rc['f1'])} | "
                       f"{fmt(r['q_at_lag_vs_prob_half']['f1'])} | {r['engine_us_per_frame']:.0f} |")
        out += ["", "Sweep of the event settings (events F1, first-publication delay, retracted share of the "
                "opened events, detector cost):", "",
                "| lag (s) | trigger | window (s) | on_threshold | P | R | F1 | first delay median | p90 | "
                "retracted | opened/s | µs/frame |", "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for r in block["sweep"]:
            out.append(f"| {r['lag_s']:g} | {r['trigger']} | {r['window_s']:g} | {r['on_threshold']:g} | "
                       f"{fmt(r['precision'])} | {fmt(r['recall'])} | **{fmt(r['f1'])}** | "
                       f"{fmt(r['first_delay_median'], '.2f')} s | {fmt(r['first_delay_p90'], '.2f')} s | "
                       f"{100 * r['retracted_frac']:.0f}% | {r['opened_per_s']:.2f} | "
                       f"{fmt(r['us_per_frame'], '.0f')} |")
        out.append("")
    return "\n".join(out)


def figure(results: dict, path: Path, args) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from actseg.client.plotting import style
    style.apply(plt)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(8.6, 3.4), gridspec_kw={"width_ratios": [1, 1.15]})
    dashes = {0: "-", 1: "--"}
    for k, (fps_key, block) in enumerate(results["rates"].items()):
        rows = block["curve"]
        lags = [r["lag_s"] for r in rows]
        ls = dashes.get(k, ":")
        ax1.plot(lags, [r["events"]["f1"] for r in rows], ls, marker="o", ms=3.5, color=style.PALETTE[0],
                 label=f"events, {fps_key}")
        ax1.plot(lags, [r["q_at_lag"]["f1"] for r in rows], ls, marker="s", ms=3.5, color=style.PALETTE[1],
                 label=f"q_t(D) ≥ 0.5, {fps_key}")
        ax1.plot(lags, [r["recent"]["f1"] for r in rows], ls, marker="^", ms=3, color=style.PALETTE[2],
                 alpha=0.8, label=f"P(r_t<W) trigger (issue 7), {fps_key}")
    ax1.axvline(args.default_lag, color="0.6", lw=0.8, zorder=0)
    ax1.text(args.default_lag, 0.02, " default", color="0.4", fontsize=7)
    ax1.set_xlabel("lag D (s)")
    ax1.set_ylabel(f"F1 vs offline MAP (±{args.tol:g} s)")
    ax1.set_ylim(0, 1)
    ax1.legend(loc="lower right", bbox_to_anchor=(1.0, 0.22), fontsize=6.5)
    ax1.set_title("Agreement with the offline exact segmentation")
    # delay distribution of the events' first publication per lag and rate; the q_t(D) rule's delay is D
    keys = list(results["rates"])
    offs = np.linspace(-0.06, 0.06, len(keys)) if len(keys) > 1 else [0.0]
    for k, (fps_key, off) in enumerate(zip(keys, offs)):
        rows = [r for r in results["rates"][fps_key]["curve"] if r["events"]["first_delays"]]
        pos = [r["lag_s"] + off for r in rows]
        colour = style.PALETTE[0] if k == 0 else style.PALETTE[5]
        ax2.boxplot([r["events"]["first_delays"] for r in rows], positions=pos, widths=0.1, whis=(10, 90),
                    showfliers=False, manage_ticks=False, patch_artist=True,
                    boxprops={"facecolor": colour, "alpha": 0.5, "lw": 0.6}, medianprops={"color": "k", "lw": 1},
                    whiskerprops={"lw": 0.6}, capprops={"lw": 0.6})
        ax2.plot([], [], "s", color=colour, alpha=0.5, label=f"events, first publication, {fps_key}")
        ax2.plot([r["lag_s"] for r in rows], [r["events"]["final_delay_median"] for r in rows], dashes.get(k, ":"),
                 color="0.35", lw=0.9, label=f"events, final publication (median), {fps_key}")
    xs = np.array([0, max(args.lags)])
    ax2.plot(xs, xs, color=style.PALETTE[1], lw=1, label="q_t(D) rule: delay = D")
    ax2.axvline(args.default_lag, color="0.6", lw=0.8, zorder=0)
    ax2.set_xlabel("lag D (s)")
    ax2.set_ylabel("delay after the offline boundary (s)")
    ax2.set_xlim(-0.15, max(args.lags) + 0.15)
    ax2.set_title("Delay after the boundary (matched events)")
    ax2.legend(loc="upper left", fontsize=6.5, title="boxes 25–75 %, whiskers 10–90 %", title_fontsize=6.5)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def machine() -> str:
    import os

    from machine import cpu_model
    return f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=DATA)
    p.add_argument("--trials", nargs="+", default=list(TRIALS))
    p.add_argument("--channels", default="arms")
    p.add_argument("--fps", nargs="+", type=float, default=[30.0, 120.0])
    p.add_argument("--order", type=int, default=3)
    p.add_argument("--calibrated", action="store_true",
                   help="priors and order from actseg.service.calibration.calibrate per recording (instead of order "
                        "3 with the engine defaults); writes latency_curve_calibrated.*")
    p.add_argument("--mean-segment-s", type=float, default=1.0, help="hazard = dt / this")
    p.add_argument("--max-hypotheses", type=int, default=192)
    p.add_argument("--max-segment-s", type=float, default=10.0, help="offline reference: longest segment")
    p.add_argument("--lags", nargs="+", type=float, default=list(LAGS_S))
    p.add_argument("--window", type=float, default=DEFAULT_WINDOW_S, help="event window W (s)")
    p.add_argument("--tol", type=float, default=0.1, help="matching window (s)")
    p.add_argument("--default-lag", type=float, default=DEFAULT_LAG_S, help="marked in the figure (s)")
    p.add_argument("--sweep-lags", nargs="+", type=float, default=[0.75, DEFAULT_LAG_S])
    p.add_argument("--sweep-windows", nargs="+", type=float, default=[0.1, 0.25, 0.33, 0.5, 0.75])
    p.add_argument("--sweep-on", nargs="+", type=float, default=[0.3, 0.5, 0.7])
    p.add_argument("--timing-trial", default="14_14", help="trial for the engine's cost per lag")
    p.add_argument("--out-dir", type=Path, default=OUT)
    args = p.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    results = {"machine": machine(),
               "command": " ".join([".venv/bin/python bench/bench_latency.py", *(argv or sys.argv[1:])]),
               "rates": {}}
    for fps in args.fps:
        key = f"{fps:g} Hz"
        print(f"{key}:", file=sys.stderr)
        trials = []
        for name in args.trials:
            tr = prepare(name, fps, args)
            trials.append(tr)
            print(f"  {name}: T={tr.T}, {tr.ref.size} MAP boundaries, offline {tr.seconds['offline_s']:.1f} s, "
                  f"online {tr.seconds['online_s']:.1f} s", file=sys.stderr)
        results["rates"][key] = {
            "curve": curve(trials, args), "sweep": sweep(trials, args),
            "n_ref": int(sum(t.ref.size for t in trials)), "duration_s": float(sum(t.T * t.dt for t in trials)),
            "n_prob_gt_half": int(sum(t.ref_half.size for t in trials)),
            "trial_seconds": {t.name: t.seconds for t in trials}}
    results["seconds"] = time.perf_counter() - t_start
    md = markdown(results, args)
    stem = "latency_curve_calibrated" if args.calibrated else "latency_curve"
    (args.out_dir / f"{stem}.md").write_text(md + "\n")
    (args.out_dir / f"{stem}.json").write_text(json.dumps(results, indent=1))
    figure(results, args.out_dir / f"{stem}.png", args)
    print(md)
    print(f"\nwrote {args.out_dir}/{stem}.md, .json, .png ({results['seconds']:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
