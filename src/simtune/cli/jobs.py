"""Running a planned set of the reproduction's jobs (`simtune bench`, `simtune experiment`).

Part of the paper's reproduction, not of the library: it imports the experiments layer (inside
the function, so that `simtune --help` stays fast).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from simtune.experiments.sweep import SweepSummary

FAILURES_SHOWN = 10
"""Failed jobs listed by :func:`run_jobs` (each one is also logged as it fails)."""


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
