"""Segment-length priors (hazards), one file each."""
from .base import Hazard
from .constant import ConstantHazard
from .negative_binomial import NegativeBinomialHazard


def as_hazard(hazard: "float | Hazard") -> Hazard:
    """Accept a number (a constant hazard per frame) or a Hazard."""
    return hazard if isinstance(hazard, Hazard) else ConstantHazard(float(hazard))


# The registry: hazard_from_dict rebuilds these, and tests/service/hazards/test_hazard_contract.py holds each one to
# the Hazard contract (a new hazard: its file, its class here, its example there).
HAZARDS = {cls.name: cls for cls in (ConstantHazard, NegativeBinomialHazard)}


def hazard_from_dict(settings: dict) -> Hazard:
    """Rebuild a hazard from ``hazard.to_dict()``."""
    settings = dict(settings)
    name = settings.pop("hazard", ConstantHazard.name)
    if name not in HAZARDS:
        raise ValueError(f"unknown hazard {name!r}; known: {sorted(HAZARDS)}")
    return HAZARDS[name](**settings)


__all__ = ["Hazard", "ConstantHazard", "NegativeBinomialHazard", "as_hazard", "hazard_from_dict", "HAZARDS"]
