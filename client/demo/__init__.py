"""`actseg demo`: the whole service on a labelled recording in one command.

A daemon on free loopback ports, the bundled CMU exercise routine (subject 13 trial 31, shoulders and elbows,
with the human action labels of the mocap6 data set; see data/README.md) replayed through it faster than real
time, boundary probabilities and events live in the terminal, and a PNG of the angle traces with the human label
changes beside the standing events and the events' windowed probability, all in seconds from the trial's start.
"""
from __future__ import annotations

from pathlib import Path

DEMO_DATA = Path(__file__).with_name("data")
DEMO_RECORDING = DEMO_DATA / "13_31_arms.npz"
DEMO_STREAM = "cmu-13_31-arms"
DEMO_TRIAL = "CMU subject 13 trial 31 (exercise routine)"
# mocap6 label numbers (1..12) of the exercises
ACTIONS = {1: "jumping jacks", 2: "jogging", 3: "squats", 4: "knee raises", 5: "arm circles", 6: "twists",
           7: "side reaches", 8: "boxing", 9: "up-down", 10: "toe touch, one hand", 11: "side bends",
           12: "toe touch, two hands"}


def demo_labels():
    """The bundled trial's human action labels (service/evaluation LabelAnnotation; times from its first frame)."""
    import numpy as np

    from actseg.service.evaluation.annotations import (LABEL_BLOCK_FRAMES, LABEL_FPS, LabelAnnotation,
                                                       label_boundary_times)

    with np.load(DEMO_RECORDING) as d:
        labels = np.asarray(d["labels"], dtype=np.int64)
    return LabelAnnotation(labels=labels, boundary_times=label_boundary_times(labels), block_frames=LABEL_BLOCK_FRAMES,
                           fps=LABEL_FPS)
