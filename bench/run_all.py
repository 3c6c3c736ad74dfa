"""`make bench`: every benchmark of bench/, one after the other, each in its own subprocess with a header.

    OMP_NUM_THREADS=1 .venv/bin/python bench/run_all.py [--quick] [--only engine,offline,service]

    engine   bench/bench_engine.py   online engine frames/s and memory per stream, published peers side by side
    offline  bench/bench_offline.py  Bayesian binning / renewal smoother at the paper's scale
    service  bench/bench_service.py  the daemon end to end (if present)
    latency  bench/bench_latency.py  accuracy-latency curve on the real CMU data (not in the default set: it
                                     reads ../shared/data and is a report rather than a speed benchmark)
    live_labels  bench/bench_live_labels.py  live standing events vs the human action labels through a real
                                     daemon, next to offline segment (not in the default set, for the same
                                     reason; real-time pacing: a few minutes, --quick streams 8x faster)
    self_calibration  bench/bench_self_calibration.py  engine time per stream, old defaults vs the analysis
                                     rate; other streams' latency while streams calibrate, through a real
                                     daemon (not in the default set: real-time pacing, about 10 minutes;
                                     --quick about 3)

A benchmark whose file is missing is reported as skipped; one that fails is reported and the others still run.
Exit status: 0 if every benchmark that exists succeeded, 1 otherwise. Each benchmark runs in a fresh interpreter
(so one's compiled caches, threads or memory do not colour another's numbers): the module is loaded and its
main() called, or, without a main(), run as a script.
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent

# name -> (file, what it measures, extra arguments for --quick)
BENCHMARKS = {
    "engine": ("bench_engine.py", "online engine: frames/s and memory per stream; published peers",
               ["--quick"]),
    "offline": ("bench_offline.py", "offline: Bayesian binning and renewal smoother, T=4800, L=8",
                ["--T", "1200"]),
    "service": ("bench_service.py", "service: the daemon end to end", ["--quick"]),
    "latency": ("bench_latency.py", "accuracy-latency curve of the live service on real data", ["--fps", "30"]),
    "live_labels": ("bench_live_labels.py", "live standing events vs human action labels, next to offline segment",
                    ["--speed", "8"]),
    "self_calibration": ("bench_self_calibration.py", "analysis rate's engine saving; latency while streams calibrate",
                         ["--quick"]),
}
DEFAULT = ("engine", "offline", "service")

# Runs in the child: load the benchmark as a module (registered in sys.modules, which dataclasses need), call
# its main() with argv set, or fall back to running the file as __main__.
LAUNCHER = r"""
import importlib.util, runpy, sys
path, args = sys.argv[1], sys.argv[2:]
sys.path.insert(0, str(__import__("pathlib").Path(path).parent))
sys.argv = [path] + args
spec = importlib.util.spec_from_file_location("_bench_" + __import__("pathlib").Path(path).stem, path)
mod = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = mod
spec.loader.exec_module(mod)
main = getattr(mod, "main", None)
if callable(main):
    rc = main()
    sys.exit(rc if isinstance(rc, int) else 0)
runpy.run_path(path, run_name="__main__")
"""


def rule(text: str, char: str = "=") -> str:
    return f"{char * 4} {text} ".ljust(100, char)


def quick_args(path: Path, candidates: list[str]) -> list[str]:
    """The --quick arguments, if the benchmark's source mentions the option (bench_service.py is written by
    someone else and may not have it)."""
    if not candidates:
        return []
    try:
        source = path.read_text()
    except OSError:
        return []
    return candidates if f'"{candidates[0]}"' in source or f"'{candidates[0]}'" in source else []


def machine_line() -> str:
    from machine import cpu_model
    load = os.getloadavg()
    return (f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', '(unset)')}, "
            f"load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short versions (engine --quick, offline --T 1200)")
    ap.add_argument("--only", default=",".join(DEFAULT),
                    help=f"comma-separated subset of {', '.join(BENCHMARKS)}")
    args = ap.parse_args(argv)
    chosen = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in chosen if n not in BENCHMARKS]
    if unknown:
        ap.error(f"unknown benchmark(s) {unknown}; choose from {list(BENCHMARKS)}")

    env = {**os.environ}
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env.setdefault(var, "1")
    print(rule("actseg benchmarks"))
    print(machine_line())
    if os.getloadavg()[0] > 0.5 * (os.cpu_count() or 1):
        print("note: the machine is busy; wall-clock numbers will be low (bench_engine also reports CPU time)")
    sys.stdout.flush()

    outcome: dict[str, str] = {}
    for name in chosen:
        filename, what, quick = BENCHMARKS[name]
        path = BENCH_DIR / filename
        print()
        print(rule(f"{name}: bench/{filename}"))
        print(what)
        if not path.exists():
            print(f"skipped: bench/{filename} does not exist")
            outcome[name] = "skipped (missing)"
            continue
        extra = quick_args(path, quick) if args.quick else []
        print(f"$ python bench/{filename} {' '.join(extra)}".rstrip())
        sys.stdout.flush()
        t0 = time.perf_counter()
        try:
            rc = subprocess.call([sys.executable, "-c", LAUNCHER, str(path), *extra], env=env, cwd=BENCH_DIR.parent)
        except KeyboardInterrupt:
            print(f"\n{name}: interrupted")
            outcome[name] = "interrupted"
            break
        elapsed = time.perf_counter() - t0
        outcome[name] = f"ok ({elapsed:.0f} s)" if rc == 0 else f"FAILED (exit {rc}, {elapsed:.0f} s)"
        print(rule(f"{name}: {outcome[name]}", "-"))
        sys.stdout.flush()

    print()
    print(rule("summary"))
    for name, result in outcome.items():
        print(f"{name:8s} {result}")
    return 0 if all(r.startswith(("ok", "skipped")) for r in outcome.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
