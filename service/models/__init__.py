"""Observation models: one file each, all behind `ObservationModel` (base.py)."""
from .base import ObservationModel
from .bernoulli_beta import BernoulliBeta
from .gauss_wishart_poly import GaussWishartPoly

# The registry: model_from_dict rebuilds these, and tests/service/models/test_model_contract.py holds each one to
# the ObservationModel contract (a new model: its file, its class here, its example there).
MODELS = {cls.name: cls for cls in (GaussWishartPoly, BernoulliBeta)}


def model_from_dict(settings: dict) -> ObservationModel:
    """Rebuild a model from ``model.to_dict()``."""
    settings = dict(settings)
    name = settings.pop("model", GaussWishartPoly.name)
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; known: {sorted(MODELS)}")
    return MODELS[name](**settings)


__all__ = ["ObservationModel", "GaussWishartPoly", "BernoulliBeta", "MODELS", "model_from_dict"]
