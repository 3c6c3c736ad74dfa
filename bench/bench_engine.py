"""Online engine speed: frames/s on one core of
`OnlineSegmenter(GaussWishartPoly(dims=L, order=K), hazard=1/120, lag=30, max_hypotheses=H).run(X)`
for L in {3, 10, 30, 60}, K in {0, 3, 4}, H in {64, 256, 1024}, with the memory per stream, and the same data
through published BOCD peers side by side (issue 2, "Speed").

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_engine.py            # full table, ~3-5 min
    .venv/bin/python bench/bench_engine.py --quick                      # a few cells, < 1 min
    .venv/bin/python bench/bench_engine.py --cells 30:3:256,10:3:256    # L:K:H, '*' for all of a field
    .venv/bin/python bench/bench_engine.py --no-peers

Data: synthetic joint-angle traces at 120 Hz, continuous piecewise cubics with segments of 0.5-1.5 s and white
noise of s.d. 0.02 (radians), a fixed seed per L. Protocol per cell: absorb H + 200 frames first (untimed), so
the hypothesis set is full (n = H) and numba has compiled or loaded its cache; take the filter state
(`get_state`); then time `run()` on the next N frames, each repeat on a fresh copy of that same state
(`from_state`), so every repeat does the same work. N is chosen from a short probe so that a repeat takes about
--seconds. Reported: the best of --repeats by wall clock (time.perf_counter) and, separately, by this process's
CPU time (time.process_time): on a shared machine the CPU number is the steadier one, and a wall number much
below it means the core was busy with something else.

Memory per stream: "arrays" = bytes of the segmenter's arrays once full (sum of nbytes of seg._stats plus the
weight, run-length, scratch, move and lag-ring arrays; the model object, shared by streams, not counted);
"traced peak" = tracemalloc's peak while one segmenter is built and fed its first H + 200 frames in 120-frame
blocks (includes the compiled kernels' per-call scratch and the returned q blocks).

Peers (see bench/peers/README.md): run by their own venv's python (bench/.peers-venv, benchmark-only, never a
project dependency) on the same frames, each with the closest equivalent of the order-0 model; they are much
slower, so fewer frames are timed, after the same 256-frame warm-up.

Results go to bench/results/engine_<date>.md (and .json); --quick / --cells runs to engine_<date>_quick.md /
engine_<date>_cells.md, so a partial run never overwrites the full table.
"""
from __future__ import annotations

import os

# Single core: set before numpy/numba load their thread pools (the compiled kernels themselves are serial).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import datetime
import gc
import json
import math
import platform
import subprocess
import sys
import tempfile
import time
import tracemalloc
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from actseg.service import GaussWishartPoly, OnlineSegmenter
from machine import cpu_model  # bench/machine.py (this script's folder is on sys.path)

BENCH_DIR = Path(__file__).resolve().parent
REPO = BENCH_DIR.parent
RESULTS_DIR = BENCH_DIR / "results"
PEERS_DIR = BENCH_DIR / "peers"
DEFAULT_PEERS_PYTHON = BENCH_DIR / ".peers-venv" / "bin" / "python"

FPS = 120.0
HAZARD = 1 / 120
LAG = 30
NOISE_SD = 0.02          # of the synthetic data (the model keeps its default prior noise_sd = 0.05)
SEG_SECONDS = (0.5, 1.5)
WARMUP_EXTRA = 200       # warm-up = H + this many frames: the hypothesis set is full before timing starts
PROBE_FRAMES = 200

DIMS = (3, 10, 30, 60)
ORDERS = (0, 3, 4)
HYPOTHESES = (64, 256, 1024)
TARGETS = {(30, 3, 256): 10_000, (10, 3, 256): 40_000}     # frames/s, issue 2
QUICK_CELLS = [(3, 0, 64), (10, 3, 256), (30, 3, 256), (60, 3, 256)]

PEERS = ("changepoint", "bayesian-changepoint", "multivariate-bocd")
PEER_H = 256
PEER_WARMUP = 256


# ---- data ---------------------------------------------------------------------------------------------------
class SyntheticStream:
    """Continuous piecewise-cubic traces (L channels) plus white noise, generated segment by segment from one
    seeded generator, so that a longer request extends the same frames (a warmed-up state stays valid)."""

    def __init__(self, L: int, seed: int | None = None, fps: float = FPS, noise_sd: float = NOISE_SD):
        self.L, self.fps, self.noise_sd = L, fps, noise_sd
        self._rng = np.random.default_rng(1000 + L if seed is None else seed)
        self._level = self._rng.normal(0.0, 0.5, L)
        self._parts: list[np.ndarray] = []
        self.boundaries: list[int] = []
        self._T = 0
        self._X = np.empty((0, L))

    def frames(self, T: int) -> np.ndarray:
        rng = self._rng
        while self._T < T:
            n = int(round(rng.uniform(*SEG_SECONDS) * self.fps))
            t = (np.arange(n) / self.fps)[:, None]
            vel, acc, jerk = rng.normal(0.0, 1.0, (3, self.L)) * np.array([1.0, 2.0, 2.0])[:, None]
            seg = self._level + vel * t + acc * t ** 2 + jerk * t ** 3
            self._level = seg[-1].copy()
            self.boundaries.append(self._T)
            self._parts.append(seg + rng.normal(0.0, self.noise_sd, seg.shape))
            self._T += n
        if self._X.shape[0] < T:
            self._X = np.concatenate(self._parts)
        return self._X[:T]


# ---- one cell -----------------------------------------------------------------------------------------------
@dataclass
class Cell:
    L: int
    K: int
    H: int | None                 # None: exact (unbounded)
    frames: int = 0
    repeats: int = 0
    wall_s: float = math.nan      # best repeat
    cpu_s: float = math.nan       # best repeat
    median_wall_s: float = math.nan
    hypotheses: int = 0           # when timing starts
    hypotheses_end: int = 0       # when it ends (grows in exact mode)
    array_bytes: int = 0
    traced_peak_bytes: int = 0
    update_fps: float = math.nan  # update() frame by frame (only measured for the target cells)
    warmup: int = 0

    @property
    def fps_wall(self) -> float:
        return self.frames / self.wall_s

    @property
    def fps_cpu(self) -> float:
        return self.frames / self.cpu_s

    @property
    def target(self) -> int | None:
        return TARGETS.get((self.L, self.K, self.H))


def segmenter_array_bytes(seg: OnlineSegmenter) -> int:
    """Bytes of the per-stream arrays: the model's statistics for every slot plus the filter's own arrays."""
    total = sum(a.nbytes for a in seg._stats.values())
    for name in ("_logw", "_runlen", "_logpred", "_rel", "_moves", "_ring"):
        total += getattr(seg, name).nbytes
    return int(total)


def new_segmenter(model, H):
    return OnlineSegmenter(model, hazard=HAZARD, lag=LAG, max_hypotheses=H)


def warm_up_traced(model, H, X, block=120):
    """Feed the first frames in daemon-sized blocks under tracemalloc; returns (segmenter, traced peak)."""
    gc.collect()
    tracemalloc.start()
    try:
        seg = new_segmenter(model, H)
        for a in range(0, X.shape[0], block):
            seg.run(X[a:a + block])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return seg, int(peak)


def time_run(model, state, X) -> tuple[float, float, OnlineSegmenter]:
    """One timed run() on a fresh copy of the filter state: (wall seconds, CPU seconds, the segmenter after)."""
    seg = OnlineSegmenter.from_state(model, state, hazard=HAZARD)
    gc.collect()
    gc.disable()
    try:
        w0, c0 = time.perf_counter(), time.process_time()
        seg.run(X)
        w1, c1 = time.perf_counter(), time.process_time()
    finally:
        gc.enable()
    return w1 - w0, c1 - c0, seg


def time_update(model, state, X) -> float:
    """update() one frame at a time (the per-message path of a daemon), frames/s by wall clock."""
    seg = OnlineSegmenter.from_state(model, state, hazard=HAZARD)
    w0 = time.perf_counter()
    for x in X:
        seg.update(x)
    return X.shape[0] / (time.perf_counter() - w0)


def warm_kernels() -> None:
    """Compile (or load from numba's cache) every kernel once, before anything is timed or traced."""
    X = SyntheticStream(2, seed=0).frames(80)
    for H in (8, None):
        seg = new_segmenter(GaussWishartPoly(dims=2, order=1), H)
        seg.run(X[:60])
        for x in X[60:]:
            seg.update(x)


def bench_cell(L, K, H, stream: SyntheticStream, seconds: float, repeats: int, min_frames: int,
               max_frames: int, warmup: int | None = None, frames: int | None = None,
               with_update: bool = False) -> Cell:
    model = GaussWishartPoly(dims=L, order=K)
    warm = (H + WARMUP_EXTRA) if warmup is None else warmup
    cell = Cell(L, K, H, warmup=warm)
    seg, cell.traced_peak_bytes = warm_up_traced(model, H, stream.frames(warm))
    if H is not None and seg.n != H:
        raise RuntimeError(f"warm-up left {seg.n} hypotheses, expected a full set of {H}")
    cell.hypotheses = seg.n
    cell.array_bytes = segmenter_array_bytes(seg)
    state = seg.get_state()
    if frames is None:
        probe = stream.frames(warm + PROBE_FRAMES)[warm:]
        w, c, _ = time_run(model, state, probe)
        frames = int(seconds * PROBE_FRAMES / max(min(w, c), 1e-9))   # min: a busy core inflates wall time
        frames = max(min_frames, min(max_frames, frames))
    X = stream.frames(warm + frames)[warm:]
    walls, cpus = [], []
    for _ in range(repeats):
        w, c, after = time_run(model, state, X)
        walls.append(w)
        cpus.append(c)
    cell.hypotheses_end = after.n
    cell.final_posterior = after.run_length_probs()    # not a field: stays out of the JSON
    cell.frames, cell.repeats = frames, repeats
    cell.wall_s, cell.cpu_s, cell.median_wall_s = min(walls), min(cpus), float(np.median(walls))
    if with_update:
        cell.update_fps = time_update(model, state, X[:min(frames, 5000)])
    return cell


# ---- peers --------------------------------------------------------------------------------------------------
@dataclass
class PeerRow:
    L: int
    name: str
    version: str
    model: str
    hypotheses: str
    frames: int
    fps_wall: float
    fps_cpu: float
    note: str = ""
    posterior_diff: float = math.nan   # max |P(r_t = k)| difference from actseg K=0 exact at the last frame


def posterior_difference(p: np.ndarray, q: np.ndarray) -> float:
    """Largest difference between two run-length posteriors (missing run lengths count as probability 0)."""
    n = max(p.shape[0], q.shape[0])
    a, b = np.zeros(n), np.zeros(n)
    a[:p.shape[0]], b[:q.shape[0]] = p, q
    return float(np.max(np.abs(a - b))) if np.all(np.isfinite(a)) else math.nan


def run_peers(python: Path, dims, frames: int, streams: dict, time_limit: float, log) -> list[PeerRow]:
    rows: list[PeerRow] = []
    need = PEER_WARMUP + frames
    version = _actseg_version()
    with tempfile.TemporaryDirectory(prefix="actseg-peers-") as tmp:
        for L in dims:
            stream = streams.setdefault(L, SyntheticStream(L))
            path = Path(tmp) / f"X{L}.npz"
            np.savez(path, X=stream.frames(need))
            # actseg on exactly these frames: the peers' order-0 model, bounded and exact, and the project's K=3
            exact = None
            for K, H in ((0, PEER_H), (0, None), (3, PEER_H)):
                c = bench_cell(L, K, H, stream, 0.0, 5, 0, 0, warmup=PEER_WARMUP, frames=frames)
                if (K, H) == (0, None):
                    exact = c.final_posterior
                label = f"K={K}, " + ("exact" if H is None else f"H={H}")
                hyp = f"{c.hypotheses_end} (unbounded)" if H is None else f"{c.hypotheses_end} (max {H})"
                rows.append(PeerRow(L, "actseg", version, f"GaussWishartPoly {label}", hyp, frames, c.fps_wall,
                                    c.fps_cpu, "best of 5"))
            for peer in PEERS:
                cmd = [str(python), str(PEERS_DIR / "run_peer.py"), peer, "--data", str(path),
                       "--warmup", str(PEER_WARMUP), "--frames", str(frames), "--max-run", str(PEER_H),
                       "--hazard", repr(HAZARD), "--time-limit", repr(time_limit),
                       "--posterior-out", str(Path(tmp) / "posterior.npy")]
                (Path(tmp) / "posterior.npy").unlink(missing_ok=True)
                log(f"  peer {peer}, L={L} ...")
                try:
                    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=time_limit * 3 + 120,
                                          env={**os.environ, "OMP_NUM_THREADS": "1"})
                except subprocess.TimeoutExpired:
                    rows.append(PeerRow(L, peer, "?", "", "", 0, math.nan, math.nan, "timed out"))
                    continue
                if proc.returncode != 0:
                    tail = (proc.stderr.strip().splitlines() or ["?"])[-1][:160]
                    rows.append(PeerRow(L, peer, "?", "", "", 0, math.nan, math.nan, f"failed: {tail}"))
                    continue
                r = json.loads(proc.stdout.strip().splitlines()[-1])
                notes = ["1 run"]
                if r["truncated"]:
                    notes.append(f"stopped after {time_limit:.0f} s")
                if not r["finite"]:
                    notes.append(r["problem"])
                hyp = (f"{r['hypotheses_end']} (max {PEER_H})" if r["bounded"]
                       else f"{r['hypotheses_end']} (unbounded)")
                diff = math.nan
                if r.get("posterior_saved") and not r["truncated"] and exact is not None:
                    diff = posterior_difference(np.load(Path(tmp) / "posterior.npy"), exact)
                rows.append(PeerRow(L, peer, r["version"], r["model"], hyp, r["frames"], r["fps_wall"],
                                    r["fps_cpu"], "; ".join(notes), diff))
    return rows


# ---- machine and report -------------------------------------------------------------------------------------
def _actseg_version() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "describe", "--always", "--dirty"], capture_output=True,
                             text=True, timeout=10)
        return out.stdout.strip() or "?"
    except (OSError, subprocess.SubprocessError):
        return "?"


def machine_info() -> dict:
    import numba
    import scipy

    dirty = ""
    try:
        out = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--", "service"],
                             capture_output=True, text=True, timeout=10)
        dirty = "yes" if out.stdout.strip() else "no"
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
        "numpy": np.__version__, "scipy": scipy.__version__, "numba": numba.__version__,
        "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", ""), "commit": _actseg_version(),
        "service_uncommitted_changes": dirty, "load_average_start": os.getloadavg(),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
    }


def _fmt_int(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{x:,.0f}"


def _kb(b: int) -> str:
    return f"{b / 1024:,.0f}" if b >= 10 * 1024 else f"{b / 1024:,.1f}"


def engine_table(cells: list[Cell]) -> str:
    head = ("| L | K | H | frames timed | frames/s (wall, best) | frames/s (CPU, best) | µs/frame (CPU) | "
            "arrays/stream (kB) | traced peak (kB) | target |")
    lines = [head, "|---:|---:|---:|---:|---:|---:|---:|---:|---:|:---|"]
    for c in cells:
        tgt = ""
        if c.target:
            ok = "met" if c.fps_wall >= c.target else ("met on CPU time only" if c.fps_cpu >= c.target
                                                       else "MISSED")
            tgt = f"≥ {c.target:,}: **{ok}**"
        lines.append(f"| {c.L} | {c.K} | {c.H} | {c.frames:,} | {_fmt_int(c.fps_wall)} | {_fmt_int(c.fps_cpu)} | "
                     f"{1e6 * c.cpu_s / c.frames:,.1f} | {_kb(c.array_bytes)} | {_kb(c.traced_peak_bytes)} | {tgt} |")
    return "\n".join(lines)


def targets_summary(cells: list[Cell]) -> str:
    out = []
    for (L, K, H), goal in TARGETS.items():
        c = next((c for c in cells if (c.L, c.K, c.H) == (L, K, H)), None)
        if c is None:
            out.append(f"- L={L}, K={K}, H={H}: ≥ {goal:,} frames/s: not measured in this run")
            continue
        verdict = "MET" if c.fps_wall >= goal else ("met on CPU time, not on wall time (busy machine?)"
                                                    if c.fps_cpu >= goal else "MISSED")
        upd = f"; update() frame by frame: {_fmt_int(c.update_fps)}/s" if math.isfinite(c.update_fps) else ""
        out.append(f"- L={L}, K={K}, H={H}: target ≥ {goal:,} frames/s: wall {_fmt_int(c.fps_wall)}, CPU "
                   f"{_fmt_int(c.fps_cpu)} -> **{verdict}** ({goal / FPS:.0f}+ streams at 120 Hz per core "
                   f"needed; measured {c.fps_wall / FPS:,.0f}){upd}")
    return "\n".join(out)


def peers_table(rows: list[PeerRow]) -> str:
    lines = ["| L | implementation | model | hypotheses at end | frames timed | frames/s (wall) | "
             "frames/s (CPU) | actseg K=0,H=256 is x faster (CPU) | max abs diff P(r_t) vs actseg K=0 exact | note |",
             "|---:|:---|:---|---:|---:|---:|---:|---:|---:|:---|"]
    ref = {r.L: r.fps_cpu for r in rows if r.name == "actseg" and r.model.endswith(f"K=0, H={PEER_H}")}
    for r in rows:
        speed = ""
        if r.name != "actseg" and math.isfinite(r.fps_cpu) and r.fps_cpu > 0 and r.L in ref:
            speed = f"{ref[r.L] / r.fps_cpu:,.0f}"
        name = r.name if r.name == "actseg" else f"{r.name} {r.version}"
        agree = "" if r.name == "actseg" else ("n/a" if not math.isfinite(r.posterior_diff)
                                               else f"{r.posterior_diff:.1e}")
        lines.append(f"| {r.L} | {name} | {r.model} | {r.hypotheses} | {r.frames:,} | {_fmt_int(r.fps_wall)} | "
                     f"{_fmt_int(r.fps_cpu)} | {speed} | {agree} | {r.note} |")
    return "\n".join(lines)


PEER_NOTES = """\
Model differences (read the adapters in bench/peers/ for the exact settings):
- All three peers model a segment as Gaussian around a *constant* mean (actseg's order K = 0); none has the
  polynomial mean of Endres et al. (K = 3, 4). Rows "actseg K=0" are the like-for-like comparison; "K=3" is
  the project's model on the same frames.
- Priors are matched to actseg's defaults (E[P] = I/0.05², nu = L + 2, mean prior variance 160 × noise), full
  covariance everywhere. None of the peers produces actseg's bounded-lag output q_t(0..30) (an O(D²) extra
  per frame that actseg pays and they do not); they return the run-length posterior only.
- `changepoint` (Rust core): keeps and updates a statistic for every run length since the stream began
  (unbounded memory and per-frame cost, O(t)); it skips the predictive of the last 0.1 % of mass only.
- `bayesian-changepoint` (torch): bounded by *run length* (`max_run_length = 255`, drops the longest runs
  whatever their probability), re-factors every L×L scale each frame (batched Cholesky, O(H L³)), float32 and a
  linear-space recursion (exp of log densities, which overflows for large L or small noise).
- `multivariate-bocd` (torch): a Gaussian plug-in predictive (not Student-t) and a hard reset to one hypothesis
  whenever P(r=0) > P(longest run), so it holds few hypotheses; it stores every frame (unbounded memory).
- "max abs diff P(r_t)": the peer's run-length posterior after the last timed frame against actseg K=0 exact
  on the same frames (the peers' r = k + 1 is actseg's r_t = k: they count the run before x_t joins it). Small
  means the same model and prior, i.e. a like-for-like speed comparison; differences come from `changepoint`'s
  0.1 % truncation and from float32 and the run-length cap in `bayesian-changepoint`. `multivariate-bocd`'s
  vector covers only the runs since its last reset: n/a.
- `bocd` (PyPI, 0.1.2) is univariate only (scalar Normal-Gamma), so it is not run.
- The peers are slow, so they time a few hundred frames after the same 256-frame warm-up, one run each (the
  unbounded ones grow by one hypothesis a frame during that window)."""


def render(info, cells, peer_rows, peer_status, args) -> str:
    la = info["load_average_start"]
    parts = [f"# Online engine benchmark, {info['date'][:10]}", "",
             f"Machine: {info['cpu']}, {info['cores']} cores; Python {info['python']}, numpy {info['numpy']}, "
             f"scipy {info['scipy']}, numba {info['numba']}; OMP_NUM_THREADS={info['OMP_NUM_THREADS']}; "
             f"load average at start {la[0]:.2f} / {la[1]:.2f} / {la[2]:.2f}, at end "
             f"{info['load_average_end'][0]:.2f}.",
             f"Code: {info['commit']} (service/ with uncommitted changes: {info['service_uncommitted_changes']}).",
             "",
             f"`OnlineSegmenter(GaussWishartPoly(dims=L, order=K), hazard=1/120, lag=30, max_hypotheses=H)"
             f".run(X)` on synthetic continuous piecewise cubics (segments 0.5–1.5 s at 120 Hz, noise s.d. "
             f"{NOISE_SD}), after a warm-up of H + {WARMUP_EXTRA} frames (hypothesis set full, kernels compiled). "
             f"Best of {args.repeats} repeats of ~{args.seconds} s each on a copy of the same state; wall = "
             "perf_counter, CPU = process time. Single thread.", "",
             engine_table(cells), "", "Targets (issue 2):", targets_summary(cells), "",
             "Memory per stream: arrays = the segmenter's arrays (model statistics of H + 1 slots, weights, run "
             "lengths, scratch, moves, lag ring); traced peak = tracemalloc peak while one segmenter is built "
             f"and fed H + {WARMUP_EXTRA} frames in 120-frame blocks (includes kernel scratch and the q blocks).",
             ""]
    parts += ["## Published peers, same frames", ""]
    if peer_rows:
        parts += [peers_table(peer_rows), "", PEER_NOTES]
    else:
        parts += [peer_status]
    return "\n".join(parts) + "\n"


# ---- cli ----------------------------------------------------------------------------------------------------
def parse_cells(spec: str) -> list[tuple[int, int, int]]:
    cells = []
    for item in spec.split(","):
        item = item.strip()
        if not item:
            continue
        fields = item.split(":")
        if len(fields) != 3:
            raise argparse.ArgumentTypeError(f"cell {item!r}: expected L:K:H (e.g. 30:3:256, '*' for all)")
        choices = []
        for value, default in zip(fields, (DIMS, ORDERS, HYPOTHESES)):
            choices.append(default if value == "*" else (int(value),))
        cells += [(L, K, H) for L in choices[0] for K in choices[1] for H in choices[2]]
    return list(dict.fromkeys(cells))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help=f"cells {QUICK_CELLS}, short repeats, peers at L=10")
    ap.add_argument("--cells", type=parse_cells, help="L:K:H[,L:K:H...], '*' = every value of that field")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats per cell (default 5; quick 3)")
    ap.add_argument("--seconds", type=float, default=None, help="target seconds per repeat (default 0.3)")
    ap.add_argument("--min-frames", type=int, default=300)
    ap.add_argument("--max-frames", type=int, default=200_000)
    ap.add_argument("--no-peers", action="store_true")
    ap.add_argument("--peers-python", default=os.environ.get("ACTSEG_PEERS_PYTHON", str(DEFAULT_PEERS_PYTHON)),
                    help="python of the peers' venv (default bench/.peers-venv/bin/python)")
    ap.add_argument("--peer-dims", default=None, help="comma-separated L for the peer table (default 3,10,30,60)")
    ap.add_argument("--peer-frames", type=int, default=None, help="frames timed per peer (default 300)")
    ap.add_argument("--peer-time-limit", type=float, default=15.0, help="seconds of timing per peer run at most")
    ap.add_argument("--out", default=None, help="markdown output path ('-': do not write)")
    args = ap.parse_args(argv)

    if args.quick:
        cells = QUICK_CELLS
        args.repeats = args.repeats or 3
        args.seconds = args.seconds or 0.15
        peer_dims = [10]
        peer_frames = args.peer_frames or 100
        tag = "_quick"
    else:
        cells = args.cells or [(L, K, H) for L in DIMS for K in ORDERS for H in HYPOTHESES]
        peer_dims = list(DIMS)
        peer_frames = args.peer_frames or 300
        tag = "_cells" if args.cells else ""
    args.repeats = args.repeats or 5
    args.seconds = args.seconds or 0.3
    if args.peer_dims:
        peer_dims = [int(v) for v in args.peer_dims.split(",") if v.strip()]

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    if os.environ.get("OMP_NUM_THREADS") != "1":
        log(f"warning: OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}, the targets are for one thread")
    info = machine_info()
    busy = info["load_average_start"][0]
    if busy > 0.5 * (info["cores"] or 1):
        log(f"note: load average {busy:.2f} on {info['cores']} cores: wall-clock numbers will be low; "
            "the CPU-time column is less affected")

    t0 = time.perf_counter()
    warm_kernels()
    log(f"kernels compiled or loaded: {time.perf_counter() - t0:.1f} s")
    streams: dict[int, SyntheticStream] = {}
    results: list[Cell] = []
    t_start = time.perf_counter()
    for L, K, H in cells:
        stream = streams.setdefault(L, SyntheticStream(L))
        c = bench_cell(L, K, H, stream, args.seconds, args.repeats, args.min_frames, args.max_frames,
                       with_update=(L, K, H) in TARGETS)
        results.append(c)
        mark = f"   (target {c.target:,})" if c.target else ""
        log(f"L={L:>2} K={K} H={H:>4}: {c.fps_wall:>10,.0f} frames/s wall, {c.fps_cpu:>10,.0f} CPU, "
            f"{c.frames:>7,} frames x{c.repeats}{mark}")
    log(f"engine table: {time.perf_counter() - t_start:.0f} s")

    peer_rows: list[PeerRow] = []
    peer_status = ""
    python = Path(args.peers_python)
    if args.no_peers:
        peer_status = "Not run (--no-peers)."
    elif not python.exists():
        peer_status = (f"Not run: no peers venv at {python}. Set it up with `bash bench/peers/setup_venv.sh` "
                       "(benchmark-only; downloads torch, several GB) or pass --peers-python.")
        log(peer_status)
    else:
        t0 = time.perf_counter()
        peer_rows = run_peers(python, peer_dims, peer_frames, streams, args.peer_time_limit, log)
        log(f"peers: {time.perf_counter() - t0:.0f} s")

    info["load_average_end"] = os.getloadavg()
    md = render(info, results, peer_rows, peer_status, args)
    _print(md)
    if args.out != "-":
        date = info["date"][:10]
        out = Path(args.out) if args.out else RESULTS_DIR / f"engine_{date}{tag}.md"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(md)
        payload = {"machine": info, "settings": {"hazard": HAZARD, "lag": LAG, "noise_sd_data": NOISE_SD,
                                                 "repeats": args.repeats, "seconds": args.seconds},
                   "cells": [dict(asdict(c), fps_wall=c.fps_wall, fps_cpu=c.fps_cpu) for c in results],
                   "peers": [asdict(r) for r in peer_rows]}
        out.with_suffix(".json").write_text(json.dumps(_strict(payload), indent=1) + "\n")
        log(f"wrote {out.relative_to(REPO) if out.is_relative_to(REPO) else out} (+ .json)")
    return 0


def _strict(obj):
    """JSON without NaN/inf (not valid JSON): they become null; tuples become lists."""
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _print(md: str) -> None:
    """Markdown on stdout; rendered by rich when it is installed and stdout is a terminal."""
    if sys.stdout.isatty():
        try:
            from rich.console import Console
            from rich.markdown import Markdown

            Console().print(Markdown(md))
            return
        except ImportError:
            pass
    print(md)


if __name__ == "__main__":
    sys.exit(main())
