"""Figures for papers: segmentations over joint-angle traces, and hit rate vs false positives per second.

matplotlib is an optional extra (``pip install 'actseg[plot]'``); it is imported only when a figure is drawn,
always with the non-interactive Agg backend (PNG files, no display needed).

    from actseg.client.plotting import plot_segmentation, plot_hit_fp
"""
from __future__ import annotations


class PlottingUnavailable(RuntimeError):
    """matplotlib is not installed."""


def pyplot():
    """matplotlib.pyplot on the Agg backend, or PlottingUnavailable with the install hint."""
    try:
        import matplotlib
    except ImportError:
        raise PlottingUnavailable("plots need matplotlib, an optional extra: pip install 'actseg[plot]' "
                                  "(or pip install matplotlib)") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def plot_segmentation(*args, **kwargs):
    from .segmentation import plot_segmentation as f

    return f(*args, **kwargs)


def plot_hit_fp(*args, **kwargs):
    from .hit_fp import plot_hit_fp as f

    return f(*args, **kwargs)


__all__ = ["pyplot", "PlottingUnavailable", "plot_segmentation", "plot_hit_fp"]
