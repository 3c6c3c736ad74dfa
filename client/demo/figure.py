"""The demo's picture: joint angles (right arm, left arm), the published boundary probability under them, and
the boundary events the daemon announced as vertical lines through every panel."""
from __future__ import annotations

import numpy as np

from actseg.client.plotting import pyplot, style

BOUNDARY = "#D55E00"          # vermilion: no trace uses it
TRACE_COLOURS = ["#0072B2", "#009E73", "#CC79A7", "#000000", "#56B4E9", "#E69F00"]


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


def plot_demo(out, X, dt: float, channels, prob, boundaries, *, threshold: float = 0.5, lag_s: float = 0.0,
              title: str = "", subtitle: str = "") -> None:
    """X (T, L) radians; prob (T,) P(frame b starts a segment) (NaN where not published); boundaries: records
    with .frame/.time/.p. Writes a PNG to `out`."""
    plt = pyplot()
    style.apply(plt)
    X = np.asarray(X, dtype=float)
    T = X.shape[0]
    t = np.arange(T) * dt
    groups = _side_groups(list(channels))
    fig, axes = plt.subplots(len(groups) + 1, 1, sharex=True, figsize=(10, 2.0 * len(groups) + 2.3),
                             gridspec_kw={"height_ratios": [2.2] * len(groups) + [1.6]}, layout="constrained")
    times = [b.time for b in boundaries]
    for ax, (name, idx) in zip(axes, groups):
        for k, i in enumerate(idx):
            ax.plot(t, np.degrees(X[:, i]), color=TRACE_COLOURS[k % len(TRACE_COLOURS)], lw=1.0,
                    label=_pretty(channels[i]))
        for b in times:
            ax.axvline(b, color=BOUNDARY, lw=0.9, alpha=0.75, zorder=0)
        ax.set_ylabel(f"{name}\nangle (deg)")
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), handlelength=1.5)
        ax.grid(axis="y", alpha=0.25)

    ax = axes[-1]
    ax.fill_between(t, np.nan_to_num(prob), step="mid", color=style.MACHINE, alpha=0.25, lw=0)
    ax.plot(t, prob, color=style.MACHINE, lw=0.9, drawstyle="steps-mid", label=f"P(segment starts at t | data to t + {lag_s:g} s)")
    ax.axhline(threshold, color=style.CHANCE, ls=":", lw=0.9, label=f"event threshold {threshold:g}")
    for b in times:
        ax.axvline(b, color=BOUNDARY, lw=0.9, alpha=0.75, zorder=0)
    if boundaries:
        ax.plot([b.time for b in boundaries], [b.p for b in boundaries], "v", color=BOUNDARY, ms=5,
                label=f"boundary event ({len(boundaries)})")
    else:
        ax.plot([], [], color=BOUNDARY, lw=0.9, label="boundary event (none)")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("boundary\nprobability")
    ax.set_xlabel("time from the start of the excerpt (s)")
    ax.set_xlim(0, T * dt)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), handlelength=1.5)
    if title:
        fig.suptitle(title + (f"\n{subtitle}" if subtitle else ""), fontsize=10)
    fig.savefig(out, dpi=150)
    plt.close(fig)
