"""Figures of the sim-to-real pendulum experiment (paper Figs. progress, trade-off, trajectory)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from simtune.experiments.metrics import running_best
from simtune.plots import save_png_pdf

REAL_COLOR, SIM_COLOR, SIM_ONLY_COLOR = "tab:blue", "tab:orange", "lightskyblue"
LABELS = {
    "hci-real": "HCI-GIBO (robot)",
    "shci-real": "S-HCI-GIBO (robot + simulator)",
    "hci-sim": "HCI-GIBO (simulator only, deployed)",
    "mpd-real": "MPD (robot)",
    "minucb-real": "MinUCB (robot)",
    "la-minucb-real": "LA-MinUCB (robot)",
}
# Robot-only curves in the progress figure (the local-BO peers dashed).
CURVES = (
    ("hci-real", "tab:green", "-"),
    ("shci-real", REAL_COLOR, "-"),
    ("mpd-real", "tab:red", "--"),
    ("minucb-real", "tab:purple", "--"),
    ("la-minucb-real", "tab:brown", "--"),
)


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> list[Path]:
    return save_png_pdf(fig, path, tight=True)


def plot_progress(records: Sequence[dict[str, Any]], path: Path) -> list[Path]:
    """Reward level of the best guess so far vs real evaluations (mean ± std over trials)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for setting, color, style in CURVES:
        runs = [running_best(r["levels"]) for r in records if r["job"]["setting"] == setting]
        if not runs:
            continue
        length = min(len(run) for run in runs)
        stack = np.stack([run[:length] for run in runs])
        x = np.arange(length)
        mean, std = stack.mean(0), stack.std(0)
        label = f"{LABELS[setting]}, {len(runs)} trials"
        ax.plot(x, mean, color=color, ls=style, lw=2, label=label)
        ax.fill_between(x, mean - std, mean + std, color=color, alpha=0.2)
    sim_only = [r["final_level"] for r in records if r["job"]["setting"] == "hci-sim"]
    if sim_only:
        ax.errorbar(
            [1],
            [np.mean(sim_only)],
            yerr=[np.std(sim_only)],
            fmt="o",
            ms=8,
            color=SIM_ONLY_COLOR,
            mec="tab:blue",
            capsize=4,
            label=LABELS["hci-sim"],
        )
    ax.set_xlabel("evaluations on the robot")
    ax.set_ylabel("reward level  (c(θ₀) − c(θ)) / c(θ₀)")
    ax.set_ylim(bottom=min(0.0, ax.get_ylim()[0]), top=1.0)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Sim-to-real pendulum: progress of the best policy")
    files = _save(fig, path)
    plt.close(fig)
    return files


def trade_off_counts(
    records: Sequence[dict[str, Any]], *, max_updates: int = 30
) -> tuple[np.ndarray, np.ndarray, int]:
    """S-HCI-GIBO's simulator queries and robot evaluations per update, `trials x updates`
    (NaN after a trial's last update), for the first `max_updates` updates, and the largest
    number of updates of a trial."""
    runs = [r for r in records if r["job"]["setting"] == "shci-real"]
    if not runs:
        raise ValueError("no S-HCI-GIBO trials to plot")
    total = max(len(r["updates"]) for r in runs)
    count = min(total, max_updates)
    sims = np.full((len(runs), count), np.nan)
    reals = np.full((len(runs), count), np.nan)
    for i, run in enumerate(runs):
        for update in run["updates"][:count]:
            sims[i, update["index"]] = update["queries"].get("sim", 0)
            # The robot evaluation of the current policy θ* counts where the update made one
            # (the record's "incumbent"; the corrected S-HCI-GIBO makes it only after
            # max_free_updates updates without a robot rollout). Records written before the
            # flag was stored come from runs that evaluated θ* at every update.
            incumbent = int(update.get("incumbent", True))
            reals[i, update["index"]] = update["queries"].get("real", 0) + incumbent
    return sims, reals, total


def plot_trade_off(
    records: Sequence[dict[str, Any]], path: Path, *, max_updates: int = 30
) -> list[Path]:
    """S-HCI-GIBO's simulator and robot queries per policy update (bars: mean ± std).

    Only the first `max_updates` updates are drawn (later ones use few queries of either kind).
    """
    sims, reals, total = trade_off_counts(records, max_updates=max_updates)
    count = sims.shape[1]
    plt = _pyplot()
    x = np.arange(count)
    fig, ax = plt.subplots(figsize=(max(6.4, 0.3 * count + 2), 3.8))
    width = 0.42
    for offset, values, color, label in (
        (-width / 2, sims, SIM_COLOR, "simulator queries"),
        (width / 2, reals, REAL_COLOR, "robot evaluations (incl. the current policy's)"),
    ):
        mean, std = np.nanmean(values, 0), np.nanstd(values, 0)
        # Counts are non-negative: the lower whisker stops at zero.
        errors = np.vstack([np.minimum(std, mean), std])
        ax.bar(
            x + offset,
            mean,
            width,
            yerr=errors,
            color=color,
            label=label,
            error_kw={"elinewidth": 0.8, "capsize": 1.5},
        )
    shown = f"first {count} of {total} updates" if total > count else f"{total} updates"
    ax.set_xlabel("policy update")
    ax.set_ylabel("queries per update")
    ax.set_title(f"S-HCI-GIBO queries on simulator and robot ({len(sims)} trials, {shown})")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    files = _save(fig, path)
    plt.close(fig)
    return files


def plot_trajectories(record: dict[str, Any], path: Path, *, max_updates: int = 12) -> list[Path]:
    """The pole tip on the robot after successive gradient steps, against the reference curve.

    `updates[k]["theta"]` is the policy at the start of update k, i.e. after k steps; θ₀ = 0
    holds the tip still, so the curves start after the first step (spaced geometrically).
    """
    from simtune.tasks.pendulum import rollout

    plt = _pyplot()
    thetas = [u["theta"] for u in record["updates"]] + [record["final_theta"]]
    last = len(thetas) - 1
    picks = np.unique(np.geomspace(1, max(last, 1), min(max_updates, max(last, 1))).astype(int))
    # Records written before the rename say "paper"/"reference"; rollout() accepts both names.
    dmp = record["config"].get("dmp", "normalized")
    result = rollout(np.asarray([thetas[i] for i in picks]), "reality", seed=0, dmp=dmp)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colors = plt.cm.Blues(np.linspace(0.3, 1.0, len(picks)))
    for row, (index, color) in enumerate(zip(picks, colors, strict=True)):
        label = f"after {index} update{'s' if index > 1 else ''}" if row == 0 else None
        if row == len(picks) - 1:
            label = f"final policy ({index} updates)"
        ax.plot(result.tip[row, :, 0], result.tip[row, :, 1], color=color, lw=1.2, label=label)
    ax.plot(result.reference[:, 0], result.reference[:, 1], "k:", lw=2, label="reference")
    ax.set_aspect("equal")
    ax.set_xlabel("tip x [m]")
    ax.set_ylabel("tip y [m]")
    ax.set_title(
        f"Pole tip on the robot as the policy improves ({LABELS[record['job']['setting']]}, "
        f"trial {record['job']['trial']})",
        fontsize=9,
    )
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    files = _save(fig, path)
    plt.close(fig)
    return files
