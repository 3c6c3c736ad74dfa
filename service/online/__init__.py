"""Online (filtering) segmentation: the per-stream engine the daemon runs."""
from .segmenter import DEFAULT_MAX_HYPOTHESES, BoundaryUpdate, OnlineSegmenter

__all__ = ["BoundaryUpdate", "OnlineSegmenter", "DEFAULT_MAX_HYPOTHESES"]
