"""`simtune bench synthetic`: the within-model benchmark sweep (resumable, local or Dask)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from simtune.cli.common import add_group, add_kind
from simtune.cli.jobs import run_jobs


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the `bench` subcommand."""
    kinds = add_group(subparsers, "bench", "benchmark sweeps")
    parser = add_kind(
        kinds,
        "synthetic",
        run,
        help="within-model comparison on GP-sampled objectives (paper Fig. within-model)",
        description="One job per (method, dimension, objective, seed), one result file each, "
        "written atomically; rerun the same command to resume (finished jobs are skipped, "
        "failed ones retried).",
    )
    parser.add_argument("--out", type=Path, required=True, help="result directory")
    parser.add_argument(
        "--profile",
        choices=["quick", "paper"],
        help="quick: 10 objectives, seed 0; paper: 100 objectives, seed 0",
    )
    parser.add_argument("--dims", type=int, nargs="+", default=[4, 8, 12, 20, 32, 52])
    parser.add_argument("--functions", type=int, help="objectives per dimension (default 10)")
    parser.add_argument(
        "--methods",
        nargs="+",
        default=["gibo", "hci-gibo", "s-hci-gibo", "ars", "crbo"],
        help="gibo hci-gibo s-hci-gibo ars ei-bo crbo turbo les mpd minucb la-minucb",
    )
    parser.add_argument(
        "--conventions",
        nargs="+",
        default=["reference", "corrected"],
        help="conventions for the GIBO family (default both)",
    )
    parser.add_argument("--budget", type=int, default=200, help="real evaluations per run")
    parser.add_argument("--seeds", type=int, nargs="+", help="run seeds (default 0)")
    parser.add_argument(
        "--generator",
        choices=["published", "exact", "reference", "corrected"],
        default="published",
        metavar="{published,exact}",
        help="objective generator: 'published' (the published generator, default) or 'exact' "
        "(each objective exactly its GP sample; docs/synthetic.md)",
    )
    parser.add_argument("--objective-seed", type=int, default=0, help="seed of the objectives")
    parser.add_argument("--workers", type=int, default=1, help="local worker processes")
    parser.add_argument(
        "--dask-scheduler",
        metavar="ADDRESS",
        help="send the jobs to a Dask distributed scheduler instead",
    )
    parser.add_argument(
        "--variant",
        default="",
        help="configuration variant of corrected HCI-GIBO/S-HCI-GIBO, names joined by '+' "
        "(exact lipschitz heuristic no-halving stay step incumbent no-incumbent simulator); "
        "'published' runs every method with its published step and region sizes instead of "
        "the equal-effort tuned ones",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument(
        "--estimate",
        action="store_true",
        help="print the projected CPU-hours per method and dimension from measured per-job "
        "times (--times), and run nothing",
    )
    parser.add_argument(
        "--times",
        nargs="+",
        type=Path,
        metavar="PATH",
        help="for --estimate: result directories and/or timing tables (time.csv or time.md, "
        "as under docs/figures/synthetic; later ones override earlier ones); default: --out",
    )

    calibration = add_kind(
        kinds,
        "calibration",
        run_calibration,
        help="does the HCI commitment keep its promise? (committed steps that improve f)",
        description="Runs HCI-GIBO and S-HCI-GIBO on within-model objectives (resumable, like "
        "bench synthetic), then prints per method and dimension the committed steps, the "
        "fraction that truly improve f, the mean stated probability and the near two-point "
        "returns, and writes calibration.md and a reliability diagram (reliability.png). "
        "With --misspecified: the same on exact GP sample paths, with the optimizer told "
        "wrong hyperparameters (the grid of --rows) or none (the 'simulator' row).",
    )
    calibration.add_argument("--out", type=Path, required=True, help="result directory")
    calibration.add_argument(
        "--dims", type=int, nargs="+", help="default 8 20 52 (--misspecified: 8 20)"
    )
    calibration.add_argument(
        "--functions", type=int, help="objectives per dimension (default 5; --misspecified: 10)"
    )
    calibration.add_argument(
        "--methods", nargs="+", default=["hci-gibo", "s-hci-gibo"], help="GIBO-family methods"
    )
    calibration.add_argument(
        "--conventions", nargs="+", default=["corrected"], help="default: corrected"
    )
    calibration.add_argument(
        "--budget", type=int, help="real evaluations per run (default 200; --misspecified: 100)"
    )
    calibration.add_argument(
        "--misspecified",
        action="store_true",
        help="run the misspecification grid on exact lazily drawn GP objectives instead "
        "(simtune.experiments.misspecified; docs/synthetic.md)",
    )
    calibration.add_argument(
        "--first-function",
        type=int,
        default=0,
        help="with --misspecified: index of the first objective (default 0; e.g. 100 for "
        "objectives that no setting was chosen on)",
    )
    calibration.add_argument(
        "--rows",
        nargs="+",
        metavar="ROW",
        help="with --misspecified: the grid rows to run (default all: l0.67 l1 l1.1 l1.25 l1.5 "
        "f0.5 f2 n0.1 n10 simulator; lN: lengthscales told ×N, fN: signal variance ×N, nN: "
        "noise variance ×N, simulator: nothing told, fitted from the simulator)",
    )
    calibration.add_argument(
        "--commitment",
        nargs="+",
        metavar="RULE",
        help="with --misspecified: commitment rules to compare, passed to the optimizer as "
        "given ('default': the optimizer's default; default: only that)",
    )
    calibration.add_argument("--seeds", type=int, nargs="+", default=[0], help="run seeds")
    calibration.add_argument(
        "--variant",
        nargs="+",
        default=["default"],
        help="one or more variants to run and compare ('default' = the defaults; otherwise as "
        "for bench synthetic, e.g. heuristic lipschitz no-incumbent+best)",
    )
    calibration.add_argument("--workers", type=int, default=1, help="local worker processes")
    calibration.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    """Plan and run the sweep."""
    from simtune.experiments.synthetic import (
        PROFILES,
        canonical_job,
        jobs_with_paths,
        plan,
        run_job,
    )

    profile = PROFILES.get(args.profile or "quick")
    functions = args.functions or profile["functions"]
    seeds = args.seeds or profile["seeds"]
    jobs = plan(
        args.methods,
        args.dims,
        functions,
        seeds,
        args.budget,
        conventions=args.conventions,
        generator=args.generator,
        objective_seed=args.objective_seed,
        variant=args.variant,
    )
    if args.estimate:
        return _estimate(jobs, args)
    summary = run_jobs(
        run_job,
        jobs_with_paths(jobs, args.out),
        args,
        f"{len(jobs)} jobs -> {args.out}",
        canonical=canonical_job,
    )
    print(_summary_json(summary))
    return 1 if summary.failed else 0


def _estimate(jobs: list, args: argparse.Namespace) -> int:
    """Print the projected cost of the planned sweep (nothing runs)."""
    from simtune.experiments.metrics import markdown_table
    from simtune.experiments.synthetic import estimate, measured_times

    sources = args.times or [args.out]
    try:
        measured = measured_times(sources)
    except (FileNotFoundError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    rows = estimate(jobs, measured)
    shown = [{key: ("?" if value is None else value) for key, value in row.items()} for row in rows]
    print(f"{len(jobs)} jobs planned; per-job times from {', '.join(map(str, sources))}")
    print(markdown_table(shown, digits=2))
    known = [row for row in rows if row["CPU h"] is not None]
    total = sum(row["CPU h"] for row in known)
    missing = sum(row["jobs"] for row in rows if row["CPU h"] is None)
    print(
        f"total {total:.1f} CPU-hours for {len(jobs) - missing} jobs with a measurement "
        f"({total / max(args.workers, 1):.1f} h wall on {args.workers} worker(s))"
    )
    if missing:
        unmeasured = sorted(
            {f"{row['method']} d={row['d']}" for row in rows if row["CPU h"] is None}
        )
        print(f"no measurement for {missing} jobs: {', '.join(unmeasured)}")
    return 0


def run_calibration(args: argparse.Namespace) -> int:
    """Run (or resume) the calibration jobs, then print and write the report."""
    if args.misspecified:
        return _run_misspecified(args)
    if args.rows is not None or args.commitment is not None:
        print("error: --rows and --commitment need --misspecified", file=sys.stderr)
        return 2
    args.dims = args.dims or [8, 20, 52]
    args.functions = 5 if args.functions is None else args.functions
    args.budget = 200 if args.budget is None else args.budget
    from simtune.experiments.calibration import calibration_table, reliability
    from simtune.experiments.metrics import markdown_table
    from simtune.experiments.synthetic import (
        GIBO_FAMILY,
        canonical_job,
        jobs_with_paths,
        plan,
        run_job,
    )
    from simtune.plots.calibration import plot_reliability

    unknown = [m for m in args.methods if m not in GIBO_FAMILY]
    if unknown:
        print(f"error: calibration is for the GIBO family, not {unknown}", file=sys.stderr)
        return 2
    try:
        jobs = [
            job
            for variant in args.variant
            for job in plan(
                args.methods,
                args.dims,
                args.functions,
                args.seeds,
                args.budget,
                conventions=args.conventions,
                variant="" if variant == "default" else variant,
            )
        ]
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    pairs = jobs_with_paths(jobs, args.out)
    summary = run_jobs(
        run_job, pairs, args, f"{len(jobs)} jobs -> {args.out}", canonical=canonical_job
    )
    # Only this plan's results: the directory may hold other variants or methods.
    paths = [path for _, path in pairs if path.exists()]
    records = [json.loads(path.read_text()) for path in paths]
    if not records:
        print("error: no finished jobs to report", file=sys.stderr)
        return 1
    rows = calibration_table(records)
    table = markdown_table(rows, digits=3)
    print(table)
    grouped: dict[str, dict[str, list[dict]]] = {}
    for record in sorted(records, key=lambda r: (r["job"]["method"], r["job"]["dim"])):
        job = record["job"]
        panel = grouped.setdefault(f"{job['method']}[{job['convention']}] d={job['dim']}", {})
        panel.setdefault(job.get("variant") or "default", []).append(record)
    panels = {
        title: {variant: reliability(runs) for variant, runs in lines.items()}
        for title, lines in grouped.items()
    }
    lines = ["# Calibration of the HCI commitment", "", table, "", "## Reliability bins", ""]
    for title, per_variant in panels.items():
        for variant, bins in per_variant.items():
            text = markdown_table(bins, digits=3) if bins else "none"
            lines += [f"### {title}, {variant}", "", text, ""]
    (args.out / "calibration.md").write_text("\n".join(lines))
    plot_reliability(panels, args.out / "reliability.png")
    print(f"wrote {args.out}/calibration.md and reliability.png", file=sys.stderr)
    return 1 if summary.failed else 0


def _run_misspecified(args: argparse.Namespace) -> int:
    """`bench calibration --misspecified`: run (or resume) the misspecification grid, then print
    and write calibration.md and reliability.png."""
    from simtune.experiments.calibration import reliability
    from simtune.experiments.metrics import markdown_table
    from simtune.experiments.misspecified import (
        calibration_rows,
        jobs_with_paths,
        plan_misspecified,
        reliability_panels,
        run_misspecified,
    )
    from simtune.plots.calibration import plot_reliability

    if args.variant != ["default"] or args.conventions != ["corrected"]:
        print(
            "error: --variant and --conventions do not apply to --misspecified (it runs the "
            "corrected convention; compare commitment rules with --commitment)",
            file=sys.stderr,
        )
        return 2
    commitments = [None if rule == "default" else rule for rule in args.commitment or [None]]
    try:
        jobs = plan_misspecified(
            args.methods,
            args.dims or [8, 20],
            10 if args.functions is None else args.functions,
            100 if args.budget is None else args.budget,
            rows=args.rows,
            commitments=commitments,
            seeds=args.seeds,
            first=args.first_function,
        )
        pairs = jobs_with_paths(jobs, args.out)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    summary = run_jobs(run_misspecified, pairs, args, f"{len(pairs)} jobs -> {args.out}")
    print(
        _summary_json(summary),
        file=sys.stderr,
    )
    # Only this plan's results: the directory may hold other rows, rules or methods.
    records = [json.loads(path.read_text()) for _, path in pairs if path.exists()]
    if not records:
        print("error: no finished jobs to report", file=sys.stderr)
        return 1
    table = markdown_table(calibration_rows(records), digits=3)
    print(table)
    lines = [
        "# Calibration of the HCI commitment under hyperparameter misspecification",
        "",
        "Exact GP sample paths (simtune.experiments.misspecified); the optimizer is told the "
        "true hyperparameters times the row's factors (l: lengthscales, σ_f²: signal and gap "
        "variance, noise: noise variance), or none ('simulator': fitted from the simulator). "
        "'improve f': fraction of committed steps with f(θ + s) > f(θ) on the sample path; "
        "'mean stated': their mean stated probability.",
        "",
        table,
        "## Reliability bins",
        "",
    ]
    by_label: dict[tuple[int, str], list[dict]] = {}
    for record in records:
        by_label.setdefault((record["job"]["dim"], record["label"]), []).append(record)
    for row in calibration_rows(records):
        bins = reliability(by_label[(row["d"], row["method"])])
        text = markdown_table(bins, digits=3) if bins else "none"
        lines += [f"### {row['method']}, d={row['d']}", "", text, ""]
    (args.out / "calibration.md").write_text("\n".join(lines))
    plot_reliability(reliability_panels(records), args.out / "reliability.png", legend_each=True)
    print(f"wrote {args.out}/calibration.md and reliability.png", file=sys.stderr)
    return 1 if summary.failed else 0


def _summary_json(summary: Any) -> str:
    """The one-line JSON summary of a sweep (counts of jobs and seconds)."""
    return json.dumps(
        {
            "total": summary.total,
            "skipped": summary.skipped,
            "done": summary.done,
            "failed": summary.failed,
            "seconds": round(summary.seconds, 1),
        }
    )
