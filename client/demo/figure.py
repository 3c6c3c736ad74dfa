"""The demo's picture, on one time base (seconds from the start of the recording shown):

  top       what a person marked: the labelled exercises as coloured bands, a label change where they meet
  traces    joint angles (right arm, left arm) with the label changes (vermilion) and the standing events (blue)
  bottom    the events' probability as the daemon computes it: the lag-D boundary probabilities summed over an
            event's span (W frames, 0.5 s), clipped at 1; the events at their p; the confirm threshold on that
            same quantity; the label changes with their +-0.25 s matching window
"""
from __future__ import annotations

import textwrap

import numpy as np

from actseg.client.plotting import pyplot, style

TRACE_COLOURS = ["#0072B2", "#009E73", "#CC79A7", "#000000", "#56B4E9", "#E69F00"]
BAND_COLOURS = ["#E69F00", "#56B4E9", "#009E73", "#F0E442", "#CC79A7", "#999999", "#0072B2", "#D55E00"]
EVENT = style.MACHINE        # blue: the machine's events
LABEL = style.HUMAN          # vermilion: the human label changes


def _side_groups(channels: list[str]) -> list[tuple[str, list[int]]]:
    """Right and left arm panels for CMU names (r*/l*), else groups of four channels."""
    right = [i for i, c in enumerate(channels) if c.startswith("r")]
    left = [i for i, c in enumerate(channels) if c.startswith("l")]
    if right and left and len(right) + len(left) == len(channels):
        return [("right arm", right), ("left arm", left)]
    return [(f"channels {i + 1}-{min(i + 4, len(channels))}", list(range(i, min(i + 4, len(channels)))))
            for i in range(0, len(channels), 4)]


def _pretty(name: str) -> str:
    joint, _, dof = name.partition(".")
    label = {"rhumerus": "shoulder", "lhumerus": "shoulder", "rradius": "elbow", "lradius": "elbow"}.get(joint, joint)
    return f"{label} {dof}" if dof else label


def plot_demo(out, X, dt: float, channels, *, windowed_p_times, windowed_p, boundaries, segments=(),
              actions=None, threshold: float = 0.5, window_s: float = 0.5, match_window: float = 0.25,
              lag_s: float = 0.0, title: str = "", subtitle: str = "") -> None:
    """X (T, L) radians at dt; windowed_p (n,) at windowed_p_times (s): the events' windowed probability;
    boundaries: standing events (.time s, .p, .final); segments: (start s, end s, label) of the human labels;
    actions: label -> name. Every time in seconds from the first frame of X. Writes a PNG to `out`."""
    plt = pyplot()
    style.apply(plt)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    X = np.asarray(X, dtype=float)
    T = X.shape[0]
    t = np.arange(T) * dt
    t_end = T * dt
    groups = _side_groups(list(channels))
    segments = [(a, min(b, t_end), k) for a, b, k in segments if a < t_end]
    changes = [a for a, _b, _k in segments[1:]]
    times = [b.time for b in boundaries]
    heights = [0.5] + [2.0] * len(groups) + [1.8]
    fig, axes = plt.subplots(len(heights), 1, sharex=True, figsize=(11, 1.2 + 1.05 * sum(heights)),
                             gridspec_kw={"height_ratios": heights}, layout="constrained")

    # ---- what a person marked -------------------------------------------------------------------------------
    ax = axes[0]
    names = actions or {}
    for i, (a, b, k) in enumerate(segments):
        ax.axvspan(a, b, color=BAND_COLOURS[(k - 1) % len(BAND_COLOURS)], alpha=0.45, lw=0)
        name = names.get(k, str(k))
        fits = int(2.2 * (b - a) + 2)                 # about the characters that fit in the band at this width
        if len(name) > fits:
            name = textwrap.fill(name, max(6, fits), break_long_words=False)
        ax.text((a + b) / 2, 0.5, name, ha="center", va="center", fontsize=7.5, linespacing=1.0, clip_on=True)
    for c in changes:
        ax.axvline(c, color=LABEL, lw=1.6)
    ax.set_yticks([])
    ax.set_ylim(0, 1)
    ax.set_ylabel("human\nlabels", rotation=0, ha="right", va="center")
    for side in ("left", "bottom"):
        ax.spines[side].set_visible(False)
    ax.tick_params(axis="x", length=0)

    # ---- joint angles -----------------------------------------------------------------------------------------
    for g, (ax, (name, idx)) in enumerate(zip(axes[1:], groups)):
        handles = []
        for k, i in enumerate(idx):
            handles += ax.plot(t, np.degrees(X[:, i]), color=TRACE_COLOURS[k % len(TRACE_COLOURS)], lw=0.9,
                               label=_pretty(channels[i]))
        for b in times:
            ax.axvline(b, color=EVENT, lw=0.6, alpha=0.45, zorder=0)
        for c in changes:
            ax.axvline(c, color=LABEL, lw=1.6, zorder=1)
        if g == 0:
            handles += [Line2D([], [], color=LABEL, lw=1.6, label=f"label change ({len(changes)})"),
                        Line2D([], [], color=EVENT, lw=0.6, alpha=0.6, label=f"standing event ({len(times)})")]
        ax.set_ylabel(f"{name}\nangle (deg)")
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), handlelength=1.5)
        ax.grid(axis="y", alpha=0.25)

    # ---- the events' probability --------------------------------------------------------------------------------
    ax = axes[-1]
    wt = np.asarray(windowed_p_times, dtype=float)
    wp = np.asarray(windowed_p, dtype=float)
    for i, c in enumerate(changes):
        ax.axvspan(c - match_window, c + match_window, color=LABEL, alpha=0.15, lw=0)
        ax.axvline(c, color=LABEL, lw=1.6)
    ax.fill_between(wt, np.nan_to_num(wp), step="post", color=EVENT, alpha=0.2, lw=0)
    ax.plot(wt, wp, color=EVENT, lw=0.9, drawstyle="steps-post")
    unsettled = wt[~np.isfinite(wp)]
    if unsettled.size:                    # the last D frames never reach lag D: decided when the stream closed
        ax.axvspan(unsettled[0], t_end, color=style.CHANCE, alpha=0.12, lw=0)
        ax.text((unsettled[0] + t_end) / 2, 0.25, "decided\nat close", ha="center", va="center", fontsize=7,
                color=style.CHANCE)
    ax.axhline(threshold, color=style.CHANCE, ls=":", lw=1.0)
    final = [b for b in boundaries if getattr(b, "final", True)]
    provisional = [b for b in boundaries if not getattr(b, "final", True)]
    ax.plot([b.time for b in final], [b.p for b in final], "v", color=EVENT, ms=5, mec="white", mew=0.4)
    if provisional:
        ax.plot([b.time for b in provisional], [b.p for b in provisional], "v", mfc="none", color=EVENT, ms=5)
    handles = [Patch(color=EVENT, alpha=0.35, label=f"P(a boundary within a {window_s:g} s span)\n"
                                                      f"at lag D = {lag_s:.2f} s: the events' p"),
               Line2D([], [], color=EVENT, marker="v", ls="none", ms=5, label=f"standing event at its p ({len(times)})"),
               Line2D([], [], color=style.CHANCE, ls=":", lw=1.0, label=f"confirm threshold {threshold:g}"),
               Patch(color=LABEL, alpha=0.3, label=f"label change \u00b1{match_window:g} s")]
    if provisional:
        handles.insert(2, Line2D([], [], color=EVENT, marker="v", mfc="none", ls="none", ms=5,
                                 label=f"provisional event ({len(provisional)})"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), handlelength=1.5)
    ax.set_ylim(0, 1.08)
    ax.set_ylabel("event\nprobability p")
    ax.set_xlabel("time from the start of the recording (s)")
    ax.set_xlim(0, t_end)
    if title:
        fig.suptitle(title + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
    fig.savefig(out, dpi=150)
    plt.close(fig)
