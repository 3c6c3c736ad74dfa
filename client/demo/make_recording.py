"""Regenerate the demo's bundled recording (client/demo/data/86_01_arms.npz) from the CMU database.

    python -m actseg.client.demo.make_recording /work/shared/data/cmu/subject86/86_01.amc

Not used at run time: the demo ships the .npz this writes. Subject 86 trial 01 (mixed everyday actions), the
shoulder and elbow angles ("arms" preset: 3 + 1 DOF per side), from 8.0 s to the end of the trial (30.2 s),
in unwrapped radians stored as float32 (the AMC text carries 6 significant digits; float32 keeps 7).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

START_S = 8.0
OUT = Path(__file__).with_name("data") / "86_01_arms.npz"


def main(argv=None) -> int:
    from actseg.client.readers import load_recording

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    rec = load_recording(argv[0], channels="arms")
    first = int(round(START_S / rec.dt))
    X = rec.X[first:].astype(np.float32)
    with open(OUT, "wb") as f:
        np.savez_compressed(f, X=X, dt=np.float64(rec.dt), channels=np.array(rec.channels, dtype=str),
                            start_frame=np.int64(first))
    print(f"{OUT}: {X.shape[0]} frames x {X.shape[1]} channels ({X.shape[0] * rec.dt:.1f} s from "
          f"{first * rec.dt:.1f} s of {argv[0]}), {OUT.stat().st_size} bytes")
    return 0


if __name__ == "__main__":
    sys.exit(main())
