"""Tune ARS's step size α and exploration noise ν per dimension on a wide grid (ARS only).

The benchmark's settings come from the equal-effort protocol of benchmarks/tune_methods.py,
which gives every method the same four settings. This script is the wider search for ARS
alone (25 settings, the first tuning of issue 13), kept to measure what more tuning effort
would give ARS (docs/synthetic.md, "Equal tuning effort").

The within-model benchmark runs objectives 0..9 of objective seed 0 (the quick profile). This
script tunes on objectives of objective seed 1 instead (the same generator, other draws), so
the benchmark's objectives never inform the choice. For every dimension, every (ν factor, α)
of the grid runs on `--functions` held-out objectives for `--budget` real evaluations:

    ν = factor · l(d)    (l(d) = the generator's lengthscale scale, `mean_lengthscale(d)`)
    score = mean over objectives of (SA@50 + SA@100 + SA@200) / 3

and the best-scoring pair per dimension is printed (ties: the smaller α, then the smaller
factor), with the tuning effort (configurations x objectives x evaluations per dimension).

Usage (in-process; ARS takes about 0.05 s per run):

    python benchmarks/tune_ars.py [--dims 4 8 12 20 32 52] [--functions 10] [--budget 200]
"""

from __future__ import annotations

import argparse
import itertools
import time

import numpy as np

from simtune.experiments.metrics import markdown_table, running_best

FACTORS = (0.1, 0.2, 0.4, 0.8, 1.6)
STEPS = (0.01, 0.02, 0.05, 0.1, 0.2)
HELD_OUT_SEED = 1
AT = (50, 100, 200)


def sa_curve(dim: int, index: int, factor: float, step: float, budget: int) -> np.ndarray:
    """SA after 0..budget real evaluations of one ARS run on held-out objective `index`."""
    from simtune.experiments.trials import execute_trial
    from simtune.optimizers import ARS
    from simtune.tasks.registry import make_task
    from simtune.tasks.synthetic import mean_lengthscale

    task = make_task("synthetic", dim=dim, index=index, seed=0, objective_seed=HELD_OUT_SEED)
    config = ARS.Config(nu=factor * mean_lengthscale(dim), step_size=step, seed=0, bounds=None)
    trial = execute_trial(task, "ars", config, budget=budget)
    values = [task.score(theta) for theta in trial.guesses]
    return running_best(values) / task.objective.f_max


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--dims", type=int, nargs="+", default=[4, 8, 12, 20, 32, 52])
    parser.add_argument("--functions", type=int, default=10)
    parser.add_argument("--budget", type=int, default=200)
    args = parser.parse_args()
    at = [k for k in AT if k <= args.budget] or [args.budget]  # a budget below 50: its end
    rows, chosen = [], {}
    start = time.perf_counter()
    for dim in args.dims:
        scores = {}
        for factor, step in itertools.product(FACTORS, STEPS):
            curves = np.stack(
                [sa_curve(dim, i, factor, step, args.budget) for i in range(args.functions)]
            )
            score = float(np.mean([curves[:, k].mean() for k in at]))
            scores[(factor, step)] = score
            rows.append(
                {
                    "d": dim,
                    "ν / l(d)": factor,
                    "α": step,
                    **{f"SA@{k}": round(float(curves[:, k].mean()), 3) for k in at},
                    "score": round(score, 4),
                }
            )
        best = max(scores.values())
        chosen[dim] = min(
            (key for key, value in scores.items() if value == best), key=lambda k: (k[1], k[0])
        )
        default = scores.get((0.2, 0.02))
        factor, step = chosen[dim]
        if factor in (FACTORS[0], FACTORS[-1]) or step in (STEPS[0], STEPS[-1]):
            print(f"d={dim}: the best setting lies on the edge of the grid; widen it", flush=True)
        print(
            f"d={dim}: best ν/l(d)={chosen[dim][0]}, α={chosen[dim][1]} (score {best:.4f}; "
            f"the earlier setting 0.2, 0.02: {default:.4f})",
            flush=True,
        )
    seconds = time.perf_counter() - start
    print()
    print(markdown_table(rows))
    print()
    runs = len(FACTORS) * len(STEPS) * args.functions
    print(
        f"tuning effort per dimension: {len(FACTORS) * len(STEPS)} configurations x "
        f"{args.functions} held-out objectives (objective seed {HELD_OUT_SEED}) x "
        f"{args.budget} evaluations = {runs} runs; {seconds:.1f} s in all"
    )
    print("best (ν / l(d), α) per dimension = {")
    for dim, (factor, step) in chosen.items():
        print(f"    {dim}: ({factor}, {step}),")
    print("}")


if __name__ == "__main__":
    main()
