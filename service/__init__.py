"""actseg.service: the math engine (observation models, hazards, online and offline segmentation) and the daemon.

    from actseg.service import GaussWishartPoly, OnlineSegmenter
    seg = OnlineSegmenter(GaussWishartPoly(dims=8, order=3), hazard=1/120, lag=30, max_hypotheses=192)
    u = seg.update(frame)      # u.lag_probs[d] = P(frame u.frame - d starts a segment | frames so far)
"""
from .jit_cache import configure as _configure_jit_cache

_configure_jit_cache()   # before any compiled kernel is imported

from .hazards import ConstantHazard, Hazard  # noqa: E402
from .models import BernoulliBeta, GaussWishartPoly, ObservationModel, model_from_dict  # noqa: E402
from .online import BoundaryUpdate, OnlineSegmenter  # noqa: E402

__all__ = ["GaussWishartPoly", "BernoulliBeta", "ObservationModel", "model_from_dict", "OnlineSegmenter",
           "BoundaryUpdate", "Hazard", "ConstantHazard"]
