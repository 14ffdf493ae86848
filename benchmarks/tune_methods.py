"""Tune every method with the same effort on held-out objectives (issue 13, equal effort).

Every method with a step or search-region setting gets the same four settings, the published
ones times 0.5, 1, 2 and 4 (`simtune.experiments.synthetic.tuned_keywords` says which
settings each scale moves), on the same held-out objectives: objective seed 1 (the benchmark
runs seed 0), `--functions` objectives at each of `--dims`, `--budget` real evaluations, the
corrected convention for the GIBO family. Score of a setting at a dimension:

    score = mean over the objectives of (SA@50 + SA@100 + SA@200) / 3

(the score of benchmarks/tune_ars.py). The best scale per method and dimension is printed as
`TUNED` for `simtune.experiments.synthetic` (ties: the published scale 1, then the smaller
scale), with the effort (settings x objectives x evaluations per dimension, the same for every
method) and the CPU time each method took. EI-BO and LES have no such setting and are left out.

Runs are cached under `--out` (one JSON per run), so an interrupted sweep resumes.

Usage:

    python benchmarks/tune_methods.py --out DIR [--methods ...] [--dims 8 20 52]
        [--functions 3] [--budget 200] [--workers 2]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from simtune.experiments.metrics import markdown_table, running_best
from simtune.experiments.synthetic import TUNING_SCALES

HELD_OUT_SEED = 1
AT = (50, 100, 200)
METHODS = ("ars", "gibo", "hci-gibo", "s-hci-gibo", "crbo", "turbo", "mpd", "minucb", "la-minucb")


def run(method: str, dim: int, index: int, scale: float, budget: int) -> dict:
    """One run on held-out objective `index`: SA after 0..budget real evaluations, CPU s.

    The run is the benchmark's own job (`run_job`), on objective seed 1 at tuning scale `scale`.
    """
    from dataclasses import asdict

    from simtune.experiments.synthetic import GIBO_FAMILY, Job, run_job

    start = time.process_time()
    convention = "corrected" if method in GIBO_FAMILY else None
    job = Job(method, convention, dim, index, 0, budget, objective_seed=HELD_OUT_SEED, scale=scale)
    record = run_job(asdict(job))
    curve = running_best(record["values"]) / record["f_max"]
    return {
        "method": method,
        "d": dim,
        "index": index,
        "scale": scale,
        "sa": curve.tolist(),
        "cpu_s": time.process_time() - start,
    }


def plot_scores(rows: list[dict], chosen: dict, dims: list[int], path: Path) -> None:
    """One panel per dimension: the held-out score of every method against the scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(dims), figsize=(4.2 * len(dims), 3.6), squeeze=False)
    for ax, dim in zip(axes[0], dims, strict=True):
        for method in chosen:
            points = [
                (r["scale"], r["score"]) for r in rows if r["method"] == method and r["d"] == dim
            ]
            if not points:
                continue
            x, y = zip(*points, strict=True)
            (line,) = ax.plot(x, y, marker="o", label=method)
            if dim in chosen[method]:
                best = chosen[method][dim]
                ax.plot([best], [dict(points)[best]], marker="*", ms=14, color=line.get_color())
        ax.set_xscale("log", base=2)
        ax.set_xticks(TUNING_SCALES, [f"{s:g}" for s in TUNING_SCALES])
        ax.axvline(1.0, color="0.7", lw=0.8, zorder=0)
        ax.set_title(f"d = {dim}")
        ax.set_xlabel("scale of the published step and region sizes")
    axes[0][0].set_ylabel("held-out score (mean of SA@50, @100, @200)")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.suptitle("Equal-effort tuning: 4 settings x held-out objectives per method (star: chosen)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="cache directory of the runs")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    parser.add_argument("--dims", type=int, nargs="+", default=[8, 20, 52])
    parser.add_argument("--functions", type=int, default=3)
    parser.add_argument("--budget", type=int, default=200)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--plot", type=Path, help="write the score per scale here (png or pdf)")
    parser.add_argument("--table", type=Path, help="write the score table here (markdown)")
    args = parser.parse_args()
    if args.functions < 1 or args.budget < 1:
        parser.error("--functions and --budget must be at least 1")
    args.out.mkdir(parents=True, exist_ok=True)
    at = [k for k in AT if k <= args.budget] or [args.budget]

    def path(method: str, dim: int, index: int, scale: float) -> Path:
        return args.out / f"{method}-d{dim:02d}-f{index:02d}-x{scale:g}-b{args.budget}.json"

    # Dimension-major, cheap methods first: partial results are useful early.
    todo = [
        (m, d, i, s)
        for d in args.dims
        for m in args.methods
        for s in TUNING_SCALES
        for i in range(args.functions)
        if not path(m, d, i, s).exists()
    ]
    total = len(args.methods) * len(args.dims) * len(TUNING_SCALES) * args.functions
    print(f"{total - len(todo)} of {total} runs cached; running {len(todo)}", flush=True)
    started = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = {pool.submit(run, *key, args.budget): key for key in todo}
        for done, future in enumerate(as_completed(futures), 1):
            key = futures[future]
            try:
                record = future.result()
            except Exception as error:  # reported, the sweep goes on
                print(f"FAILED {key}: {type(error).__name__}: {error}", flush=True)
                continue
            path(*key).write_text(json.dumps(record))
            wall = time.perf_counter() - started
            print(
                f"[{done}/{len(todo)}] {key[0]} d={key[1]} f{key[2]} x{key[3]:g}: "
                f"SA@{at[-1]} {record['sa'][at[-1]]:.3f}, {record['cpu_s']:.1f} CPU s "
                f"({wall:.0f} s wall)",
                flush=True,
            )

    rows, chosen, cpu = [], {}, {}
    for method in args.methods:
        chosen[method] = {}
        for dim in args.dims:
            scores = {}
            for scale in TUNING_SCALES:
                files = [path(method, dim, i, scale) for i in range(args.functions)]
                if not all(f.exists() for f in files):
                    continue
                records = [json.loads(f.read_text()) for f in files]
                curves = np.array([r["sa"] for r in records])
                cpu[method] = cpu.get(method, 0.0) + sum(r["cpu_s"] for r in records)
                scores[scale] = float(np.mean([curves[:, k].mean() for k in at]))
                rows.append(
                    {
                        "method": method,
                        "d": dim,
                        "scale": scale,
                        **{f"SA@{k}": round(float(curves[:, k].mean()), 3) for k in at},
                        "score": round(scores[scale], 4),
                    }
                )
            if len(scores) < len(TUNING_SCALES):
                print(f"{method} d={dim}: runs missing; not chosen", flush=True)
                continue
            best = max(scores.values())
            chosen[method][dim] = min(
                (s for s, v in scores.items() if v == best), key=lambda s: (s != 1.0, s)
            )
    print()
    print(markdown_table(rows))
    print()
    if args.table is not None:
        args.table.write_text(markdown_table(rows) + "\n")
    if args.plot is not None and rows:
        plot_scores(rows, chosen, args.dims, args.plot)
    runs = len(TUNING_SCALES) * args.functions
    print(
        f"tuning effort per method and dimension: {len(TUNING_SCALES)} settings x "
        f"{args.functions} held-out objectives (objective seed {HELD_OUT_SEED}) x "
        f"{args.budget} evaluations = {runs} runs; dimensions {args.dims}"
    )
    print(f"wall time of this invocation: {time.perf_counter() - started:.0f} s")
    print(markdown_table([{"method": m, "CPU s": round(s, 1)} for m, s in cpu.items()]))
    print("TUNED = {")
    for method, per_dim in chosen.items():
        print(f"    {method!r}: {per_dim},")
    print("}")


if __name__ == "__main__":
    main()
