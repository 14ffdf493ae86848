"""Reliability diagram of the HCI commitment: stated probability vs observed improvement."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from simtune.plots import save_png_pdf


def plot_reliability(
    panels: Mapping[str, Mapping[str, Sequence[dict[str, Any]]]],
    path: Path,
    *,
    legend_each: bool = False,
) -> list[Path]:
    """One panel per title (e.g. method and d), one line per label (e.g. the variant).

    Bins come from :func:`simtune.experiments.calibration.reliability`: each is a point at
    (mean stated, observed rate), its marker area growing with the number of steps; the
    diagonal is perfect calibration. The legend is in the first panel, or in every panel with
    `legend_each` (for panels whose lines differ). Writes PNG and PDF; returns both.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(panels)
    cols = max(1, min(3, len(labels)))
    rows = max(1, -(-len(labels) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.8 * cols, 3.6 * rows), squeeze=False)
    for ax in axes.flat[len(labels) :]:
        ax.set_visible(False)
    colors = ["tab:blue", "tab:red", "tab:green", "tab:orange", "tab:purple"]
    for ax, label in zip(axes.flat, labels, strict=False):
        ax.plot([0, 1], [0, 1], color="0.6", linestyle="--", linewidth=1, label="calibrated")
        lines = panels[label]
        for (name, bins), color in zip(lines.items(), colors * 4, strict=False):
            if not bins:
                continue
            total = sum(b["count"] for b in bins)
            stated = [b["stated"] for b in bins]
            observed = [b["observed"] for b in bins]
            sizes = [15 + 300 * b["count"] / total for b in bins]
            ax.plot(stated, observed, color=color, linewidth=1, label=name)
            ax.scatter(stated, observed, s=sizes, color=color, zorder=3, alpha=0.8)
            for b in bins:
                ax.annotate(
                    str(b["count"]),
                    (b["stated"], b["observed"]),
                    textcoords="offset points",
                    xytext=(4, -10),
                    fontsize=6,
                    color=color,
                )
        if not any(lines.values()):
            ax.text(0.5, 0.5, "no steps taken", ha="center", va="center")
        ax.set_xlim(0.0, 1.02)
        ax.set_ylim(0.0, 1.02)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("stated improvement probability")
        ax.set_ylabel("fraction of steps improving f")
        ax.grid(alpha=0.3)
    for ax in axes.flat[: len(labels) if legend_each else 1]:
        ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    written = save_png_pdf(fig, path)
    plt.close(fig)
    return written
