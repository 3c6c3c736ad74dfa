"""`actseg demo`: the whole service on a real recording in one command.

A daemon on free loopback ports, the bundled CMU recording (shoulders and elbows, see data/README.md) replayed
through it faster than real time, boundary probabilities and events live in the terminal, and a PNG of the
angle traces with the boundary probability and the detected boundaries.
"""
from __future__ import annotations

from pathlib import Path

DEMO_RECORDING = Path(__file__).with_name("data") / "86_01_arms.npz"
DEMO_STREAM = "cmu-86_01-arms"
# Where the excerpt starts in the full trial (data/README.md): printed so times can be looked up in 86_01.amc.
DEMO_OFFSET_S = 8.0
