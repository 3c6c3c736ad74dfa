#!/usr/bin/env python3
"""The analysis rate's engine saving and self-calibration's effect on other streams (issue 15's two measurable
targets for the live daemon).

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_self_calibration.py               # both parts, ~10-15 min
    .venv/bin/python bench/bench_self_calibration.py --only engine --repeats 7
    .venv/bin/python bench/bench_self_calibration.py --only daemon --streams 30 --calibrating 4 --seconds 60
    .venv/bin/python bench/bench_self_calibration.py --quick                          # short runs, ~4 min

1. Engine time per stream (target: the new defaults need <= 1/4 of the old ones' engine time). One stream of
   L = 30 joint angles at 120 Hz input (bench_engine.SyntheticStream: continuous piecewise cubics, noise s.d.
   0.02 rad). Configurations, all in this process and interleaved (each repeat runs every configuration once,
   the order reversed on every other repeat):
     old      the old daemon defaults (config.PAPER_DEFAULTS): every frame analysed (decimation 1), the paper's
              priors (order 3, noise_sd 0.05, coef_var 160, hazard 1/120), lag 30, max_hypotheses 192
     preset   the new defaults before a calibration: decimation 4 (30 Hz), the movement preset (order 4), lag 45
              analysis frames, max_hypotheses 192 (opened with calibrate=false, so it stays on the preset)
     calib    the new defaults after calibration: the settings run_calibration returns on the data's first 30 s
              of block means (order 3), decimation 4, lag 45, max_hypotheses 192
     selfcal  the new defaults from open, as a daemon stream runs them: preset, then the calibrations at 10, 30,
              90 s of analysis time and their switches (the fits run inline here; their time is reported
              separately, since the daemon runs them in a worker process)
   Steady state (old, preset, calib): --warmup s of input untimed (the hypothesis set full: 192 analysis frames
   are 6.4 s at 30 Hz), then --engine-seconds s timed. selfcal: from open for --selfcal-seconds s.
   Measured twice: through the per-stream pipeline StreamSession.process (service/stream/session.py, what
   `actseg replay --local` runs; one input frame per frames message, as a live rig sends) and through the bare
   engine, OnlineSegmenter.run_finite on the raw frames (old) or on their block means (new; the block means
   computed in the timed part), one second of input per call. Wall time (perf_counter); CPU time alongside.

2. Other streams' latency while calibrations run. A real daemon (client/daemon_process.py, loopback, the daemon's
   defaults, [log] level info for its "calibration started"/"calibration returned" lines). --streams fixed
   streams (opened with order=3, noise_sd, coef_var, hazard: fixed settings, never calibrate; analysed at the
   daemon's default rate) of 30 angles at 120 Hz, paced in real time, one frame per message, phases spread over
   the frame period; plus --calibrating self-calibrating streams (opened with dims, dt and channels only) that
   start --stagger s apart, so that their fits (at 10 s and 30 s of their own stream time, 90 s if --seconds is
   long enough) and switch replays fall inside the run. One subscriber process receives every message.
   Latency = rig wall clock just before the send of the frame that completes an analysis block -> subscriber
   receipt of the update (same host clock), fixed streams only, their first 2 s excluded. Windows:
     fit      from a "calibration started" log line to its "calibration returned" line (the worker process fits)
     switch   from the moment the switch can start (the later of the fit's return and the send of the input
              frame that completes analysis frame S_k - 1) to the subscriber's receipt of the stream's
              `stream_profile` (the switch thread replays the history; the loop applies it)
     quiet    neither, and at least --margin s away from both
   CPU: the daemon process's own utime+stime and its worker processes' (children, from /proc), sampled every
   0.25 s; the CPU seconds each took during the fits and the switches is the sum over samples inside them.

Results: bench/results/self_calibration_<date>.md and .json (--out to change). Not run by the test suite.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import datetime
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve()
BENCH_DIR = HERE.parent
sys.path.insert(0, str(BENCH_DIR))
from machine import cpu_model  # noqa: E402  (bench/machine.py)

L, FPS = 30, 120.0
CHANNELS = [f"angle{i}" for i in range(L)]
WARMUP_S = 2.0            # part 2: each fixed stream's first seconds are not counted


def stream_data(T: int, seed: int) -> np.ndarray:
    from bench_engine import SyntheticStream      # bench/bench_engine.py's generator
    return SyntheticStream(L, seed=seed, fps=FPS).frames(T).copy()


# ============================================================================================== part 1: engine
def _resolved(kind: str, calibrated: dict | None = None):
    from actseg.protocol import StreamSettings
    from actseg.service.daemon.config import PAPER_DEFAULTS, Limits, ModelDefaults
    from actseg.service.stream.settings import resolve_settings
    if kind == "old":
        return resolve_settings(StreamSettings(L, 1 / FPS, CHANNELS), PAPER_DEFAULTS, Limits())
    if kind == "selfcal":
        return resolve_settings(StreamSettings(L, 1 / FPS, CHANNELS), ModelDefaults(), Limits())
    s = resolve_settings(StreamSettings(L, 1 / FPS, CHANNELS, calibrate=False), ModelDefaults(), Limits())
    if kind == "calib":
        s = s.replace(**calibrated)
    return s


def calibrated_settings(X: np.ndarray) -> dict:
    """What a stream's calibration at 30 s returns on these frames (the 'calib' configuration's model)."""
    from actseg.service.stream import self_calibration as selfcal
    from actseg.service.online.decimation import block_means
    A = block_means(X[:int(30 * FPS)], 4)
    out = selfcal.run_calibration("movements", A, 4 / FPS, CHANNELS)
    if out.status != "calibrated":
        raise RuntimeError(f"calibration of the benchmark data failed: {out.message}")
    return out.settings


def describe(s) -> str:
    noise = s.noise_sd
    noise = (f"{float(np.min(noise)):.3g}-{float(np.max(noise)):.3g}" if np.ndim(noise)
             else f"{float(noise):.3g}")
    return (f"decimation {s.decimation}, order {s.order}, noise_sd {noise}, coef_var "
            f"{float(s.coef_var):.3g}, hazard {float(s.hazard):.4g}, lag {s.lag}, R {s.max_hypotheses}")


def run_pipeline(settings, X: np.ndarray, start: int, end: int, fit_clock: list | None = None,
                 batch: int = 1):
    """StreamSession.process, `batch` input frames per frames message; frames [0, start) untimed (start and end
    multiples of batch). (wall s, cpu s, hypotheses at end, switches)."""
    from actseg.protocol import Frames
    from actseg.service.daemon.config import Limits
    from actseg.service.stream.session import StreamSession
    ses = StreamSession("s", settings, Limits())
    ses.open_messages()
    msgs = [Frames("s", i, np.arange(i, i + batch) / FPS, X[i:i + batch]) for i in range(0, end, batch)]
    for m in msgs[:start // batch]:
        ses.process(m)
    if fit_clock is not None:
        fit_clock.clear()
    process = ses.process
    c0, t0 = time.process_time(), time.perf_counter()
    for m in msgs[start // batch:]:
        process(m)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return wall, cpu, ses.seg.n, ses.profile_revision


def run_bare(settings, X: np.ndarray, start: int, end: int, chunk: int = int(FPS)):
    """OnlineSegmenter.run_finite on raw frames (decimation 1) or on block means, one second of input per call."""
    from actseg.service.stream.session import build_segmenter
    from actseg.service.online.decimation import block_means
    m = settings.decimation
    seg = build_segmenter(settings)
    if start:
        W = X[:start] if m == 1 else block_means(X[:start], m)
        seg.run_finite(np.ascontiguousarray(W))
    chunks = [X[i:i + chunk] for i in range(start, end, chunk)]
    c0, t0 = time.process_time(), time.perf_counter()
    if m == 1:
        for C in chunks:
            seg.run_finite(C)
    else:
        for C in chunks:
            seg.run_finite(np.ascontiguousarray(block_means(C, m)))
    return time.perf_counter() - t0, time.process_time() - c0, seg.n


def engine_part(args) -> dict:
    from actseg.service.stream import self_calibration as selfcal
    warm, timed, selfcal_s = int(args.warmup * FPS), int(args.engine_seconds * FPS), int(args.selfcal_seconds * FPS)
    q = int(np.lcm.reduce([4, *args.batch]))
    warm, timed, selfcal_s = (v // q * q for v in (warm, timed, selfcal_s))
    X = stream_data(max(warm + timed, selfcal_s) + 8, seed=15)
    settings = {"old": _resolved("old"), "preset": _resolved("preset")}
    settings["calib"] = _resolved("calib", calibrated_settings(X))
    settings["selfcal"] = _resolved("selfcal")
    # the fits run inline in StreamSession.process; time them so that they can be told apart from the engine
    fit_clock: list = []
    real_fit = selfcal.run_calibration

    def timed_fit(*a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return real_fit(*a, **k)
        finally:
            fit_clock.append((time.perf_counter() - t0, time.process_time() - c0))
    selfcal.run_calibration = timed_fit
    # compile / load the kernels for every configuration first (untimed)
    for name in ("old", "preset", "calib"):
        run_pipeline(settings[name], X, 0, 240)
        run_bare(settings[name], X, 0, 240)
    names = ["old", "preset", "calib", "selfcal"]
    paths = [f"pipeline, {b} frame{'s' if b > 1 else ''}/message" for b in args.batch] + ["bare"]
    res = {n: {p: [] for p in paths} for n in names}
    fits: list = []
    for rep in range(args.repeats):
        order = names if rep % 2 == 0 else names[::-1]
        for name in order:
            if name == "selfcal":
                wall, cpu, n, rev = run_pipeline(settings[name], X, 0, selfcal_s, fit_clock, batch=args.batch[0])
                fits.append([w for w, _ in fit_clock])
                res[name][paths[0]].append({"wall": wall, "cpu": cpu, "fit": sum(w for w, _ in fit_clock),
                                            "fit_cpu": sum(c for _, c in fit_clock), "frames": selfcal_s,
                                            "hypotheses": n, "switches": rev})
            else:
                for b, path in zip(args.batch, paths):
                    wall, cpu, n, _ = run_pipeline(settings[name], X, warm, warm + timed, batch=b)
                    res[name][path].append({"wall": wall, "cpu": cpu, "frames": timed, "hypotheses": n})
                wall, cpu, n = run_bare(settings[name], X, warm, warm + timed)
                res[name]["bare"].append({"wall": wall, "cpu": cpu, "frames": timed, "hypotheses": n})
            print(f"  ... engine repeat {rep + 1} of {args.repeats}: {name} done", file=sys.stderr, flush=True)
    selfcal.run_calibration = real_fit
    return {"settings": {k: describe(v) for k, v in settings.items()}, "runs": res, "fits_s": fits,
            "warmup_s": args.warmup, "engine_seconds": args.engine_seconds, "selfcal_seconds": args.selfcal_seconds}


def _us(r, key="wall", minus=None):
    v = r[key] - (r.get(minus, 0.0) if minus else 0.0)
    return v / r["frames"] * 1e6


def engine_tables(e: dict) -> str:
    out = []
    rows = []
    base, base_cpu, base_best = {}, {}, {}
    for path in e["runs"]["old"]:
        for name in ("old", "preset", "calib", "selfcal"):
            runs = e["runs"][name][path]
            if not runs:
                continue
            variants = [("", None)]
            if name == "selfcal":
                variants = [(" (incl. the inline fits)", None), (" (without the fits: the daemon's engine)", "fit")]
            for label, minus in variants:
                us = np.array([_us(r, "wall", minus) for r in runs])
                cpu = np.array([_us(r, "cpu", minus and "fit_cpu") for r in runs])
                med = float(np.median(us))
                if name == "old":
                    base[path] = med
                ratio = med / base[path]
                if name == "old":
                    base_cpu[path], base_best[path] = float(np.median(cpu)), float(us.min())
                cpu_ratio = float(np.median(cpu)) / base_cpu[path]
                best_ratio = float(us.min()) / base_best[path]
                # ratio per repeat against the same repeat's old run (interleaved pairs)
                pair = [(_us(r, "wall", minus) / _us(o, "wall")) for r, o in zip(runs, e["runs"]["old"][path])]
                rows.append((path, name + label, len(runs), f"{1e6 / med:,.0f}", f"{med:.2f}",
                             f"{us.min():.2f}-{us.max():.2f}", f"{np.median(cpu):.2f}",
                             f"{med * FPS / 1e6 * 1e3:.2f}", f"**{ratio:.3f}**", f"{cpu_ratio:.3f}",
                             f"{best_ratio:.3f}", f"{min(pair):.3f}-{max(pair):.3f}", runs[-1]["hypotheses"]))
    out.append(table(["path", "configuration", "repeats", "input frames/s", "us per input frame (median)",
                      "us (min-max)", "CPU us (median)", "engine ms per s of stream", "ratio to old (median wall)",
                      "ratio (median CPU)", "ratio (best wall)", "ratio per repeat (min-max)", "hypotheses at end"],
                     rows))
    out.append("")
    out.append("Configurations: " + "; ".join(f"**{k}**: {v}" for k, v in e["settings"].items()) +
               f". Steady state: {e['warmup_s']:g} s untimed, then {e['engine_seconds']:g} s of 120 Hz input timed; "
               f"selfcal from open for {e['selfcal_seconds']:g} s (its 'without the fits' row subtracts the "
               "inline fits' wall time, which the daemon spends in its worker process; the switch replays stay in).")
    fits = e["fits_s"]
    if fits and fits[0]:
        per = np.array(fits)
        out.append("")
        out.append("Inline fits of the selfcal runs (s, median over repeats): " +
                   ", ".join(f"calibration {i + 1}: {np.median(per[:, i]):.2f}" for i in range(per.shape[1])))
    return "\n".join(out)


# ============================================================================================== part 2: daemon
def role_rigs(ingest: str, n_fixed: int, n_cal: int, seconds: float, stagger: float, out: str,
              control: bool = False, close_at: float | None = None) -> None:
    """n_fixed fixed-settings streams for the whole run and n_cal self-calibrating streams that start stagger s
    apart (control: the same streams opened with calibrate=false, so they stay on the preset); one frame per
    message, each frame's ts the wall clock just before its send."""
    import zmq
    from actseg.client.rig import RigPublisher
    ctx = zmq.Context()
    rig = RigPublisher(ingest, context=ctx, timeout=120)
    names, starts = [], []
    for k in range(n_fixed):
        names.append(f"fixed{k}")
        rig.open(names[-1], L, 1 / FPS, CHANNELS, order=3, noise_sd=0.05, coef_var=160.0, hazard=1 / 30)
        starts.append(0.0)
    for k in range(n_cal):
        names.append(f"calib{k}")
        # no model settings: preset, then calibrates (control: the preset for good)
        rig.open(names[-1], L, 1 / FPS, CHANNELS, calibrate=False if control else None)
        starts.append(1.0 + k * stagger)
    n_total = int(seconds * FPS)
    data = [stream_data(n_total + 1, seed=100 + k) for k in range(len(names))]
    S = len(names)
    period = 1.0 / FPS
    closer, close_info = None, {}
    if close_at is not None:
        # one more self-calibrating stream on its own socket and thread: it sends from 1 s on and closes at
        # close_at s of its stream time, while its first fit (due at 10 s) is still under way
        crig = RigPublisher(ingest, context=ctx, timeout=120)
        crig.open("closer", L, 1 / FPS, CHANNELS)
        cdata = stream_data(int(close_at * FPS) + 1, seed=99)

        def close_late():
            t_go = time.monotonic() + 1.0
            for i in range(int(close_at * FPS)):
                wait = t_go + i / FPS - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                crig.send("closer", cdata[i], ts=time.time())
            close_info["sent"] = time.time()
            crig.close_stream("closer", timeout=120)
            close_info["answered"] = time.time()
            crig.close()
        closer = threading.Thread(target=close_late, daemon=True)
    print(json.dumps({"ready": True}), flush=True)
    sys.stdin.readline()   # go
    if closer is not None:
        closer.start()
    cpu0 = time.process_time()
    t_start = time.monotonic() + 0.05
    wall_start = time.time() + 0.05
    frames_of = [n_total - int(round(s * FPS)) for s in starts]
    phases = (np.arange(S) / S) * period
    due = np.concatenate([t_start + starts[k] + np.arange(frames_of[k]) * period + phases[k] for k in range(S)])
    who = np.concatenate([np.full(frames_of[k], k) for k in range(S)])
    idx = np.concatenate([np.arange(frames_of[k]) for k in range(S)])
    order = np.argsort(due, kind="stable")
    due_l, who_l, idx_l = due[order].tolist(), who[order].tolist(), idx[order].tolist()
    first_send = [None] * S
    late, j, total = 0.0, 0, len(due_l)
    while j < total:
        now = time.monotonic()
        if due_l[j] > now:
            time.sleep(due_l[j] - now)
            now = time.monotonic()
        while j < total and due_l[j] <= now:
            k, i = who_l[j], idx_l[j]
            late = max(late, now - due_l[j])
            ts = time.time()
            if first_send[k] is None:
                first_send[k] = ts
            rig.send(names[k], data[k][i], ts=ts)
            j += 1
    if closer is not None:
        closer.join()
    profiles = {n: None for n in names}
    close_s = {}
    for n in names:
        c0 = time.monotonic()
        rig.close_stream(n, timeout=120)
        close_s[n] = time.monotonic() - c0
        p = rig.last_profile(n)
        profiles[n] = None if p is None else {"revision": p.revision, "status": p.status, "order": p.order}
    rig.close()
    ctx.term()
    Path(out).write_text(json.dumps({"sent": total, "names": names, "first_send": first_send,
                                     "wall_start": wall_start, "max_send_delay_s": late,
                                     "cpu_s": time.process_time() - cpu0, "rig_profiles": profiles,
                                     "close_s": close_s, "closer": close_info}))


def role_subscriber(publish: str, names: list, out: str) -> None:
    from actseg.client.subscriber import Subscriber
    from actseg.protocol import StreamClosed, StreamProfile, Update
    sub = Subscriber(publish, names, rcvhwm=0, report_gaps=True)
    sub.wait_ready(30)
    print(json.dumps({"ready": True}), flush=True)
    fixed = {n: i for i, n in enumerate(names) if n.startswith("fixed")}
    recv_t, lat, who = [], [], []
    profiles, updates, closed, gaps = [], 0, 0, 0
    cpu0 = None
    while closed < len(names):
        m = sub.recv(timeout=180)
        if m is None:
            break
        if cpu0 is None:
            cpu0 = time.process_time()
        now = time.time()
        if isinstance(m, Update):
            updates += m.p.shape[0]
            i = fixed.get(m.stream)
            if i is not None:
                ok = ~np.isnan(m.ts)
                lat.extend((now - m.ts[ok]).tolist())
                recv_t.extend([now] * int(ok.sum()))
                who.extend([i] * int(ok.sum()))
        elif isinstance(m, StreamProfile):
            profiles.append({"t": now, "stream": m.stream, "revision": m.revision, "status": m.status,
                             "frame": m.frame, "order": m.order, "seconds": m.seconds, "message": m.message})
        elif isinstance(m, StreamClosed):
            closed += 1
        elif getattr(m, "TYPE", "") == "gap":
            gaps += m.lost
    sub.close()
    np.save(out + ".npy", np.array([recv_t, lat, who]))
    Path(out).write_text(json.dumps({"updates": updates, "gaps": gaps, "closed": closed, "profiles": profiles,
                                     "cpu_s": time.process_time() - (cpu0 or 0.0)}))


def _proc_cpu(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _nice(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])
    except (OSError, ValueError, IndexError):
        return None


def _children(pid: int) -> dict:
    """pid -> kind ('worker' for a calibration process, else the program's name) of a process's children."""
    kids = {}
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            for c in Path(f"/proc/{pid}/task/{task}/children").read_text().split():
                try:
                    cmd = Path(f"/proc/{c}/cmdline").read_bytes().replace(b"\0", b" ").decode()
                except OSError:
                    continue
                kids[int(c)] = ("resource_tracker" if "resource_tracker" in cmd else
                                "worker" if "multiprocessing" in cmd or "spawn_main" in cmd else cmd[:60])
    except OSError:
        pass
    return kids


class CpuSampler(threading.Thread):
    def __init__(self, pid: int, every: float = 0.25):
        super().__init__(daemon=True)
        self.pid, self.every = pid, every
        self.samples: list = []      # (wall time, daemon cpu s, {kind: cpu s})
        self.nice: dict = {}         # kind -> nice value seen
        self.stop_flag = threading.Event()

    def run(self):
        kinds: dict = {}
        while not self.stop_flag.is_set():
            kinds.update(_children(self.pid))
            per: dict = {}
            for c, kind in kinds.items():
                nice = _nice(c)           # (a worker renices itself once it has started)
                if nice is not None:
                    self.nice[kind] = nice
                v = _proc_cpu(c)
                if v is not None:
                    per[kind] = per.get(kind, 0.0) + v
            self.samples.append((time.time(), _proc_cpu(self.pid) or 0.0, per))
            self.stop_flag.wait(self.every)


def _log_time(ts: str) -> float:
    return datetime.datetime.strptime(ts, "%Y-%m-%dT%H:%M:%S.%fZ").replace(tzinfo=datetime.timezone.utc).timestamp()


def daemon_run(args, tmp: Path, control: bool, windows: dict | None = None, close_at: float | None = None) -> dict:
    """One run. control: the calibrating streams are opened with calibrate=false; the latency windows are then
    the paired self-calibrating run's (``windows``, seconds from the run's start)."""
    from actseg.client.daemon_process import DaemonProcess
    from actseg.service.stream import self_calibration as selfcal
    n_fixed, n_cal = args.streams, args.calibrating
    cfg = {"limits": {"max_streams": max(256, n_fixed + n_cal), "publish_hwm": 0, "stream_idle_timeout": 0.0},
           "log": {"level": "info"}}
    names = [f"fixed{k}" for k in range(n_fixed)] + [f"calib{k}" for k in range(n_cal)]
    names += [] if close_at is None else ["closer"]
    with DaemonProcess(cfg) as d:
        sub_out = tmp / "sub.json"
        sub = subprocess.Popen([sys.executable, str(HERE), "--role", "subscriber", "--endpoint", d.publish,
                                "--names", ",".join(names), "--out", str(sub_out)], stdout=subprocess.PIPE, text=True)
        assert json.loads(sub.stdout.readline())["ready"]
        rig_out = tmp / "rig.json"
        rig = subprocess.Popen([sys.executable, str(HERE), "--role", "rigs", "--endpoint", d.ingest,
                                "--streams", str(n_fixed), "--calibrating", str(n_cal), "--seconds", str(args.seconds),
                                "--stagger", str(args.stagger), "--out", str(rig_out)]
                               + (["--control"] if control else [])
                               + ([] if close_at is None else ["--close-at", str(close_at)]),
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        assert json.loads(rig.stdout.readline())["ready"]
        sampler = CpuSampler(d.pid)
        sampler.start()
        time.sleep(0.5)
        t0 = time.time()
        rig.stdin.write("go\n")
        rig.stdin.flush()
        rig.wait(timeout=args.seconds * 10 + 180)
        sub.wait(timeout=180)
        t1 = time.time()
        time.sleep(0.3)
        sampler.stop_flag.set()
        sampler.join()
        frames_in = d.metric("actseg_frames_in_total")
        dropped = sum(float(line.split()[-1]) for line in d.metrics_text().splitlines()
                      if line.startswith("actseg_frames_dropped_total{"))
        logs = d.logs()
    rigr = json.loads(rig_out.read_text())
    subr = json.loads(sub_out.read_text())
    recv_t, lat, who = np.load(str(sub_out) + ".npy")
    lat_ms = lat * 1e3
    first_send = dict(zip(rigr["names"], rigr["first_send"]))

    # the calibrations: started / returned from the daemon's log, the switch from the stream's schedule and the
    # subscriber's receipt of its stream_profile
    sched = selfcal.Schedule.for_stream("movements", 4 / FPS)
    started, returned = {}, {}
    for rec in logs:
        if rec.get("msg") == "calibration started":
            started[(rec["stream"], int(rec["calibration"]))] = (_log_time(rec["ts"]), rec.get("frames"))
        elif rec.get("msg") == "calibration returned":
            returned[(rec["stream"], int(rec["calibration"]))] = (_log_time(rec["ts"]), rec.get("status"))
    prof = {(p["stream"], p["revision"]): p for p in subr["profiles"]}
    cals = []
    for (stream, i), (ts, frames) in sorted(started.items(), key=lambda kv: kv[1][0]):
        r = returned.get((stream, i))
        p = prof.get((stream, i + 1))
        due = first_send[stream] + ((sched.at[i] + sched.grace) * 4 - 1) / FPS if first_send.get(stream) else None
        sw0 = None if r is None or due is None else max(r[0], due)
        cals.append({"stream": stream, "index": i, "frames": frames, "started": ts,
                     "returned": None if r is None else r[0], "status": None if r is None else r[1],
                     "fit_s": None if r is None else r[0] - ts, "switch_from": sw0,
                     "profile_received": None if p is None else p["t"],
                     "switch_s": None if (p is None or sw0 is None) else p["t"] - sw0,
                     "profile_status": None if p is None else p["status"],
                     "order_after": None if p is None else p["order"]})
    fit_w = [(c["started"], c["returned"] if c["returned"] is not None else t1) for c in cals]
    sw_w = [(c["switch_from"], c["profile_received"]) for c in cals
            if c["switch_from"] is not None and c["profile_received"] is not None]
    if control:      # the paired self-calibrating run's windows, at the same seconds from the start
        fit_w = [(t0 + a, t0 + b) for a, b in windows["fit"]]
        sw_w = [(t0 + a, t0 + b) for a, b in windows["switch"]]
    rel = {"fit": [(a - t0, b - t0) for a, b in fit_w], "switch": [(a - t0, b - t0) for a, b in sw_w]}
    close_w = []
    if rigr.get("closer"):
        close_w = [(rigr["closer"]["sent"], rigr["closer"]["answered"])]
        fit_w = [w for c, w in zip(cals, fit_w) if c["stream"] != "closer"]

    def inside(t, windows, margin=0.0):
        m = np.zeros(t.shape, bool)
        for a, b in windows:
            m |= (t >= a - margin) & (t <= b + margin)
        return m
    valid = recv_t >= t0 + WARMUP_S + 0.05
    in_fit, in_sw = inside(recv_t, fit_w) & valid, inside(recv_t, sw_w) & valid
    quiet = valid & ~inside(recv_t, fit_w + sw_w, args.margin)

    def stats(mask):
        x = lat_ms[mask]
        if not x.size:
            return {"n": 0, "p50": float("nan"), "p99": float("nan"), "max": float("nan"), "p99_windows": None}
        # p99 over each second of receipt time (the spread of quiet seconds is the yardstick for busy ones)
        sec = np.floor(recv_t[mask] - t0).astype(int)
        per = [float(np.percentile(x[sec == s], 99)) for s in np.unique(sec) if (sec == s).sum() >= 100]
        return {"n": int(x.size), "p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
                "p999": float(np.percentile(x, 99.9)), "max": float(x.max()),
                "p99_windows": (min(per), float(np.median(per)), max(per)) if per else None}
    lat_stats = {"fit": stats(in_fit), "switch": stats(in_sw), "fit or switch": stats(in_fit | in_sw),
                 "quiet": stats(quiet), "all": stats(valid)}
    # every second of the run: [second, samples, p50, p99, max] (ms), to find what a spike coincides with
    sec_all = np.floor(recv_t - t0).astype(int)
    timeline = [[int(k), int((sec_all == k).sum()), *(float(v) for v in np.percentile(lat_ms[sec_all == k], [50, 99])),
                 float(lat_ms[sec_all == k].max())] for k in np.unique(sec_all)]
    if close_w:
        in_close = inside(recv_t, close_w, 0.0) & valid
        lat_stats["close"] = stats(in_close)
        lat_stats["quiet"] = stats(valid & ~inside(recv_t, close_w + fit_w, args.margin))

    # CPU: whole run, and inside the windows (sum of the sample increments whose interval lies inside)
    s = sampler.samples
    kinds = sorted({k for _, _, per in s for k in per})

    def cpu_in(windows, kind=None):
        tot = 0.0
        for (ta, da, pa), (tb, db, pb) in zip(s, s[1:]):
            mid = 0.5 * (ta + tb)
            if any(a <= mid <= b for a, b in windows):
                tot += (db - da) if kind is None else (pb.get(kind, 0.0) - pa.get(kind, 0.0))
        return tot

    def wall_in(windows):
        tot = 0.0
        for (ta, _, _), (tb, _, _) in zip(s, s[1:]):
            if any(a <= 0.5 * (ta + tb) <= b for a, b in windows):
                tot += tb - ta
        return tot
    run_w = [(t0, t1)]
    cpu = {}
    for label, w in (("run", run_w), ("fit", fit_w), ("switch", sw_w)):
        wall = wall_in(w)
        cpu[label] = {"wall_s": wall, "daemon_s": cpu_in(w),
                      **{f"{k}_s": cpu_in(w, k) for k in kinds}}
    return {"control": control, "close_at": close_at, "windows": rel, "timeline": timeline, "close_s": rigr["close_s"], "closer": rigr.get("closer"),
            "streams": n_fixed, "calibrating": n_cal, "seconds": args.seconds, "stagger": args.stagger,
            "sent": rigr["sent"], "processed": int(frames_in), "dropped": int(dropped), "updates": subr["updates"],
            "gaps": subr["gaps"], "rig_max_send_delay_ms": rigr["max_send_delay_s"] * 1e3,
            "rig_cpu": rigr["cpu_s"] / (t1 - t0), "sub_cpu": subr["cpu_s"] / (t1 - t0),
            "latency_ms": lat_stats, "calibrations": cals, "cpu": cpu, "worker_kinds": kinds,
            "nice": sampler.nice,
            "profiles": subr["profiles"], "rig_profiles": rigr["rig_profiles"], "wall_s": t1 - t0,
            "errors": [r for r in logs if r.get("level") in ("ERROR", "CRITICAL", "error", "critical")][:20]}


def daemon_part(args, tmp: Path) -> dict:
    pairs = []
    for k in range(args.pairs):
        a = daemon_run(args, tmp, control=False)
        print(f"  ... daemon pair {k + 1} of {args.pairs}: self-calibrating run done", file=sys.stderr, flush=True)
        b = daemon_run(args, tmp, control=True, windows=a["windows"])
        print(f"  ... daemon pair {k + 1} of {args.pairs}: control run done", file=sys.stderr, flush=True)
        pairs.append({"selfcal": a, "control": b})
    close = None
    if args.close_test:
        short = argparse.Namespace(**{**vars(args), "seconds": 20.0, "calibrating": 0})
        close = daemon_run(short, tmp, control=False, close_at=args.close_test)
        print("  ... daemon close test done", file=sys.stderr, flush=True)
    return {"pairs": pairs, "close_test": close}


def daemon_tables(res: dict) -> str:
    out = []
    rows = []
    for k, pair in enumerate(res["pairs"]):
        for kind in ("selfcal", "control"):
            r = pair[kind]
            for label in ("quiet", "fit", "switch", "all"):
                st = r["latency_ms"][label]
                w = st["p99_windows"]
                rows.append((k + 1, kind, label, st["n"], f"{st['p50']:.2f}", f"{st['p99']:.2f}",
                             f"{st.get('p999', float('nan')):.2f}", f"{st['max']:.2f}",
                             "-" if w is None else f"{w[0]:.1f} / {w[1]:.1f} / {w[2]:.1f}",
                             f"{100 * r['cpu']['run']['daemon_s'] / max(r['cpu']['run']['wall_s'], 1e-9):.0f}%",
                             r["dropped"], r["gaps"]))
    out.append(table(["pair", "run", "window", "latency samples", "p50 ms", "p99 ms", "p99.9 ms", "max ms",
                      "p99 of each second: min / median / max ms", "daemon CPU (run)", "dropped", "seq gaps"], rows))
    out.append("")
    out.append("selfcal = the fixed streams plus self-calibrating streams; control = the same streams with the "
               "self-calibrating ones opened calibrate=false (they stay on the preset), windows at the same seconds "
               "from the start as in the pair's selfcal run. fit / switch / quiet as in the docstring.")
    out.append("")
    for k, pair in enumerate(res["pairs"]):
        out.append(f"### Pair {k + 1}, self-calibrating run\n")
        out.append(_selfcal_run_tables(pair["selfcal"]))
        out.append("")
        closes = pair["selfcal"]["close_s"], pair["control"]["close_s"]
        names = [n for n in closes[0] if n.startswith("calib")]
        out.append("Close (rig's close_stream wall s) of the calibrating streams, selfcal / control run: " +
                   ", ".join(f"{n} {closes[0][n]:.2f} / {closes[1].get(n, float('nan')):.2f}" for n in names))
        out.append("")
    c = res.get("close_test")
    if c is not None:
        out.append(f"### A close while the stream's fit is under way\n")
        rows = []
        for label in ("quiet", "close"):
            st = c["latency_ms"].get(label)
            if st is None:
                continue
            rows.append((label, st["n"], f"{st['p50']:.2f}", f"{st['p99']:.2f}", f"{st['max']:.2f}"))
        out.append(table(["window", "latency samples", "p50 ms", "p99 ms", "max ms"], rows))
        out.append("")
        cl = c.get("closer") or {}
        fits = [x for x in c["calibrations"] if x["stream"] == "closer"]
        out.append(f"{c['streams']} fixed streams, 20 s, plus one self-calibrating stream that closes at "
                   f"{c['close_at']:g} s of its stream time: close answered after "
                   f"{cl.get('answered', float('nan')) - cl.get('sent', float('nan')):.2f} s; its fit: "
                   + ", ".join(f"started {x['started'] - cl.get('sent', 0):+.2f} s from the close, returned "
                               + ("never (logged)" if x["returned"] is None else
                                  f"{x['returned'] - cl.get('sent', 0):+.2f} s") for x in fits)
                   + ". close = fixed streams' updates received between the close's send and its answer.")
        out.append("")
    return "\n".join(out)


def _selfcal_run_tables(r: dict) -> str:
    out = []
    rows = []
    for c in r["calibrations"]:
        rows.append((c["stream"], c["index"] + 1, c["frames"],
                     f"{c['started'] - r['calibrations'][0]['started']:.1f}" if r["calibrations"] else "",
                     "-" if c["fit_s"] is None else f"{c['fit_s']:.2f}", c["status"] or "-",
                     "-" if c["switch_s"] is None else f"{c['switch_s']:.3f}",
                     c["profile_status"] or "-", "-" if c["order_after"] is None else c["order_after"]))
    out.append(table(["stream", "calibration", "window frames", "started at s (from the first)", "fit wall s",
                      "fit status", "switch s (ready -> stream_profile received)", "stream_profile status",
                      "order after"], rows))
    out.append("")
    rows = []
    for label in ("run", "fit", "switch"):
        c = r["cpu"][label]
        wall = max(c["wall_s"], 1e-9)
        rows.append((label, f"{c['wall_s']:.1f}", f"{c['daemon_s']:.2f} ({100 * c['daemon_s'] / wall:.0f}%)",
                     *(f"{c.get(k + '_s', 0.0):.2f} ({100 * c.get(k + '_s', 0.0) / wall:.0f}%)"
                       for k in r["worker_kinds"])))
    out.append(table(["windows", "wall s (union)", "daemon CPU s",
                      *(f"{k} CPU s (nice {r['nice'].get(k)})" for k in r["worker_kinds"])], rows))
    out.append("")
    out.append(f"{r['streams']} fixed streams + {r['calibrating']} self-calibrating streams (starting {r['stagger']:g} s "
               f"apart from 1 s), 30 angles at 120 Hz, {r['seconds']:g} s; frames sent {r['sent']}, processed "
               f"{r['processed']}, dropped {r['dropped']}, sequence gaps {r['gaps']}, rig max send delay "
               f"{r['rig_max_send_delay_ms']:.1f} ms, rig CPU {100 * r['rig_cpu']:.0f}%, subscriber CPU "
               f"{100 * r['sub_cpu']:.0f}%. Calibrations: {len(r['calibrations'])} started, "
               f"{sum(c['returned'] is not None for c in r['calibrations'])} returned, "
               f"{sum(c['profile_status'] == 'calibrated' for c in r['calibrations'])} switched to calibrated settings.")
    if r["errors"]:
        out.append("")
        out.append("Daemon errors: " + "; ".join(json.dumps(e) for e in r["errors"]))
    return "\n".join(out)


# ============================================================================================== main
def table(headers, rows) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--role", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    ap.add_argument("--names", help=argparse.SUPPRESS)
    ap.add_argument("--out", help="results file stem (default bench/results/self_calibration_<date>)")
    ap.add_argument("--only", choices=("engine", "daemon"), help="one part only (default both)")
    ap.add_argument("--streams", type=int, default=30, help="part 2: fixed-settings streams (default 30)")
    ap.add_argument("--calibrating", type=int, default=4, help="part 2: self-calibrating streams (default 4)")
    ap.add_argument("--seconds", type=float, default=60.0,
                    help="part 2: seconds of 120 Hz input per fixed stream (default 60)")
    ap.add_argument("--stagger", type=float, default=5.0,
                    help="part 2: seconds between the self-calibrating streams' starts (default 5)")
    ap.add_argument("--margin", type=float, default=0.25,
                    help="part 2: quiet samples are at least this many seconds from a fit or a switch (default 0.25)")
    ap.add_argument("--repeats", type=int, default=5, help="part 1: interleaved repeats (default 5)")
    ap.add_argument("--engine-seconds", type=float, default=30.0,
                    help="part 1: seconds of 120 Hz input timed per steady-state run (default 30)")
    ap.add_argument("--batch", default="1,4",
                    help="part 1: input frames per frames message through StreamSession.process (default 1,4; a "
                         "live rig sends 1)")
    ap.add_argument("--warmup", type=float, default=10.0, help="part 1: seconds of input before timing (default 10)")
    ap.add_argument("--selfcal-seconds", type=float, default=100.0,
                    help="part 1: seconds of input of the self-calibrating run from open (default 100: 3 switches)")
    ap.add_argument("--control", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--close-at", type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--close-test", type=float, default=11.0, metavar="S",
                    help="part 2: one more run of the fixed streams only (20 s) plus a self-calibrating stream "
                         "that closes at S s of its stream time, while its first fit (due at 10 s) is under way: "
                         "the fixed streams' latency while that close is answered (default 11; 0: skip)")
    ap.add_argument("--pairs", type=int, default=2,
                    help="part 2: interleaved pairs of runs, self-calibrating then control (default 2)")
    ap.add_argument("--quick", action="store_true",
                    help="short: 2 repeats of 10 s, selfcal 40 s; daemon 40 s with 2 calibrating streams")
    args = ap.parse_args(argv)

    args.batch = [int(b) for b in str(args.batch).split(",")]
    if args.role == "rigs":
        role_rigs(args.endpoint, args.streams, args.calibrating, args.seconds, args.stagger, args.out, args.control,
                  args.close_at)
        return 0
    if args.role == "subscriber":
        role_subscriber(args.endpoint, args.names.split(","), args.out)
        return 0
    if args.quick:
        args.repeats, args.engine_seconds, args.selfcal_seconds = 2, 10.0, 40.0
        args.seconds, args.calibrating, args.pairs = 40.0, 2, 1

    date = datetime.date.today().isoformat()
    stem = Path(args.out) if args.out else BENCH_DIR / "results" / f"self_calibration_{date}{'_quick' if args.quick else ''}"
    head = (f"# Self-calibration and analysis-rate benchmark ({date})\n\n"
            f"Machine: {cpu_model()}, {os.cpu_count()} cores, Python {sys.version.split()[0]}, OMP_NUM_THREADS="
            f"{os.environ.get('OMP_NUM_THREADS')}; load average before: "
            f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}\n\n"
            f"Command: `{' '.join(['bench/bench_self_calibration.py'] + sys.argv[1:])}`\n")
    print(head)
    parts, result = [head], {"date": date, "cpu": cpu_model(), "cores": os.cpu_count(), "argv": sys.argv[1:]}
    if args.only in (None, "engine"):
        e = engine_part(args)
        text = ("## 1. Engine time per stream: 30 angles at 120 Hz input, old defaults vs new\n\n" + engine_tables(e))
        print(text + "\n", flush=True)
        parts.append(text)
        result["engine"] = e
    if args.only in (None, "daemon"):
        tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"actseg-selfcal-bench-{os.getpid()}"
        tmp.mkdir(parents=True, exist_ok=True)
        r = daemon_part(args, tmp)
        text = (f"## 2. Fixed streams' publish latency while other streams calibrate (real daemon, loopback)\n\n"
                + daemon_tables(r))
        print(text + "\n", flush=True)
        parts.append(text)
        result["daemon"] = r
    tail = f"Load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    print(tail)
    parts.append(tail)
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".md").write_text("\n\n".join(parts) + "\n")
    stem.with_suffix(".json").write_text(json.dumps(result, indent=1, default=float))
    print(f"\nwritten: {stem.with_suffix('.md')} and .json", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
