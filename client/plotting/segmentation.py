"""Joint-angle traces with the fitted piecewise polynomial, the machine's boundary density under them, and the
human segmentation for comparison (Endres et al. 2011, Figs. 1C and 3)."""
from __future__ import annotations

import math

import numpy as np

from . import pyplot, style


def _window(T: int, dt: float, start: float | None, end: float | None) -> slice:
    a = 0 if start is None else max(0, int(math.floor(start / dt)))
    b = T if end is None else min(T, int(math.ceil(end / dt)) + 1)
    if b <= a:
        raise ValueError(f"empty time range {start}..{end} s")
    return slice(a, b)


def plot_segmentation(X, dt: float, channels, boundary_prob, *, map_boundaries=None, trajectory=None,
                      trajectory_label: str = "posterior predictive", human_times=None, window: float = 0.25,
                      human=None, human_boundary_density=None, start: float | None = None,
                      end: float | None = None, title: str | None = None, degrees: bool = True,
                      channels_per_panel: int = 4, out=None, width: float = 7.0, decimation: int = 1):
    """Draw the figure; save it to ``out`` (PNG) if given; return the matplotlib Figure.

    ``decimation`` k > 1: the segmentation was computed at an analysis rate, on block means of k input frames
    (analysis frame j = input frames [j*k, (j+1)*k)); boundary_prob, map_boundaries and trajectory are then on
    that grid (ceil(T/k) frames) while X stays at the input's rate. Everything is drawn on the input's time
    base: a boundary at analysis frame j at j*k*dt (where its block starts, the time `segment` reports), the
    density (per second of dt*k) and the trajectory at the block's centre.

    X (T, L) angles in radians (shown in degrees unless ``degrees=False``); boundary_prob (T,) the machine's
    P(boundary at frame | D), shown as a density in boundaries per second (prob / dt); map_boundaries frames;
    trajectory (T, L) the fitted piecewise polynomial; human_times (s): human point-set boundaries, shown with
    their +-window hit zones; human: a HumanSegmentation (key presses, on its own frame grid), shown as its
    key-press rate with the +-1 s.d. band and threshold; human_boundary_density: events/s on the human's grid
    (or the recording's, without ``human``), e.g. ``human.boundary_density()``.
    """
    plt = pyplot()
    style.apply(plt)
    X = np.asarray(X, dtype=float)
    T, L = X.shape
    prob = np.asarray(boundary_prob, dtype=float)
    k = max(1, int(decimation))
    Ta = -(-T // k)                                  # analysis frames: ceil(T / k)
    if prob.shape != (Ta,):
        raise ValueError(f"boundary_prob has {prob.size} entries for {Ta} "
                         + (f"analysis frames ({T} frames decimated by {k})" if k > 1 else "frames"))
    sl = _window(T, dt, start, end)
    t = np.arange(T)[sl] * dt
    t0, t1 = t[0], t[-1]
    dta = dt * k                                     # the analysis frame interval
    ta_all = (np.arange(Ta) * k + (k - 1) / 2.0) * dt    # block centres, in the input's seconds
    asl = (ta_all >= t0 - dta / 2) & (ta_all <= t1 + dta / 2)
    ta = ta_all[asl]
    if trajectory is not None and np.shape(trajectory) != (Ta, L):
        raise ValueError(f"trajectory has shape {np.shape(trajectory)}, not ({Ta}, {L})")
    scale = 180.0 / np.pi if degrees else 1.0
    unit = "deg" if degrees else "rad"
    channels = list(channels) if channels is not None else [f"ch{i}" for i in range(L)]
    groups = [list(range(i, min(L, i + channels_per_panel))) for i in range(0, L, channels_per_panel)]
    n_human = 1 if human is not None else 0
    heights = [2.0] * len(groups) + [1.3] + [1.3] * n_human
    fig, axes = plt.subplots(len(heights), 1, sharex=True, figsize=(width, 0.2 + 1.25 * sum(heights) / 1.3),
                             gridspec_kw={"height_ratios": heights, "hspace": 0.12}, layout="constrained")
    axes = np.atleast_1d(axes)

    map_t = None
    if map_boundaries is not None:
        mb = np.asarray(map_boundaries, dtype=np.int64) * k      # input frames where the blocks start
        map_t = mb[(mb > 0) & (mb >= sl.start) & (mb < sl.stop)] * dt
    human_t = None
    if human_times is not None:
        ht = np.asarray(human_times, dtype=float)
        human_t = ht[(ht >= t0 - window) & (ht <= t1 + window)]

    # ---- traces ---------------------------------------------------------------------------------------------
    from matplotlib.lines import Line2D

    for g, (ax, idx) in enumerate(zip(axes, groups)):
        handles = []
        for k, i in enumerate(idx):
            colour = style.PALETTE[k % len(style.PALETTE)]
            handles += ax.plot(t, X[sl, i] * scale, color=colour, lw=1.0, label=channels[i])
            if trajectory is not None:
                ax.plot(ta, np.asarray(trajectory)[asl, i] * scale, color="k", lw=0.8, ls="--")
        if trajectory is not None:
            handles.append(Line2D([], [], color="k", lw=0.8, ls="--", label=trajectory_label))
        if map_t is not None:
            for b in map_t:
                ax.axvline(b, color=style.MACHINE, lw=0.5, alpha=0.5, zorder=0)
            if g == 0:
                handles.append(Line2D([], [], color=style.MACHINE, lw=0.5, alpha=0.5, label="MAP boundary"))
        if human_t is not None:
            for b in human_t:
                ax.axvline(b, color=style.HUMAN, lw=1.2, alpha=0.8, zorder=0)
            if g == 0:
                handles.append(Line2D([], [], color=style.HUMAN, lw=1.2, label="human boundary"))
        ax.set_ylabel(f"angle ({unit})")
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)

    # ---- machine boundary density -----------------------------------------------------------------------------
    ax = axes[len(groups)]
    dens = prob[asl] / dta
    ax.fill_between(ta, dens, step="mid", color=style.MACHINE, alpha=0.35, lw=0)
    ax.plot(ta, dens, drawstyle="steps-mid", color=style.MACHINE, lw=0.8, label="machine boundary density")
    if human_t is not None:
        for k, b in enumerate(human_t):
            ax.axvspan(b - window, b + window, color=style.HUMAN, alpha=0.15, lw=0,
                       label=f"human boundary ±{window:g} s" if k == 0 else None)
            ax.axvline(b, color=style.HUMAN, lw=1.2)
    if human is not None:                 # the human binning has its own frame grid
        th = np.arange(human.T) * human.dt
        hsl = (th >= t0 - human.dt / 2) & (th <= t1 + human.dt / 2)
    if human_boundary_density is not None:
        hb = np.asarray(human_boundary_density, dtype=float)
        hb, tb = (hb[hsl], th[hsl]) if human is not None else (hb[sl], t)
        ax.plot(tb, hb, drawstyle="steps-mid", color=style.HUMAN, lw=0.8, label="human boundaries (sampled, thresholded)")
    if map_t is not None and map_t.size:
        top = max(float(dens.max()), 1e-12)
        ax.plot(map_t, np.full(map_t.size, top * 1.08), "v", color=style.MACHINE, ms=3.5, label="MAP boundaries")
    ax.set_ylabel("boundaries / s")
    ax.set_ylim(bottom=0)
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)

    # ---- human segmentation density (key presses) ---------------------------------------------------------------
    if human is not None:
        ax = axes[-1]
        rate = np.asarray(human.rate)[hsl]
        sd = np.asarray(human.rate_sd)[hsl]
        ax.fill_between(th[hsl], np.maximum(rate - sd, 0), rate + sd, color=style.HUMAN, alpha=0.25, lw=0,
                        label="±1 s.d. (posterior)")
        ax.plot(th[hsl], rate, color=style.HUMAN, lw=1.0, label="human segmentation density")
        if human.threshold is not None:
            ax.axhline(human.threshold, color="k", lw=0.7, ls=":", label=f"threshold {human.threshold:g} /s")
        ax.set_ylabel("key presses / s\nper observer trial")
        ax.set_ylim(bottom=0)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)

    axes[-1].set_xlabel("time (s)")
    axes[-1].set_xlim(t0, t1)
    if title:
        axes[0].set_title(title, loc="left")
    if out is not None:
        fig.savefig(out)
        plt.close(fig)
    return fig
