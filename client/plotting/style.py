"""One look for every figure: readable at column width, colour-blind-safe palette (Okabe-Ito)."""
from __future__ import annotations

PALETTE = ["#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000"]
MACHINE = "#0072B2"
HUMAN = "#D55E00"
CHANCE = "#7f7f7f"

RC = {
    "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9, "legend.fontsize": 8, "xtick.labelsize": 8,
    "ytick.labelsize": 8, "axes.spines.top": False, "axes.spines.right": False, "savefig.dpi": 200,
    "figure.dpi": 100, "lines.linewidth": 1.0, "legend.frameon": False,
}


def apply(plt) -> None:
    plt.rcParams.update(RC)
