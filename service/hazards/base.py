"""Segment-length priors, as hazards: H[r] = P(frame t starts a new segment | r_{t-1} = r).

r_{t-1} = r means the running segment holds r + 1 frames after frame t-1. A hazard is given to the engine as
two log tables indexed by r; runs longer than the table use its last entry (so a constant hazard is a table of
length one). A new hazard is one new file with a subclass of `Hazard`.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np


class Hazard(ABC):
    name: str = ""

    @abstractmethod
    def hazard(self, run_length: np.ndarray) -> np.ndarray:
        """H[r] for an array of run lengths r >= 0."""

    @property
    def table_size(self) -> int:
        """Run lengths beyond which the hazard is constant (the log tables' length)."""
        return 1

    @property
    def is_constant(self) -> bool:
        return self.table_size == 1

    def log_tables(self) -> tuple[np.ndarray, np.ndarray]:
        h = self.hazard(np.arange(self.table_size))
        with np.errstate(divide="ignore"):
            return np.log(h), np.log1p(-h)

    def to_dict(self) -> dict[str, Any]:
        return {"hazard": self.name, **self._settings()}

    def _settings(self) -> dict[str, Any]:
        raise NotImplementedError
