"""`simtune figures`: regenerate the paper's figures (currently the toy examples)."""

from __future__ import annotations

import argparse
from pathlib import Path

from simtune.cli.common import add_group, add_kind

FORMATS = ("png", "pdf")


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `figures` subcommand and its `toy` target."""
    targets = add_group(
        subparsers,
        "figures",
        "regenerate the paper's figures",
        description="Regenerate the paper's figures from the library (no stored results needed).",
        dest="target",
    )
    toy = add_kind(
        targets,
        "toy",
        run_toy,
        help="the three toy figures: improvement-confidence regions, multi-fidelity queries, "
        "a 1-D S-HCI-GIBO run",
        description="Compute the paper's toy examples and write each figure as PNG and/or PDF.",
    )
    toy.add_argument("--out", required=True, type=Path, help="output directory")
    toy.add_argument(
        "--format",
        nargs="+",
        choices=FORMATS,
        default=list(FORMATS),
        dest="formats",
        help="file formats (default: png pdf)",
    )


def run_toy(args: argparse.Namespace) -> int:
    """Write the toy figures to `args.out`."""
    from simtune.plots.toy import write_toy_figures

    for path in write_toy_figures(args.out, args.formats):
        print(f"wrote {path}")
    return 0
