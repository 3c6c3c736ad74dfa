"""The constant hazard of a renewal prior with geometric segment lengths (mean 1/h frames)."""
from __future__ import annotations

import math

import numpy as np

from .base import Hazard


class ConstantHazard(Hazard):
    name = "constant"

    def __init__(self, h: float):
        if not (0.0 < h < 1.0) or not math.isfinite(h):
            raise ValueError(f"hazard must be in (0, 1), got {h}")
        self.h = float(h)

    def hazard(self, run_length: np.ndarray) -> np.ndarray:
        return np.full(np.shape(run_length), self.h)

    def _settings(self):
        return {"h": self.h}
