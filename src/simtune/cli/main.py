"""`simtune` command: one subcommand module per area, each with a `register(subparsers)`.

Subcommand modules import their heavy dependencies inside the handlers, so `simtune --help`
stays fast.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

from simtune import __version__

#: The library's commands (docs/architecture.md, "Library and reproduction").
LIBRARY_COMMANDS = ("simtune.cli.study",)
#: The paper's reproduction: registered when its layers (tasks, experiments, plots) are
#: importable, so the library's `simtune study` works without them.
REPRODUCTION_COMMANDS = (
    "simtune.cli.demo",
    "simtune.cli.experiment",
    "simtune.cli.pretrain",
    "simtune.cli.bench",
    "simtune.cli.plot",
    "simtune.cli.figures",
)
SUBCOMMAND_MODULES = (REPRODUCTION_COMMANDS[0], *LIBRARY_COMMANDS, *REPRODUCTION_COMMANDS[1:])


def _reproduction_installed() -> bool:
    from importlib.util import find_spec

    try:
        return all(
            find_spec(name) is not None
            for name in ("simtune.tasks", "simtune.experiments", "simtune.plots")
        )
    except ImportError:
        return False


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser."""
    parser = argparse.ArgumentParser(
        prog="simtune",
        description=(
            "Tune robot policies with few real trials, using a simulator as a second source "
            "(GIBO, HCI-GIBO, S-HCI-GIBO)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"simtune {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    reproduction = _reproduction_installed()
    for name in SUBCOMMAND_MODULES:
        if name in LIBRARY_COMMANDS or reproduction:
            importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the `simtune` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2),
        format="%(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "handler", None):
        parser.print_help()
        return 2
    try:
        return int(args.handler(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
