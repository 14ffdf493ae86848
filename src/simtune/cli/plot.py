"""`simtune plot synthetic|fancy-gym DIR [DIR ...]`: figures and tables of sweeps."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from simtune.cli.common import add_group, add_kind


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `plot` subcommand."""
    kinds = add_group(subparsers, "plot", "figures and tables from results")
    parser = add_kind(
        kinds,
        "synthetic",
        run,
        help="within-model figure (2x3 panels), SA table and timing table (CSV, Markdown)",
        description=(
            "Read the result files of one or more `simtune bench synthetic` sweeps and write "
            "within_model.png/.pdf, table.csv/.md (mean SA after 50/100/200 real evaluations, "
            "mean evaluations to SA 0.5/0.7/0.9) and time.csv/.md (seconds per job)."
        ),
    )
    _add_directories(parser, "result directory of `simtune bench synthetic`")
    parser.add_argument(
        "--common-objectives",
        action="store_true",
        help=(
            "compare only the objectives every method has finished at each dimension "
            "(for partial sweeps of expensive methods)"
        ),
    )
    fancy = add_kind(
        kinds,
        "fancy-gym",
        run_fancy_gym,
        help="fine-tuning figure (one panel per environment) and table after 25/100/300 episodes",
        description=(
            "Read the trials of `simtune experiment fancy-gym` and write fine_tuning.png/.pdf "
            "(improvement of the noiseless real normalized return over the start vs real "
            "episodes, mean ± std over runs) and table.csv/.md (the same after 25/100/300 "
            "episodes, and seconds per run)."
        ),
    )
    _add_directories(fancy, "output directory of `simtune experiment fancy-gym`")


def _add_directories(parser: argparse.ArgumentParser, what: str) -> None:
    """The input directories (`what`, several are merged) and --out of a `plot` kind."""
    parser.add_argument(
        "directories",
        type=Path,
        nargs="+",
        metavar="DIRECTORY",
        help=f"{what} (several are merged)",
    )
    parser.add_argument("--out", type=Path, help="output directory (default: the first DIRECTORY)")


def run_fancy_gym(args: argparse.Namespace) -> int:
    """`simtune plot fancy-gym`."""
    for directory in args.directories:
        if not directory.is_dir():
            print(f"no such result directory: {directory}", file=sys.stderr)
            return 1
    return 0 if report_fancy_gym(args.directories, args.out or args.directories[0]) else 1


def report_fancy_gym(directories: list[Path], out: Path) -> bool:
    """Write the fancy_gym figure and table from the trials under `directories`; print it."""
    from simtune.experiments.fancy_gym import improvement_curves, summary_table
    from simtune.experiments.metrics import load_records, markdown_table, write_table
    from simtune.plots.fancy_gym import plot_fine_tuning

    records = []
    for directory in directories:
        records.extend(load_records(directory / "trials"))
    if not records:
        print(f"no finished trials under {', '.join(map(str, directories))}", file=sys.stderr)
        return False
    out.mkdir(parents=True, exist_ok=True)
    rows = summary_table(records)
    write_table(rows, out / "table.csv", out / "table.md")
    files = plot_fine_tuning(improvement_curves(records), out / "fine_tuning")
    print("Improvement of the noiseless real normalized return over the start (mean ± std):")
    print(markdown_table(rows, digits=1))
    written = [*files, out / "table.csv", out / "table.md"]
    print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return True


def run(args: argparse.Namespace) -> int:
    """Load the records, write the figure and the tables, print the Markdown table."""
    from simtune.experiments.metrics import load_records, markdown_table, write_table
    from simtune.experiments.synthetic import (
        common_objectives,
        solution_accuracy_curves,
        summary_table,
        timing_table,
    )
    from simtune.plots.synthetic import plot_within_model

    records = []
    for directory in args.directories:
        if not directory.is_dir():
            print(f"no such result directory: {directory}", file=sys.stderr)
            return 1
        records.extend(load_records(directory))
    if not records:
        names = ", ".join(str(d) for d in args.directories)
        print(f"no result files under {names}", file=sys.stderr)
        return 1
    if args.common_objectives:
        records = common_objectives(records)
    out = args.out or args.directories[0]
    out.mkdir(parents=True, exist_ok=True)
    curves = solution_accuracy_curves(records)
    rows = summary_table(curves)
    write_table(rows, out / "table.csv", out / "table.md")
    write_table(timing_table(records), out / "time.csv", out / "time.md")
    files = plot_within_model(curves, out / "within_model")
    print(markdown_table(rows))
    written = [*files, *(out / n for n in ("table.csv", "table.md", "time.csv", "time.md"))]
    print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr)
    return 0
