"""The pieces the `simtune` subcommand modules share: command groups and running jobs."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import pytest

from simtune.cli.common import add_group, add_kind
from simtune.cli.jobs import FAILURES_SHOWN, run_jobs


def _handler(args: argparse.Namespace) -> int:
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tool")
    commands = parser.add_subparsers(dest="command")
    kinds = add_group(commands, "plot", "figures", dest="target")
    add_kind(kinds, "toy", _handler, help="toy figures").add_argument("--out", required=True)
    return parser


def test_a_group_stores_its_kind_and_the_kind_sets_its_handler() -> None:
    args = _parser().parse_args(["plot", "toy", "--out", "x"])
    assert (args.command, args.target, args.out, args.handler) == ("plot", "toy", "x", _handler)


def test_a_group_requires_a_kind(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        _parser().parse_args(["plot"])
    assert exit_info.value.code == 2
    assert "the following arguments are required: TARGET" in capsys.readouterr().err


def _fail_odd(job: dict[str, Any]) -> dict[str, Any]:
    if job["n"] % 2:
        raise RuntimeError(f"job {job['n']} failed")
    return {"job": job}


def test_run_jobs_prints_the_plan_runs_and_lists_the_first_failures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    count = 2 * (FAILURES_SHOWN + 3)
    jobs = [({"n": n}, tmp_path / f"{n}.json") for n in range(count)]
    args = argparse.Namespace(workers=1, no_progress=True)  # no --dask-scheduler: local
    summary = run_jobs(_fail_odd, jobs, args, "the plan")
    assert (summary.done, summary.failed) == (count // 2, count // 2)
    assert sorted(p.name for p in tmp_path.glob("*[0-9].json")) == sorted(
        f"{n}.json" for n in range(0, count, 2)
    )
    lines = capsys.readouterr().err.splitlines()
    assert lines[0] == "the plan"
    listed = [line for line in lines if line.startswith("failed: ")]
    assert len(listed) == FAILURES_SHOWN
    assert "RuntimeError: job 1 failed" in listed[0]
    assert lines[-1] == "... and 3 more failed"
