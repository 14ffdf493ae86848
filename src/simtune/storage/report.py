"""Report of a stored study: progress plot, queries per policy update, and a table.

matplotlib is imported inside the functions, and figures are drawn with
`matplotlib.figure.Figure` (no pyplot), so neither importing this module nor writing a report
touches the user's plotting backend or global state.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, cast

from simtune.errors import MissingDependencyError
from simtune.storage.export import update_table
from simtune.storage.records import Trial

PROGRESS_FILE = "progress.png"
QUERIES_FILE = "queries_per_update.png"
TABLE_FILES = ("updates.csv", "updates.md")
STATUS_FILE = "status.json"


def write_report(trials: Sequence[Trial], status: Mapping[str, Any], out: str | Path) -> list[Path]:
    """Write the report files into directory `out`; returns their paths.

    Args:
        trials: the study's trials.
        status: the study's status (:func:`simtune.storage.export.status`).
        out: output directory (created if needed).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = update_table(trials)
    title = f"{status['name']} ({status['method']})"
    written = [
        plot_progress(trials, str(status["direction"]), out / PROGRESS_FILE, title=title),
        plot_queries_per_update(table, out / QUERIES_FILE, title=title),
        *_write_table(table, out),
        out / STATUS_FILE,
    ]
    (out / STATUS_FILE).write_text(json.dumps(status, indent=2) + "\n", encoding="utf-8")
    return written


def plot_progress(
    trials: Sequence[Trial], direction: str, path: str | Path, *, title: str = ""
) -> Path:
    """Value of every told evaluation and the best real one so far, against real evaluations.

    Simulator evaluations are drawn between the real evaluations they came after.
    """
    figure = progress_figure(trials, direction, title=title)
    figure.savefig(path, dpi=120)
    return Path(path)


def progress_figure(trials: Sequence[Trial], direction: str, *, title: str = "") -> Any:
    """The figure of :func:`plot_progress`."""
    told = [t for t in trials if t.state == "told"]
    real = [t for t in told if t.source == "real"]
    values = [float(cast(float, t.value)) for t in real]  # a told trial has a value
    pick = min if direction == "minimize" else max
    best = [pick(values[: i + 1]) for i in range(len(values))]
    steps = list(range(1, len(values) + 1))
    figure = _figure()
    axes = figure.subplots()
    axes.set_xlabel("real evaluation")
    axes.set_ylabel("value" + (" (lower is better)" if direction == "minimize" else ""))
    axes.set_title(title or "progress")
    _integer_ticks(axes.xaxis)
    if not told:
        _empty(axes, "no told evaluations yet")
        figure.tight_layout()
        return figure
    sim_points = []
    n_real = 0
    for trial in told:
        if trial.source == "real":
            n_real += 1
        else:  # after the n_real-th real evaluation
            sim_points.append((n_real + 0.5, float(cast(float, trial.value))))
    if sim_points:
        axes.plot(
            *zip(*sim_points, strict=True),
            "x",
            color="0.55",
            linestyle="none",
            label=f"simulator ({len(sim_points)})",
        )
    for role, marker in (("incumbent", "o"), ("query", ".")):
        chosen = [(i, v) for i, v, t in zip(steps, values, real, strict=True) if t.role == role]
        if chosen:
            axes.plot(*zip(*chosen, strict=True), marker, linestyle="none", label=f"real {role}")
    if steps:
        axes.step(steps, best, where="post", color="black", label="best real so far")
    for i in range(1, len(real)):
        if real[i].update != real[i - 1].update:
            axes.axvline(i + 0.5, color="0.85", linewidth=0.8, zorder=0)
    axes.set_xlim(0.5 if not sim_points or sim_points[0][0] > 0.5 else 0.0, max(n_real, 1) + 0.5)
    axes.legend(loc="best")
    figure.tight_layout()
    return figure


def plot_queries_per_update(
    table: Sequence[Mapping[str, Any]], path: str | Path, *, title: str = ""
) -> Path:
    """Stacked bars of told real and simulator queries (and failures) per policy update."""
    figure = queries_figure(table, title=title)
    figure.savefig(path, dpi=120)
    return Path(path)


def queries_figure(table: Sequence[Mapping[str, Any]], *, title: str = "") -> Any:
    """The figure of :func:`plot_queries_per_update`."""
    updates = [row["update"] for row in table]
    real = [row["real"] for row in table]
    sim = [row["sim"] for row in table]
    failed = [row["failed"] for row in table]
    figure = _figure()
    axes = figure.subplots()
    axes.set_xlabel("policy update")
    axes.set_ylabel("queries")
    axes.set_title(title or "queries per update")
    _integer_ticks(axes.xaxis)
    _integer_ticks(axes.yaxis)
    if not table:
        _empty(axes, "no queries yet")
        figure.tight_layout()
        return figure
    axes.bar(updates, real, label="real")
    axes.bar(updates, sim, bottom=real, label="sim")
    bottom = [r + s for r, s in zip(real, sim, strict=True)]
    if any(failed):
        axes.bar(updates, failed, bottom=bottom, label="failed", color="tab:red")
    axes.legend(loc="best")
    figure.tight_layout()
    return figure


def _integer_ticks(axis: Any) -> None:
    from matplotlib.ticker import MaxNLocator

    axis.set_major_locator(MaxNLocator(integer=True))


def _empty(axes: Any, text: str) -> None:
    axes.text(0.5, 0.5, text, ha="center", va="center", transform=axes.transAxes, color="0.4")
    axes.set_xlim(0, 1)
    axes.set_ylim(0, 1)
    axes.set_yticks([])


def _write_table(table: Sequence[Mapping[str, Any]], out: Path) -> list[Path]:
    csv_path, markdown_path = (out / name for name in TABLE_FILES)
    columns = ["update", "value", "real", "sim", "failed", "theta"]
    with csv_path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        for row in table:
            writer.writerow({**row, "theta": json.dumps(row["theta"])})
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for row in table:
        theta = "" if row["theta"] is None else ", ".join(f"{x:.4g}" for x in row["theta"])
        value = "" if row["value"] is None else f"{row['value']:.6g}"
        cells = [row["update"], value, row["real"], row["sim"], row["failed"], f"[{theta}]"]
        lines.append("| " + " | ".join(str(cell) for cell in cells) + " |")
    markdown_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return [csv_path, markdown_path]


def _figure() -> Any:
    try:
        from matplotlib.figure import Figure
    except ImportError as error:  # an optional dependency of the library: `simtune[report]`
        raise MissingDependencyError(
            "the study report draws its figures with matplotlib, which is not installed: "
            "pip install 'simtune[report]'"
        ) from error

    return Figure(figsize=(7, 4))
