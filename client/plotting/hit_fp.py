"""Hit rate against false positives per second, with the Poisson line of no discrimination (Endres et al. 2011,
Fig. 4): a detector is informative only where it lies above the line."""
from __future__ import annotations

import numpy as np

from . import pyplot, style


def plot_hit_fp(points, lines=(), *, title: str | None = None, out=None, annotate: bool = True,
                width: float = 4.6, height: float = 3.6, xmax: float | None = None, group_legend: bool = True):
    """Scatter of detectors over chance curves.

    points: dicts with ``fp_per_s``, ``hit_rate`` and optionally ``label`` (annotation), ``group`` (legend entry
    and colour), ``hit_rate_se``, ``fp_per_s_se`` (error bars), ``marker``.
    lines: dicts with ``fp_per_s``, ``hit_rate`` arrays (a Poisson line, e.g. ``PoissonLine.to_dict()``) and
    optionally ``label``; several lines (one per recording) are drawn thin, with their mean over a common rate
    grid bold when they share ``rates``.
    """
    plt = pyplot()
    style.apply(plt)
    fig, ax = plt.subplots(figsize=(width, height), layout="constrained")
    lines = list(lines)
    for k, ln in enumerate(lines):
        ax.plot(ln["fp_per_s"], ln["hit_rate"], color=style.CHANCE, lw=0.6 if len(lines) > 1 else 1.2,
                ls="--", alpha=0.6 if len(lines) > 1 else 1.0,
                label=(ln.get("label") or "Poisson (no discrimination)") if k == 0 and len(lines) == 1 else None)
    if len(lines) > 1 and all(np.array_equal(ln["rates"], lines[0]["rates"]) for ln in lines if "rates" in ln):
        fp = np.mean([ln["fp_per_s"] for ln in lines], axis=0)
        hr = np.nanmean([ln["hit_rate"] for ln in lines], axis=0)
        ax.plot(fp, hr, color=style.CHANCE, lw=1.6, ls="--", label="Poisson (no discrimination), mean")
    groups = []
    for p in points:
        g = p.get("group")
        if g not in groups:
            groups.append(g)
    for p in points:
        gi = groups.index(p.get("group"))
        colour = p.get("color", style.PALETTE[gi % len(style.PALETTE)])
        ax.errorbar(p["fp_per_s"], p["hit_rate"], xerr=p.get("fp_per_s_se"), yerr=p.get("hit_rate_se"),
                    fmt=p.get("marker", "o"), color=colour, ms=p.get("ms", 5), mec="white", mew=0.5,
                    elinewidth=0.8, capsize=0, zorder=3,
                    label=p.get("group") if group_legend and p.get("group") is not None else None)
        if annotate and p.get("label") is not None:
            ax.annotate(str(p["label"]), (p["fp_per_s"], p["hit_rate"]), xytext=(4, 3), textcoords="offset points",
                        fontsize=7, color=colour)
    handles, labels = ax.get_legend_handles_labels()
    seen = {}
    for h, lab in zip(handles, labels):
        seen.setdefault(lab, h)
    ax.legend(seen.values(), seen.keys(), loc="lower right")
    ax.set_xlabel("false positives per second")
    ax.set_ylabel("hit rate")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0, xmax if xmax is not None else None)
    if title:
        ax.set_title(title, loc="left")
    ax.grid(True, lw=0.3, alpha=0.5)
    if out is not None:
        fig.savefig(out)
        plt.close(fig)
    return fig
