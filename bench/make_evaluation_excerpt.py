"""Write the small real-data excerpt the evaluation tests use (tests must not read /work/shared at run time).

    .venv/bin/python bench/make_evaluation_excerpt.py

tests/data/evaluation/14_14_arms_30hz.npz: CMU trial 14_14 (mocap.cs.cmu.edu; the database was created with
funding from NSF EIA-0196217), shoulder + elbow angles (preset "arms", 8 channels, unwrapped radians, stored as float32), the first
10 s decimated from 120 Hz to 30 Hz (every 4th frame, as in bench/real_data_report.py). Arrays: X (300, 8), dt,
channels. The human labels of the same trial are tests/data/labels/14_14.txt (changes at 3.8 s and 8.7 s fall
inside the excerpt).
"""
from pathlib import Path

import numpy as np

from actseg.client.readers import load_recording

SRC = Path("/work/shared/data/cmu/subjects13-14/14_14.amc")
DST = Path(__file__).resolve().parents[1] / "tests" / "data" / "evaluation" / "14_14_arms_30hz.npz"

if __name__ == "__main__":
    rec = load_recording(SRC, channels="arms")
    X = rec.X[::4][:300]
    DST.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(DST, X=X.astype(np.float32), dt=rec.dt * 4,
                        channels=np.array(rec.channels))
    print(f"wrote {DST} {X.shape}")
