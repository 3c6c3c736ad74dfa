"""`actseg segment` with no options, before and after the calibrated default, and with --priors paper, scored
against the mocap6 action labels of the CMU 13/14 development trials (arms, +-0.25 s, Poisson chance line).

    .venv/bin/python bench/offline_defaults.py [--data ../shared/data] [--samples 1000] [--out DIR]

Rows (each one `actseg segment` run per trial, then the evaluation `actseg eval` runs):
  old default  --priors paper --max-segment-s 2: what `actseg segment` did with no options before (the paper's
               priors, Bayesian binning, a fixed 2-s band)
  no options   the new default: calibrated movement level, renewal method, automatic band
  paper        --priors paper: the paper's priors, binning, automatic band
Prints one table per row (per trial and the mean) of MAP and posterior-expectation scores.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRIALS = ("13_29", "13_30", "13_31", "14_14", "14_20")
ROWS = {"old default (--priors paper --max-segment-s 2)": ["--priors", "paper", "--max-segment-s", "2"],
        "no options": [],
        "--priors paper": ["--priors", "paper"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "data"))
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--out", default="/tmp/offline_defaults")
    ap.add_argument("--rows", nargs="*", default=None, help="row names (default: all)")
    args = ap.parse_args()
    from actseg.service.evaluation import evaluate, load_human, load_machine

    data, out = Path(args.data), Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    actseg = [sys.executable, "-m", "actseg.client.cli"]
    results = {}
    for row, extra in ROWS.items():
        if args.rows and row not in args.rows:
            continue
        per = []
        for trial in TRIALS:
            js = out / f"{trial}_{len(results)}.json"
            cmd = actseg + ["segment", str(data / "cmu" / "subjects13-14" / f"{trial}.amc"), "--channels", "arms",
                            *extra, "--samples", str(args.samples), "--json", str(js), "--quiet"]
            t0 = time.perf_counter()
            p = subprocess.run(cmd, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                print(p.stderr, file=sys.stderr)
                return 1
            seg = json.loads(js.read_text())
            rep = evaluate(load_machine(str(js)), load_human(str(data / "labels" / "subjects13-14" / f"{trial}.txt")),
                           window=0.25)
            per.append({"trial": trial, "wall_s": wall, "band": seg["band"]["frames"], "T": seg["T"],
                        "cap_reached": seg["cap_reached"] is not None,
                        "warn": [w for w in p.stderr.splitlines() if "warning" in w],
                        "point": {**rep["point"], "n": rep["machine"]["n_point"]},
                        "density": {**rep["density"], "n": rep["density"]["mean_machine"]}})
        results[row] = per
        print(f"\n## {row}: actseg segment TRIAL.amc --channels arms {' '.join(extra)} --samples {args.samples}")
        print("| trial | T | band | cap reached | MAP: #b | hit | FP/s | chance | above | E: #b | hit | FP/s | chance "
              "| above | wall s |")
        print("|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        sums = {"p": [0.0] * 5, "d": [0.0] * 5}
        for r in per:
            cells = []
            for tag, rr in (("p", r["point"]), ("d", r["density"])):
                vals = [rr["n"], rr["hit_rate"], rr["fp_per_s"], rr["poisson_same_fp"]["hit_rate"], rr["above_chance"]]
                sums[tag] = [a + b for a, b in zip(sums[tag], vals)]
                cells += [f"{v:.3f}" if i else f"{v:.1f}" for i, v in enumerate(vals)]
            print(f"| {r['trial']} | {r['T']} | {r['band']} | {'yes' if r['cap_reached'] else 'no'} | "
                  + " | ".join(cells) + f" | {r['wall_s']:.1f} |")
        n = len(per)
        cells = [f"{v / n:.3f}" if i else f"{v / n:.1f}" for tag in ("p", "d") for i, v in enumerate(sums[tag])]
        print("| **mean** | | | | " + " | ".join(cells) + f" | {sum(r['wall_s'] for r in per) / n:.1f} |")
        for r in per:
            for w in r["warn"]:
                print(f"  {r['trial']}: {w}")
    (out / "results.json").write_text(json.dumps(results, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
