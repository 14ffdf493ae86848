"""Figures of the paper's toy examples, drawn from `simtune.experiments.toy` data.

matplotlib is imported here only, and the figures are rendered on the Agg canvas (no pyplot, no
global backend switch). Colours follow the paper: real robot = blue, simulator = orange, current
guess θ* = red.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import FancyArrowPatch, Patch

from simtune.experiments.toy import (
    OPTIMUM,
    REAL,
    SIM,
    ConfidenceCase,
    ModelState,
    MultiFidelityResult,
    ShciGiboRun,
    Snapshot,
    ToldEvaluation,
    ToySettings,
    confidence_cases,
    multi_fidelity_queries,
    objective,
    objective_gradient,
    shci_gibo_run,
    simulator,
    simulator_gradient,
)

REAL_COLOR = "tab:blue"
SIM_COLOR = "tab:orange"
THETA_COLOR = "tab:red"
REGION_COLOR = "0.45"
FORMATS = ("png", "pdf")
FIGURE_NAMES = ("confidence_regions", "multi_fidelity_queries", "shci_gibo_process")
F_SIM = r"$f_{\mathrm{sim}}$"
GRAD = r"$\nabla f$"


def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


# ---------------------------------------------------------------------------- confidence regions
def plot_confidence_regions(cases: Sequence[ConfidenceCase]) -> Figure:
    """Fig. "Visualization of improvement confidence regions", one panel per gradient belief."""
    figure = _figure(4.3 * len(cases), 5.1)
    axes = np.atleast_1d(figure.subplots(1, len(cases)))
    for ax, case in zip(axes, cases, strict=True):
        _confidence_panel(ax, case)
    region = "true gradients $g$ for which the step $\\eta\\mu$ improves $f$ (Lemma 1)"
    handles = [
        Line2D([], [], ls="none", marker=".", color=REGION_COLOR, label=region),
        Line2D(
            [],
            [],
            color="black",
            ls="--",
            lw=1,
            label=r"boundary $\langle \mu/\|\mu\|, g\rangle = (L\eta/2)\,\|\mu\|$",
        ),
        Line2D([], [], color="0.15", lw=0.8, label="density contours (1, 2, 3 std)"),
        Line2D([], [], color="black", lw=2, label=r"mean vector $\mu$"),
    ]
    figure.legend(handles=handles, loc="outside lower center", ncol=2, frameon=False, fontsize=9)
    figure.suptitle(r"Improvement confidence regions ($L\eta = 1$)", fontsize=12)
    return figure


def _confidence_panel(ax: Axes, case: ConfidenceCase) -> None:
    mean = case.mean
    x, y = case.grid_x, case.grid_y
    stride = max(1, x.shape[0] // 30)
    region = case.improves[::stride, ::stride]
    ax.scatter(
        x[::stride, ::stride][region],
        y[::stride, ::stride][region],
        s=2.5,
        color=REGION_COLOR,
        linewidths=0,
        zorder=1,
    )
    contours = ax.contour(
        x, y, case.mahalanobis, levels=[1.0, 2.0, 3.0], colors="0.15", linewidths=0.8, zorder=2
    )
    # Labels on the side away from the boundary line (at 20° from the mean).
    spread = np.sqrt(np.diag(case.covariance)) * np.array([np.cos(0.35), np.sin(0.35)])
    ax.clabel(
        contours,
        fmt={1.0: "1σ", 2.0: "2σ", 3.0: "3σ"},
        fontsize=8,
        manual=[tuple(mean + k * spread) for k in (1.0, 2.0, 3.0)],
    )
    unit = mean / np.linalg.norm(mean)
    ax.axline(
        tuple(case.threshold * unit),
        slope=-unit[0] / unit[1],
        color="black",
        ls="--",
        lw=1,
        zorder=2,
    )
    ax.axhline(0.0, color="0.7", lw=0.6, zorder=0)
    ax.axvline(0.0, color="0.7", lw=0.6, zorder=0)
    ax.annotate(
        "",
        xy=tuple(mean),
        xytext=(0.0, 0.0),
        zorder=4,
        arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.8, "shrinkA": 0, "shrinkB": 0},
    )
    ax.text(mean[0], mean[1], f"  $\\mu_{case.name}$", fontsize=11, ha="left", va="top", zorder=4)
    ax.set_title(
        f"$\\nabla F_{case.name} \\sim \\mathcal{{N}}(({mean[0]:g}, {mean[1]:g})^\\top, "
        f"{case.covariance[0, 0]:g}\\,I)$",
        fontsize=11,
    )
    ax.text(
        0.03,
        0.03,
        "improvement confidence\n"
        f"reference (paper; variance as std): {100 * case.probability['reference']:.1f} %\n"
        f"corrected: {100 * case.probability['corrected']:.1f} %",
        transform=ax.transAxes,
        va="bottom",
        fontsize=9,
        bbox={"boxstyle": "round", "facecolor": "white", "edgecolor": "0.6"},
        zorder=5,
    )
    ax.set_xlim(x.min(), x.max())
    ax.set_ylim(y.min(), y.max())
    ax.set_aspect("equal")
    ax.set_xlabel("$g_1$")
    ax.set_ylabel("$g_2$")


# ---------------------------------------------------------------------------- 1-D panels
def _theta_star(ax: Axes, theta_star: float, *, cross: bool) -> None:
    """θ* as a dotted vertical line, and (`cross`) a red cross on the θ axis."""
    ax.axvline(theta_star, color=THETA_COLOR, lw=0.8, ls=":", zorder=1)
    if cross:
        low = ax.get_ylim()[0]
        ax.plot(
            [theta_star],
            [low],
            marker="x",
            color=THETA_COLOR,
            ms=11,
            mew=2.5,
            ls="none",
            clip_on=False,
            zorder=6,
        )


def _truth_and_posterior(
    ax: Axes,
    grid: np.ndarray,
    ylim: tuple[float, float],
    curves: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    **sim_style: float,
) -> None:
    """The robot's and the simulator's curve, the posterior mean (dashed) and its ± 1 std band
    on [0, 1] x `ylim`; `curves` = (robot, simulator, mean, std)."""
    real, sim, mean, std = curves
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(*ylim)
    ax.plot(grid, real, color=REAL_COLOR, lw=1.5)
    ax.plot(grid, sim, color=SIM_COLOR, ls="-.", **sim_style)
    ax.plot(grid, mean, color=REAL_COLOR, lw=1.5, ls="--")
    ax.fill_between(grid, mean - std, mean + std, color=REAL_COLOR, alpha=0.2, lw=0)


def _function_axes(ax: Axes, state: ModelState) -> None:
    curves = state.curves
    grid = curves.theta
    values = (objective(grid), simulator(grid), curves.mean, curves.std)
    _truth_and_posterior(ax, grid, (-1.9, 1.9), values, lw=1.5)
    data = state.data
    for source, color in ((REAL, REAL_COLOR), (SIM, SIM_COLOR)):
        mask = data.source == source
        ax.scatter(
            data.theta[mask],
            data.value[mask],
            marker="*",
            s=120,
            color=color,
            edgecolors="black",
            linewidths=0.5,
            zorder=5,
        )
    _theta_star(ax, state.theta_star, cross=True)


def _gradient_axes(ax: Axes, state: ModelState) -> None:
    curves = state.curves
    grid = curves.theta
    values = (
        objective_gradient(grid),
        simulator_gradient(grid),
        curves.gradient_mean,
        curves.gradient_std,
    )
    _truth_and_posterior(ax, grid, (-10.0, 10.0), values, lw=1.0, alpha=0.8)
    ax.text(
        0.03,
        0.04,
        f"std $\\nabla f(\\theta^*)$ = {state.gradient_std_at_theta_star:.2f}",
        transform=ax.transAxes,
        fontsize=9,
        bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "edgecolor": "none"},
    )
    _theta_star(ax, state.theta_star, cross=False)


def _legend_handles(*, acquisition: bool) -> list[Line2D | Patch]:
    handles: list[Line2D | Patch] = [
        Line2D([], [], color=REAL_COLOR, lw=1.5, label=f"$f$, {GRAD} (robot)"),
        Line2D(
            [],
            [],
            color=SIM_COLOR,
            lw=1.5,
            ls="-.",
            label=F_SIM + r", $\nabla f_{\mathrm{sim}}$ (simulator)",
        ),
        Line2D(
            [], [], color=REAL_COLOR, lw=1.5, ls="--", label=r"posterior mean $\mu$, $\nabla\mu$"
        ),
        Patch(color=REAL_COLOR, alpha=0.2, label="± 1 posterior std"),
        *(
            Line2D(
                [], [], ls="none", marker="*", ms=11, color=color, mec="black", mew=0.5, label=label
            )
            for color, label in ((REAL_COLOR, "robot data"), (SIM_COLOR, "simulator data"))
        ),
        Line2D(
            [],
            [],
            ls=":",
            marker="x",
            ms=9,
            mew=2.5,
            color=THETA_COLOR,
            label=r"current guess $\theta^*$",
        ),
    ]
    if acquisition:
        handles += [
            Line2D([], [], color=REAL_COLOR, lw=1.5, label="GI of a robot candidate"),
            Line2D([], [], color=SIM_COLOR, lw=1.5, ls="-.", label="GI of a simulator candidate"),
            Patch(color="0.88", label=r"query box $\theta^* \pm \delta$"),
            Line2D(
                [],
                [],
                ls="none",
                marker="v",
                ms=8,
                color="0.5",
                mec="black",
                mew=0.5,
                label="next query (its source's colour)",
            ),
        ]
    return handles


# ---------------------------------------------------------------------------- multi-fidelity
def plot_multi_fidelity(result: MultiFidelityResult) -> Figure:
    """Fig. "Multi-fidelity queries": initial state, then the same queries from either source."""
    figure = _figure(10.5, 8.8)
    top, bottom = figure.subfigures(2, 1, hspace=0.07)
    left, middle, right = top.subfigures(1, 3, width_ratios=[1.0, 2.0, 1.0])
    sim_block, real_block = bottom.subfigures(1, 2, wspace=0.04)
    queries = " and ".join(f"{q:g}" for q in result.queries)
    blocks = (
        (
            middle,
            result.initial,
            f"initial: the robot evaluates $\\theta_0$ = {result.initial.theta_star:g}",
        ),
        (sim_block, result.simulator, f"+ two queries at {queries} from the simulator"),
        (real_block, result.robot, f"+ two queries at {queries} from the robot"),
    )
    for block, state, title in blocks:
        upper, lower = block.subplots(2, 1, sharex=True)
        _function_axes(upper, state)
        _gradient_axes(lower, state)
        upper.set_ylabel(r"$f(\theta)$")
        lower.set_ylabel(r"$\nabla f(\theta)$")
        lower.set_xlabel(r"$\theta$")
        block.suptitle(title, fontsize=11)
    right.legend(
        handles=_legend_handles(acquisition=False), loc="center left", fontsize=8.5, frameon=False
    )
    settings = result.settings
    left.text(
        0.5,
        0.5,
        "SE kernels\n"
        f"$K_f$: $l$ = {settings.lengthscale:g}, $\\sigma_f^2$ = {settings.outputscale:g}\n"
        f"$K_m$: $l$ = {settings.gap_lengthscale:g}, $\\sigma_m^2$ = {settings.gap_outputscale:g}\n"
        f"noise variance {settings.noise:g}",
        ha="center",
        va="center",
        fontsize=9,
        color="0.3",
    )
    for x_end, text, color in (
        (0.25, "query from " + F_SIM, SIM_COLOR),
        (0.75, "query from $f$", REAL_COLOR),
    ):
        x_start = 0.5 + (x_end - 0.5) * 0.3
        figure.add_artist(
            FancyArrowPatch(
                (x_start, 0.512),
                (x_end, 0.478),
                transform=figure.transFigure,
                arrowstyle="-|>",
                mutation_scale=16,
                color=color,
                lw=1.8,
            )
        )
        figure.text(
            (x_start + x_end) / 2,
            0.495,
            text,
            color=color,
            ha="center",
            va="center",
            fontsize=10,
            bbox={"facecolor": "white", "edgecolor": "none", "pad": 1},
        )
    figure.suptitle("Multi-fidelity queries", fontsize=12)
    return figure


# ---------------------------------------------------------------------------- S-HCI-GIBO run
HEADINGS = {
    "initial": "initial policy",
    "sim 1": "query from " + F_SIM,
    "sim 2": "query from " + F_SIM,
    "update 1": "update policy",
    "update 2": "update policy",
}


def plot_shci_gibo_run(run: ShciGiboRun) -> Figure:
    """Fig. "Visualization of the S-HCI-GIBO optimization process": five snapshots of a run."""
    snapshots = run.figure_snapshots()
    columns = len(snapshots)
    figure = _figure(3.3 * columns, 9.4)
    axes = figure.subplots(3, columns, sharex=True)
    previous = 0
    for column, (label, snapshot) in enumerate(snapshots.items()):
        details = _segment_text(run, previous, snapshot)
        previous = snapshot.events
        axes[0, column].set_title(f"({'abcde'[column]}) {HEADINGS[label]}\n{details}", fontsize=9.5)
        _function_axes(axes[0, column], snapshot.state)
        _gradient_axes(axes[1, column], snapshot.state)
        last = run.events[snapshot.events - 1]
        switches = last.source != "real" and getattr(snapshot.next_query, "source", "") == "real"
        _acquisition_axes(axes[2, column], snapshot, switches=switches, beta=run.settings.beta)
        axes[2, column].set_xlabel(r"$\theta$")
        if column:
            axes[0, column].tick_params(labelleft=False)
            axes[1, column].tick_params(labelleft=False)
    axes[0, 0].set_ylabel(r"$f(\theta)$")
    axes[1, 0].set_ylabel(r"$\nabla f(\theta)$")
    axes[2, 0].set_ylabel(r"gradient information at $\theta^*$")
    figure.legend(
        handles=_legend_handles(acquisition=True),
        loc="outside lower center",
        ncol=6,
        fontsize=9,
        frameon=False,
    )
    settings = run.settings
    figure.suptitle(
        r"S-HCI-GIBO on $f = \sin 2\pi\theta$ with the simulator "
        r"$f_{\mathrm{sim}} = f + 0.4\cos 2\pi\theta$ "
        f"($\\theta_0$ = {settings.theta0:g}, maximum at $\\theta$ = {OPTIMUM:g}; "
        f"$\\alpha$ = {settings.alpha:g}, $\\beta$ = {settings.beta:g}, "
        f"$\\eta$ = {settings.eta:g}, $L = 4\\pi^2$)",
        fontsize=11,
    )
    return figure


def _event_text(event: ToldEvaluation) -> str:
    if event.role == "incumbent":
        return f"robot evaluates θ* = {event.theta:.2f}"
    who = "robot" if event.source == "real" else "simulator"
    return f"{who} query at θ = {event.theta:.2f}"


def _segment_text(run: ShciGiboRun, start: int, snapshot: Snapshot) -> str:
    """What happened in tells `start` … `snapshot.events − 1`, for a column heading."""
    lines = []
    for event in run.events[start : snapshot.events]:
        lines.append(_event_text(event))
        if event.stepped:
            update = run.updates[event.update]
            if not update.committed:
                lines.append("query cap reached")
            elif update.sim_queries + update.real_queries:
                lines.append(f"committed: p = {update.probability:.4f} > α")
            else:
                lines.append(f"no query needed: p = {update.probability:.4f} > α")
            lines.append(f"step θ* {event.theta_star_before:.2f} → {event.theta_star_after:.2f}")
    return "\n".join(lines)


def _acquisition_axes(ax: Axes, snapshot: Snapshot, *, switches: bool, beta: float) -> None:
    """GI of a robot and of a simulator candidate; `switches` marks the SimToReal switch."""
    grid = snapshot.state.curves.theta
    ax.axvspan(*snapshot.box, color="0.88", lw=0, zorder=0)
    ax.plot(grid, snapshot.information_real, color=REAL_COLOR, lw=1.5)
    ax.plot(grid, snapshot.information_sim, color=SIM_COLOR, lw=1.5, ls="-.")
    low = min(snapshot.information_real.min(), snapshot.information_sim.min())
    high = max(snapshot.information_real.max(), snapshot.information_sim.max())
    margin = 0.12 * (high - low)
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(low - margin, high + margin)
    query = snapshot.next_query
    if query is not None:
        values = snapshot.information_real if query.source == "real" else snapshot.information_sim
        color = REAL_COLOR if query.source == "real" else SIM_COLOR
        ax.plot(
            [query.theta],
            [np.interp(query.theta, grid, values) + 0.35 * margin],
            marker="v",
            color=color,
            mec="black",
            mew=0.5,
            ms=8,
            ls="none",
            zorder=4,
        )
    title = f"best gain: robot {snapshot.best_gain(REAL):.2f}, sim {snapshot.best_gain(SIM):.2f}"
    if switches:
        title += f" < β = {beta:g}: switch"
    ax.set_title(title, fontsize=8.5)
    _theta_star(ax, snapshot.theta_star, cross=False)


# ---------------------------------------------------------------------------- output
def save_figure(figure: Figure, path: Path, formats: Sequence[str] = FORMATS) -> list[Path]:
    """Write `figure` as `path.<format>` for each format; returns the written paths."""
    written = []
    for extension in formats:
        target = path.with_suffix(f".{extension}")
        figure.savefig(target, dpi=150)
        written.append(target)
    return written


def write_toy_figures(
    out: Path, formats: Sequence[str] = FORMATS, settings: ToySettings | None = None
) -> list[Path]:
    """Compute the three toy examples and write their figures to `out`; returns the paths."""
    settings = settings or ToySettings()
    out.mkdir(parents=True, exist_ok=True)
    figures = (
        plot_confidence_regions(confidence_cases()),
        plot_multi_fidelity(multi_fidelity_queries(settings)),
        plot_shci_gibo_run(shci_gibo_run(settings)),
    )
    written = []
    for name, figure in zip(FIGURE_NAMES, figures, strict=True):
        written += save_figure(figure, out / name, formats)
    return written
