"""What the subcommand modules share: commands with kinds, and running a planned set of jobs.

A command group (`simtune bench`, `plot`, `pretrain`, `experiment`, `figures`, `study`) is a
command whose first argument picks one of its kinds; each kind has its own options and handler.
Like the subcommand modules, this module imports the experiments layer only inside the function
that needs it, so `simtune --help` stays fast.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from simtune.experiments.sweep import SweepSummary

Handler = Callable[[argparse.Namespace], int]

FAILURES_SHOWN = 10
"""Failed jobs listed by :func:`run_jobs` (each one is also logged as it fails)."""


def add_group(
    subparsers: argparse._SubParsersAction,
    name: str,
    help: str,
    *,
    description: str | None = None,
    dest: str = "kind",
) -> argparse._SubParsersAction:
    """Add the command `name` whose kinds are chosen by its first argument; return their parsers.

    The chosen kind is stored as `args.<dest>` and shown as `DEST` in the usage; it is required.
    """
    command = subparsers.add_parser(name, help=help, description=description)
    return command.add_subparsers(dest=dest, metavar=dest.upper(), required=True)


def add_kind(
    kinds: argparse._SubParsersAction,
    name: str,
    handler: Handler,
    *,
    help: str,
    description: str | None = None,
    parents: Sequence[argparse.ArgumentParser] = (),
) -> argparse.ArgumentParser:
    """Add the kind `name` of a group (:func:`add_group`), run by `handler(args)`.

    Returns:
        The kind's parser, for its options.
    """
    parser = kinds.add_parser(name, help=help, description=description, parents=list(parents))
    parser.set_defaults(handler=handler)
    return parser


def run_jobs(
    runner: Callable[[dict[str, Any]], dict[str, Any]],
    jobs: Iterable[tuple[dict[str, Any], Path]],
    args: argparse.Namespace,
    plan: str,
    *,
    canonical: Callable[[Mapping[str, Any]], Mapping[str, Any]] | None = None,
) -> SweepSummary:
    """Print `plan` and run the unfinished jobs with the command's options, then list failures.

    The options are `--workers`, `--no-progress` and, where the command has it,
    `--dask-scheduler`; `canonical` is passed on to
    :func:`simtune.experiments.sweep.run_sweep`. `plan` and the first :data:`FAILURES_SHOWN`
    failures go to stderr.

    Returns:
        The sweep's summary (the caller reports it and sets the exit status).
    """
    from simtune.experiments.sweep import run_sweep

    print(plan, file=sys.stderr)
    summary = run_sweep(
        runner,
        jobs,
        workers=args.workers,
        dask_scheduler=getattr(args, "dask_scheduler", None),
        progress=not args.no_progress,
        canonical=canonical,
    )
    for failure in summary.failures[:FAILURES_SHOWN]:
        print(f"failed: {failure}", file=sys.stderr)
    if summary.failed > FAILURES_SHOWN:
        print(f"... and {summary.failed - FAILURES_SHOWN} more failed", file=sys.stderr)
    return summary
