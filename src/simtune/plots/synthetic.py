"""Paper-style figure of the within-model comparison (Fig. "Within-model comparison").

One panel per dimension. For each SA level y ∈ [0, 0.99] the x coordinate is the mean over
objectives of the evaluations needed to reach y (capped at the budget), with ± one standard
deviation shaded horizontally — the published plot's construction (docs/synthetic-results.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simtune.experiments.metrics import evaluations_to_reach
from simtune.plots import save_png_pdf

COLORS = {
    "gibo": "tab:green",
    "hci-gibo": "tab:blue",
    "s-hci-gibo": "tab:orange",
    "ars": "tab:gray",
    "ei-bo": "tab:purple",
    "crbo": "tab:red",
    "turbo": "tab:brown",
    "les": "tab:pink",
    "mpd": "tab:olive",
    "minucb": "tab:cyan",
    "la-minucb": "darkslateblue",
}
# The newer local-BO peers are drawn dash-dotted.
PEERS = ("mpd", "minucb", "la-minucb")


def plot_within_model(curves: dict[tuple[str, int], np.ndarray], path: Path) -> list[Path]:
    """Draw the figure; writes `path` (PNG) and the same name as PDF. Returns the files."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dims = sorted({dim for _, dim in curves})
    labels = sorted({label for label, _ in curves})
    rows = 1 if len(dims) <= 3 else 2
    cols = min(3, len(dims))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    levels = np.linspace(0.0, 0.99, 100)
    for ax, dim in zip(axes.flat, dims, strict=False):
        for label in labels:
            stack = curves.get((label, dim))
            if stack is None:
                continue
            budget = stack.shape[1] - 1
            needed = np.array([[evaluations_to_reach(c, y, budget) for y in levels] for c in stack])
            mean, std = needed.mean(0), needed.std(0)
            method = label.split("[")[0]
            style = "--" if label.endswith("[reference]") else "-." if method in PEERS else "-"
            color = COLORS.get(method, "black")
            ax.plot(mean, levels, style, color=color, label=label, lw=1.6)
            ax.fill_betweenx(levels, mean - std, mean + std, color=color, alpha=0.08)
        ax.set_title(f"d = {dim}")
        ax.set_xlim(0, max(s.shape[1] - 1 for s in curves.values()))
        ax.set_ylim(0, 1)
        ax.set_xlabel("real evaluations")
        ax.set_ylabel("solution accuracy")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(dims) :]:
        ax.axis("off")
    legend: dict[str, object] = {}
    for ax in axes.flat:  # a method may be missing from some panels (a partial sweep)
        for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
            legend.setdefault(name, handle)
    names = sorted(legend)
    handles = [legend[name] for name in names]
    fig.legend(handles, names, loc="lower center", ncol=min(6, len(names)), frameon=False)
    fig.tight_layout(rect=(0, 0.08 if len(names) > 6 else 0.06, 1, 1))
    written = save_png_pdf(fig, path)
    plt.close(fig)
    return written
