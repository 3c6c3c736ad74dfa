"""Regenerate the demo's bundled recording with its labels (client/demo/data/13_31_arms.npz).

    python -m actseg.client.demo.make_recording /work/shared/data/cmu/subjects13-14/13_31.amc \
        /work/shared/data/labels/subjects13-14/13_31.txt

Not used at run time: the demo ships the files this writes. CMU subject 13 trial 31 (an exercise routine with
human action labels: a development trial), the shoulder and elbow angles ("arms" preset: 3 + 1 DOF per side),
the whole trial (25.1 s at 120 Hz), in unwrapped radians stored as float32 (the AMC text carries 6 significant
digits; float32 keeps 7), and the trial's human action labels unchanged as the integer array `labels` (one per
block of 12 frames).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

DATA = Path(__file__).with_name("data")
OUT = DATA / "13_31_arms.npz"


def main(argv=None) -> int:
    from actseg.client.readers import load_recording

    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    rec = load_recording(argv[0], channels="arms")
    from actseg.service.evaluation.annotations import read_label_file

    labels = read_label_file(argv[1]).labels
    X = rec.X.astype(np.float32)
    with open(OUT, "wb") as f:
        np.savez_compressed(f, X=X, dt=np.float64(rec.dt), channels=np.array(rec.channels, dtype=str),
                            start_frame=np.int64(0), labels=labels.astype(np.int16))
    print(f"{OUT}: {X.shape[0]} frames x {X.shape[1]} channels ({X.shape[0] * rec.dt:.1f} s, the whole of "
          f"{argv[0]}), {OUT.stat().st_size} bytes; {labels.size} labels from {argv[1]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
