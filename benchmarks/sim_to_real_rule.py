"""S-HCI-GIBO's SimToReal rules at high d (issue 30): the absolute β against the price rule.

Objectives: the exact-GP generator of `simtune bench calibration --misspecified`
(:class:`simtune.experiments.misspecified.MisspecifiedProblem`, written independently of the
synthetic benchmark's generator): f an SE-ARD GP sample path (σ_f² = 1), the simulator f plus an
independent GP gap of variance 0.2, noise sd 0.1 on both, x0 the centre of [0, 1]^d. Every
method is told the true hyperparameters (the generator's `told` row at factor 1). Variants:

    hci         HCI-GIBO (no simulator)
    beta=B      S-HCI-GIBO with the absolute threshold β = B (the library's default is 1)
    price=C     S-HCI-GIBO with the price rule, sim_price = C

Measure: the latent gain f(θ*) − f(x0) after k robot evaluations, in units of σ_f. (A lazily
drawn path depends on the questions asked, so two methods on one objective index see equally
distributed but different paths: no common optimum exists for a solution accuracy, and the
benchmark's "best point seen" saturates at 1 by 50 evaluations.) Also the simulator queries,
why each update's simulator queries ended (`UpdateRecord.stops`) and the optimizer's seconds.

Runs are cached under `--out` (one JSON per run), so an interrupted sweep resumes.

Usage:

    python benchmarks/sim_to_real_rule.py --out DIR [--dims 52] [--functions 400 401]
        [--variants hci beta=1 price=0.1] [--budget 50] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

AT = (10, 25, 50)


def run(spec: tuple[str, int, int, int, str]) -> dict[str, Any]:
    """One run (top-level, for the process pool): (variant, d, objective, budget, out)."""
    from simtune.experiments.misspecified import (
        MisspecifiedProblem,
        misspecified_config,
        normalize_job,
    )
    from simtune.optimizers import make_optimizer

    variant, dim, index, budget, out = spec
    path = Path(out) / f"{variant}-d{dim}-f{index}.json"
    if path.exists():
        return json.loads(path.read_text())
    method = "hci-gibo" if variant == "hci" else "s-hci-gibo"
    job = normalize_job({"method": method, "dim": dim, "index": index, "seed": 0, "budget": budget})
    problem = MisspecifiedProblem(dim, index, job["noise_sd"], job["gap_variance"], run=0)
    config = misspecified_config(job, problem)
    kind, _, value = variant.partition("=")
    if kind == "beta":
        config = dataclasses.replace(config, beta=float(value))
    elif kind == "price":
        config = dataclasses.replace(config, beta=None, sim_price=float(value))
    elif variant != "hci":
        raise ValueError(f"unknown variant {variant!r} (hci, beta=B, price=C)")
    optimizer = make_optimizer(method, x0=problem.x0, **config.arguments())
    values, sims, n_real, n_sim, seconds = [problem.score(problem.x0)], [], 0, 0, 0.0
    start = time.perf_counter()
    while n_real < budget:
        tick = time.perf_counter()
        query = optimizer.ask()
        seconds += time.perf_counter() - tick
        value = problem.real(query.theta) if query.source == "real" else problem.sim(query.theta)
        tick = time.perf_counter()
        optimizer.tell(query, value)
        seconds += time.perf_counter() - tick
        if query.source == "real":
            n_real += 1
            values.append(problem.score(optimizer.theta))
            sims.append(n_sim)
        else:
            n_sim += 1
    stops = Counter(v for u in optimizer.updates for v in getattr(u, "stops", {}).values())
    record = {
        "variant": variant,
        "dim": dim,
        "index": index,
        "budget": budget,
        "values": values,
        "n_sim": sims,
        "stops": dict(stops),
        "updates": len(optimizer.updates),
        "optimizer_seconds": seconds,
        "wall_seconds": time.perf_counter() - start,
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record))
    return record


def table(records: list[dict[str, Any]]) -> str:
    """Mean gains after AT robot evaluations, per (d, variant)."""
    groups: dict[tuple[int, str], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["dim"], record["variant"]), []).append(record)
    lines = [
        "| d | variant | runs | " + " | ".join(f"gain @{k}" for k in AT) + " | simulator "
        "queries per run | simulator stops | optimizer s/run |",
        "|---|---|---|" + "---|" * len(AT) + "---|---|---|",
    ]
    for (dim, variant), runs in sorted(groups.items()):
        gains = [
            np.mean([r["values"][min(k, len(r["values"]) - 1)] - r["values"][0] for r in runs])
            for k in AT
        ]
        stops: Counter[str] = Counter()
        for r in runs:
            stops.update(r["stops"])
        lines.append(
            f"| {dim} | {variant} | {len(runs)} | "
            + " | ".join(f"{g:.3f}" for g in gains)
            + f" | {[r['n_sim'][-1] if r['n_sim'] else 0 for r in runs]} | "
            + (", ".join(f"{k} {n}" for k, n in sorted(stops.items())) or "-")
            + f" | {np.mean([r['optimizer_seconds'] for r in runs]):.0f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run (or load) every (variant, d, objective) and print the table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, required=True, help="cache directory")
    parser.add_argument("--dims", type=int, nargs="+", default=[52])
    parser.add_argument("--functions", type=int, nargs="+", default=[400, 401])
    parser.add_argument("--variants", nargs="+", default=["hci", "beta=1", "price=0.1"])
    parser.add_argument("--budget", type=int, default=50, help="robot evaluations per run")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    if args.budget < 1:
        parser.error("--budget must be at least 1")
    specs = [
        (variant, dim, index, args.budget, str(args.out))
        for dim in args.dims
        for index in args.functions
        for variant in args.variants
    ]
    with ProcessPoolExecutor(max(1, args.workers)) as pool:
        records = list(pool.map(run, specs))
    print(table(records))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
