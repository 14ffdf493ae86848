"""`simtune experiment pendulum|fancy-gym`: the paper's robot-learning experiments."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from simtune.cli.common import add_group, add_kind
from simtune.cli.jobs import run_jobs


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `experiment` subcommand."""
    kinds = add_group(subparsers, "experiment", "paper experiments")
    parser = add_kind(
        kinds,
        "pendulum",
        run,
        help="sim-to-real pendulum: HCI-GIBO vs S-HCI-GIBO on the robot, and simulator-only "
        "(plus MPD, MinUCB and LA-MinUCB on the robot)",
        description="Runs (i) HCI-GIBO on the robot ('reality'), (ii) S-HCI-GIBO on the robot "
        "with the simulator and (iii) HCI-GIBO on the simulator only, then writes the table of "
        "robot evaluations per reward level and the progress, trade-off and trajectory figures. "
        "Every evaluation is stored in DIR/studies.sqlite3; rerun to resume.",
    )
    add_arguments(parser, trials=5, budget=200)
    fancy = add_kind(
        kinds,
        "fancy-gym",
        run_fancy,
        help="fine-tuning pre-trained BBRL-PPO policies in fancy_gym (needs simtune[mujoco])",
        description="Per environment and each of 5 fixed contexts, start every method from the "
        "pre-trained BBRL-PPO policy's mean weights and give it --budget episodes of the "
        "artificial real system (simulator + GP-prior offset + noise; docs/fancy-gym.md). "
        "Methods: GIBO, HCI-GIBO, S-HCI-GIBO (simulator free), CRBO and BBRL-PPO (continued "
        "training on the fixed context). Results go to DIR/trials/ENV/*.json, evaluations of "
        "the GP methods to DIR/studies.sqlite3; rerun the same command to resume. Then "
        "`simtune plot fancy-gym DIR`.",
    )
    add_fancy_arguments(fancy)


def add_fancy_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `simtune experiment fancy-gym`."""
    from simtune.experiments.fancy_gym import (
        CONTEXTS,
        ENVS,
        HYPERPARAMETER_SOURCES,
        METHODS,
        PROFILES,
    )

    for flag, choices, metavar, what in (
        ("--envs", ENVS, "ENV", "environments"),
        ("--methods", METHODS, "METHOD", "methods"),
    ):
        parser.add_argument(
            flag,
            nargs="+",
            choices=choices,
            default=list(choices),
            metavar=metavar,
            help=f"{what} (default all: {' '.join(choices)})",
        )
    parser.add_argument(
        "--profile",
        choices=sorted(PROFILES),
        default="quick",
        help="runs per context: quick 1 (5 runs per method), paper 4 (20 runs); default quick",
    )
    parser.add_argument("--budget", type=int, default=300, help="real episodes per run (300)")
    parser.add_argument(
        "--contexts",
        type=int,
        default=len(CONTEXTS),
        help=f"use the first N of the contexts {list(CONTEXTS)} (default all)",
    )
    parser.add_argument("--out", type=Path, default=Path("results/fancy-gym"), help="output dir")
    parser.add_argument("--workers", type=int, default=1, help="parallel trials (default 1)")
    parser.add_argument("--dask-scheduler", metavar="ADDR", help="run trials on a Dask cluster")
    parser.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="ENV=PATH",
        help="use this BBRL-PPO checkpoint for ENV instead of the bundled one (repeatable)",
    )
    parser.add_argument(
        "--hyperparameters",
        choices=HYPERPARAMETER_SOURCES,
        default="fixed",
        help="fixed: the paper's hand-tuned values (default); simulator: fit them on simulator "
        "rollouts before the first real episode (GIBO, HCI-GIBO and S-HCI-GIBO only; their "
        "trials are labelled METHOD+simulator, and --methods defaults to those three)",
    )
    parser.add_argument("--no-storage", action="store_true", help="no SQLite study store")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_fancy(args: argparse.Namespace) -> int:
    """Run the trials, then write the figure and table."""
    from simtune.experiments.fancy_gym import (
        CONTEXTS,
        FITTED_METHODS,
        METHODS,
        check_hyperparameters,
        plan,
        run_job,
    )

    if args.hyperparameters != "fixed" and args.methods == list(METHODS):
        args.methods = list(FITTED_METHODS)  # the default: every method that can fit
    try:
        check_hyperparameters(args.hyperparameters, args.methods)
    except ValueError as error:
        print(f"--hyperparameters: {error}", file=sys.stderr)
        return 2

    if args.budget < 1 or not 1 <= args.contexts <= len(CONTEXTS):
        print(
            f"--budget must be >= 1 and --contexts in 1..{len(CONTEXTS)}, got {args.budget} "
            f"and {args.contexts}",
            file=sys.stderr,
        )
        return 2
    checkpoints = {}
    for entry in args.checkpoint:
        env, sep, path = entry.partition("=")
        if not sep:
            print(f"--checkpoint takes ENV=PATH, got {entry!r}", file=sys.stderr)
            return 2
        checkpoints[env] = str(Path(path).resolve())
    args.out.mkdir(parents=True, exist_ok=True)
    jobs = plan(
        args.out,
        args.envs,
        args.methods,
        profile=args.profile,
        budget=args.budget,
        contexts=CONTEXTS[: args.contexts],
        storage=not args.no_storage,
        checkpoints=checkpoints,
        hyperparameters=args.hyperparameters,
    )
    summary = run_jobs(
        run_job,
        jobs,
        args,
        f"fancy-gym: {len(jobs)} trials ({', '.join(args.envs)}; {', '.join(args.methods)}; "
        f"profile {args.profile}, {args.budget} real episodes each) -> {args.out}",
    )
    print(
        f"{summary.done} trials run, {summary.skipped} already done, {summary.failed} failed "
        f"in {summary.seconds:.0f} s",
        file=sys.stderr,
    )
    from simtune.cli.plot import report_fancy_gym

    report_fancy_gym([args.out], args.out)
    return 1 if summary.failed else 0


def add_arguments(
    parser: argparse.ArgumentParser,
    *,
    trials: int,
    budget: int,
    settings: tuple[str, ...] | None = None,
) -> None:
    """Options shared with `simtune demo` (`settings`: the default settings, all if None)."""
    from simtune.experiments.pendulum import CONFIGS, DEFAULT_CONFIG, SETTINGS

    parser.add_argument(
        "--settings",
        nargs="+",
        choices=SETTINGS,
        default=list(settings or SETTINGS),
        help="settings to run (default %(default)s)",
    )

    parser.add_argument(
        "--out",
        type=Path,
        default=Path("results/pendulum"),
        help="output directory (default %(default)s)",
    )
    parser.add_argument("--trials", type=int, default=trials, help=f"trials per setting ({trials})")
    parser.add_argument(
        "--first-trial",
        type=int,
        default=0,
        help="index of the first trial (default 0; e.g. 5 for trials that no setting was "
        "chosen on: trial k's seeds are the same in every directory)",
    )
    parser.add_argument(
        "--budget", type=int, default=budget, help=f"robot evaluations per trial ({budget})"
    )
    parser.add_argument(
        "--config",
        choices=sorted(CONFIGS),
        default=DEFAULT_CONFIG,
        help="named hyperparameter configuration: 'paper' (the paper's values and DMP) or "
        "'tuned' (the paper's values with the published DMP and l = 0.3; default), 'tuned-mean' "
        "('tuned' with the prior mean at the first robot cost instead of 0), "
        "'simulator' / 'paper-simulator' (nothing hand-tuned: hyperparameters fitted from the "
        "simulator, published / normalized DMP)",
    )
    parser.add_argument("--convention", choices=["corrected", "reference"], default="corrected")
    parser.add_argument("--workers", type=int, default=2, help="parallel trials (default 2)")
    parser.add_argument(
        "--no-storage", action="store_true", help="do not write the SQLite study store"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Run the trials, then report."""
    from simtune.experiments.pendulum import plan_trials, run_trial

    args.out.mkdir(parents=True, exist_ok=True)
    jobs = plan_trials(
        args.out,
        args.trials,
        args.budget,
        config=args.config,
        convention=args.convention,
        storage=not args.no_storage,
        settings=args.settings,
        first_trial=args.first_trial,
    )
    summary = run_jobs(
        run_trial,
        jobs,
        args,
        f"pendulum: {len(jobs)} trials ({args.trials} per setting, {args.budget} robot "
        f"evaluations each, config {args.config!r}, {args.convention}) -> {args.out}",
    )
    report(args.out, [path for _, path in jobs])
    return 1 if summary.failed else 0


def report(out: Path, paths: list[Path]) -> dict[str, Any]:
    """Print the table next to the paper's, write it and the figures; return the table rows."""
    from simtune.experiments.metrics import markdown_table, write_table
    from simtune.experiments.pendulum import LEVELS, PAPER_TABLE, commitment_table, reward_table
    from simtune.plots.pendulum import plot_progress, plot_trade_off, plot_trajectories

    records = [json.loads(p.read_text()) for p in paths if p.exists()]
    if not records:
        print("no finished trials to report", file=sys.stderr)
        return {}
    rows = reward_table(records)
    level_rows = [r for r in rows if r["setting"] != "hci-sim"]
    comparison = []
    for row in level_rows:
        comparison.append(
            {"": f"{row['setting']} (simtune)", **{f"{lv:.1f}": row[f"{lv:.1f}"] for lv in LEVELS}}
        )
        if row["setting"] in PAPER_TABLE:
            comparison.append(
                {
                    "": f"{row['setting']} (paper)",
                    **{
                        f"{lv:.1f}": int(v)
                        for lv, v in zip(LEVELS, PAPER_TABLE[row["setting"]], strict=True)
                    },
                }
            )
    write_table(level_rows, out / "table.csv", out / "table.md")
    print(
        "Mean robot evaluations to reach each reward level "
        "(a trial that never reaches a level counts as its budget):"
    )
    print(markdown_table(comparison, digits=1))
    for row in level_rows:
        reached = ", ".join(f"{lv:.1f}: {row[f'reached {lv:.1f}']}" for lv in LEVELS)
        print(f"  {row['setting']} trials reaching each level: {reached}")
    for row in rows:
        if row["setting"] == "hci-sim":
            print(
                f"  simulator-only policy on the robot: reward level "
                f"{row['final level on reality']:.3f} ± {row['std']:.3f} "
                f"({row['trials']} trial{'s' if row['trials'] != 1 else ''})"
            )
    commitment = commitment_table(records)
    if commitment:
        write_table(commitment, out / "commitment.csv", out / "commitment.md")
        print("Committed steps that raised the robot's expected reward level:")
        print(markdown_table(commitment, digits=3))
    figures = plot_progress(records, out / "progress")
    shci = [r for r in records if r["job"]["setting"] == "shci-real"]
    if shci:
        figures += plot_trade_off(records, out / "trade_off")
        figures += plot_trajectories(shci[0], out / "trajectory")
    print("wrote " + ", ".join(str(f) for f in [out / "table.md", *figures]), file=sys.stderr)
    return {"rows": rows}
