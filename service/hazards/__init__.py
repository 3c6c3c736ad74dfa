"""Segment-length priors (hazards), one file each."""
from .base import Hazard
from .constant import ConstantHazard


def as_hazard(hazard: "float | Hazard") -> Hazard:
    """Accept a number (a constant hazard per frame) or a Hazard."""
    return hazard if isinstance(hazard, Hazard) else ConstantHazard(float(hazard))


__all__ = ["Hazard", "ConstantHazard", "as_hazard"]
