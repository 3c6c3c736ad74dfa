"""Online (filtering) segmentation: the per-stream engine the daemon runs."""
from .segmenter import BoundaryUpdate, OnlineSegmenter

__all__ = ["BoundaryUpdate", "OnlineSegmenter"]
