"""The engine's cost per analysis step when many streams share a core: what one stream costs alone is not what
it costs among hundreds, because every analysis step reads and writes the stream's whole hypothesis state.

    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_engine_streams.py                  # 1..256 streams, ~1 min
    OMP_NUM_THREADS=1 .venv/bin/python bench/bench_engine_streams.py --streams 1,64 --steps 4000
    .venv/bin/python bench/bench_engine_streams.py --out bench/results/engine_streams_DATE

Each stream is the daemon's default live stream (30 joint angles at 120 Hz, analysed at 30 Hz: the preset's
model with calibration off, R = 192 run-length hypotheses); each starts from 400 analysis frames (untimed: its
hypothesis set is full). Then one analysis frame per stream at a time, the streams in turn, as a daemon runs
its batches: through the daemon's own lane call (service/online/lane.py: one compiled call per batch of
--batch streams' frames) and through one `run_finite` call per frame (StreamSession.process, `replay --local`).
Reported: this process's CPU time per analysis step (time.process_time, the median of --repeats), the engine
state per stream (the segmenter's arrays) and all streams together, beside the machine's cache sizes.

Not run by the test suite. The numbers depend on what else runs on the machine (its caches are shared too): the
load average is printed with them.
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from actseg.protocol import StreamSettings
from actseg.service.daemon.config import Limits, ModelDefaults
from actseg.service.online.decimation import block_means
from actseg.service.online.lane import LaneBatch, LaneRegistry
from actseg.service.stream.session import build_segmenter
from actseg.service.stream.settings import resolve_settings
from bench_engine import SyntheticStream          # bench/bench_engine.py's generator (this folder is on sys.path)
from machine import cpu_model
from tables import table

L, FPS = 30, 120.0
CHANNELS = [f"angle{i}" for i in range(L)]
WARM = 400                     # analysis frames per stream before timing


def cache_sizes() -> str:
    """The CPU's data and unified caches as sysfs names them, e.g. 'L1d 32K, L2 512K, L3 32768K'."""
    base = Path("/sys/devices/system/cpu/cpu0/cache")
    out = []
    for index in sorted(base.glob("index*")):
        try:
            kind = (index / "type").read_text().strip()
            if kind == "Instruction":
                continue
            level = (index / "level").read_text().strip()
            size = (index / "size").read_text().strip()
        except OSError:
            continue
        out.append(f"L{level}{'d' if kind == 'Data' else ''} {size}")
    return ", ".join(out) or "unknown"


def state_bytes(seg) -> int:
    arrays = [a for a in seg._stats.values() if isinstance(a, np.ndarray)]
    arrays += [seg._logw, seg._runlen, seg._rel, seg._logpred, seg._moves, seg._ring]
    return sum(a.nbytes for a in arrays)


def run_point(streams: int, steps: int, batch: int, path: str, A: np.ndarray, settings) -> tuple[float, int]:
    """CPU us per analysis step for `streams` streams in turn; returns (us, state bytes per stream)."""
    segs = [build_segmenter(settings) for _ in range(streams)]
    nxt = {}                            # id(segmenter) -> its next analysis frame in A
    for k, seg in enumerate(segs):      # every stream at another place of the data: not the same numbers
        start = (k * 37) % (A.shape[0] - WARM - steps // streams - 2)
        seg.run_finite(np.ascontiguousarray(A[start:start + WARM]))
        nxt[id(seg)] = start + WARM
    registry = LaneRegistry()
    done = 0
    order = [segs[i % streams] for i in range(steps)]
    for seg in segs:                   # untimed: register every stream's lane slot (the daemon does it once)
        registry.slot(seg)
    c0 = time.process_time()
    if path == "lane":
        for i in range(0, steps, batch):
            lane = LaneBatch(registry)
            for seg in order[i:i + batch]:
                j = nxt[id(seg)]
                nxt[id(seg)] = j + 1
                lane.add(seg, A[j:j + 1])
            lane.prepare()
            lane.run()
            lane.finish()
            done += len(lane)
    else:
        for seg in order:
            j = nxt[id(seg)]
            nxt[id(seg)] = j + 1
            seg.run_finite(A[j:j + 1])
            done += 1
    cpu = time.process_time() - c0
    return cpu / done * 1e6, state_bytes(segs[0])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--streams", default="1,4,16,64,128,256", help="stream counts, comma-separated")
    ap.add_argument("--steps", type=int, default=3072, help="timed analysis steps per point (all streams)")
    ap.add_argument("--batch", type=int, default=16, help="streams per lane call (the daemon: the completing "
                    "messages of one batch of up to 64)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=None, help="also write OUT.md and OUT.json")
    args = ap.parse_args(argv)
    counts = [int(c) for c in args.streams.split(",")]
    settings = resolve_settings(StreamSettings(L, 1 / FPS, CHANNELS, calibrate=False), ModelDefaults(), Limits())
    X = SyntheticStream(L, seed=15, fps=FPS).frames(int(FPS * 240)).copy()
    A = np.ascontiguousarray(block_means(X, settings.decimation))
    load_before = " ".join(f"{x:.2f}" for x in os.getloadavg())
    run_point(2, 64, args.batch, "lane", A, settings)          # compile / load the kernels (untimed)
    run_point(2, 64, args.batch, "run_finite", A, settings)
    results = []
    for n in counts:
        row = {"streams": n}
        for path in ("lane", "run_finite"):
            us = []
            for _ in range(args.repeats):
                t, size = run_point(n, max(args.steps, 4 * n), args.batch, path, A, settings)
                us.append(t)
            row[path] = statistics.median(us)
            row[path + "_range"] = (min(us), max(us))
            row["state_bytes"] = size
        results.append(row)
        print(f"  ... {n} streams: lane {row['lane']:.1f} us, run_finite {row['run_finite']:.1f} us per step",
              file=sys.stderr, flush=True)
    base = results[0]
    lines = ["# The engine per analysis step, streams in turn on one core", "",
             f"CPU: {cpu_model()}; caches: {cache_sizes()}; load average before: {load_before}, after: "
             f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}", "",
             f"Settings: {L} angles at {FPS:g} Hz, decimation {settings.decimation}, order {settings.order}, "
             f"R {settings.max_hypotheses}; {args.steps} timed steps per point (at least 4 per stream), lane calls "
             f"of {args.batch} streams; CPU us per analysis step, median of {args.repeats} (min-max).", ""]
    rows = []
    for r in results:
        rows.append([r["streams"], f"{r['state_bytes'] / 2**20:.2f}", f"{r['streams'] * r['state_bytes'] / 2**20:.1f}",
                     f"{r['lane']:.1f} ({r['lane_range'][0]:.1f}-{r['lane_range'][1]:.1f})",
                     f"{r['lane'] / base['lane']:.2f}",
                     f"{r['run_finite']:.1f} ({r['run_finite_range'][0]:.1f}-{r['run_finite_range'][1]:.1f})",
                     f"{r['run_finite'] / base['run_finite']:.2f}"])
    lines.append(table(["streams", "state MiB per stream", "state MiB, all", "lane call us/step",
                        f"x {base['streams']} stream", "run_finite us/step", f"x {base['streams']} stream"], rows))
    text = "\n".join(lines)
    print(text)
    if args.out:
        Path(args.out + ".md").write_text(text + "\n")
        Path(args.out + ".json").write_text(json.dumps({"cpu_model": cpu_model(), "caches": cache_sizes(),
                                                        "args": vars(args), "rows": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
