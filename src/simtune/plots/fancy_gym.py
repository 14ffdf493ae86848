"""Paper-style figure of the fancy_gym fine-tuning (Fig. "Results of fine-tuning control policies").

One panel per environment: the improvement of the noiseless real normalized return of each
method's guess over the start, against real episodes, mean ± one standard deviation over runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from simtune.plots import save_png_pdf

COLORS = {
    "gibo": "tab:green",
    "hci-gibo": "tab:blue",
    "s-hci-gibo": "tab:orange",
    "crbo": "tab:red",
    "bbrl-ppo": "tab:gray",
}


def plot_fine_tuning(curves: dict[str, dict[str, np.ndarray]], path: Path) -> list[Path]:
    """Draw the figure from `{env: {method: runs x (budget + 1)}}`; writes PNG and PDF."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = list(curves)
    fig, axes = plt.subplots(1, len(envs), figsize=(4.2 * len(envs), 3.4), squeeze=False)
    for ax, env in zip(axes.flat, envs, strict=True):
        for method, runs in curves[env].items():
            episodes = np.arange(runs.shape[1])
            mean, std = runs.mean(0), runs.std(0)
            # A fitted variant ("hci-gibo+simulator") is its method's colour, dashed.
            base, fitted = method.split("+")[0], "+" in method
            color = COLORS.get(base, "black")
            ax.plot(
                episodes,
                mean,
                color=color,
                lw=1.6,
                ls="--" if fitted else "-",
                label=f"{method} ({runs.shape[0]})",
            )
            ax.fill_between(episodes, mean - std, mean + std, color=color, alpha=0.12)
        ax.set_title(env)
        ax.set_xlabel("real episodes")
        ax.set_ylabel("normalized real return − start")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    written = save_png_pdf(fig, path)
    plt.close(fig)
    return written
