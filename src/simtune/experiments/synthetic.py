"""Within-model benchmark (paper Section "Synthetic experiments"; docs/synthetic-results.md).

One job = (method, convention, dimension, objective index, seed): build the objective, run the
method with the configuration below for `budget` real evaluations, and record after every real
evaluation the noiseless f at the method's current guess θ*. Solution accuracy is the running
best of those values divided by f_max (the best iterate so far, docs/deviations.md Y5 and the
bookkeeping note below it; simulator queries are not on the x axis). Result files:
`<out>/<label>/d<dd>/f<iii>-s<seed>.json` (the generator is not part of the path). Records written
before the generator's rename have a job field "mode" ("reference"/"corrected") instead of
"generator" ("published"/"exact"); :func:`canonical_job` reads both, and the readers below use it.

Method configurations (the published ones, docs/deviations.md S7), with the true generating
hyperparameters, and the step and region sizes scaled per method and dimension by the
equal-effort tuning (:data:`TUNED`, :func:`tuned_keywords`; scale 1 = the values below) except
in the reference convention and the "published" variant:
    GIBO / HCI-GIBO   η 0.25, δ 0.2, window 5·d, α 0.95; reference: no bounds (f is defined on
                      ℝ^d); corrected: bounds [0, 1]^d and (HCI-GIBO, S-HCI-GIBO) the
                      calibrated commitment's defaults: exact rule, step control, no θ*
                      evaluation at every update (docs/deviations.md H6-H10); `Job.variant`
                      selects the measured alternatives (:data:`VARIANTS`)
    S-HCI-GIBO        + true gap lengthscales, gap variance 0.2; reference: queries in [0, 1]^d
                      with θ* unclipped, all data kept, SimToReal β/d with β = 1; corrected:
                      bounds [0, 1]^d, local box, window 5·d
                      per source, marginal gain ≥ β with β = 1/d (the same numerical threshold)
    ARS               ν = 0.2·l(d), step α = 0.02, 1 + ⌊d/8⌋ directions
    EI-BO, CRBO (γ 0.6), TuRBO-1 (initial length 0.8), LES   on [0, 1]^d
    MPD, MinUCB, LA-MinUCB   GIBO's loop (δ 0.2, window 5·d, d queries, θ* evaluated every
                      update) on [0, 1]^d with each paper's defaults (MPD: threshold 0.65, walk
                      step 0.01; MinUCB/LA-MinUCB: β 1)
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from simtune.hci import CONVENTIONS
from simtune.optimizers.base import OptimizerConfig

#: The tuning scale of each method per dimension, chosen by `python benchmarks/tune_methods.py`
#: with the same effort for every method (the equal-effort protocol: 4 settings x 3 held-out
#: objectives of objective seed 1, which the benchmark (seed 0) never runs, x 200 evaluations
#: at d = 8, 20, 52; docs/synthetic.md, "Equal tuning effort"). Other dimensions take the
#: nearest tuned one; a method not listed runs its published settings (scale 1).
TUNED: dict[str, dict[int, float]] = {
    "ars": {8: 4.0, 20: 2.0, 52: 2.0},
    "gibo": {8: 2.0, 20: 2.0, 52: 4.0},
    "hci-gibo": {8: 0.5, 20: 1.0, 52: 1.0},
    "s-hci-gibo": {8: 1.0, 20: 1.0, 52: 0.5},
    "crbo": {8: 2.0, 20: 4.0, 52: 0.5},
    "turbo": {8: 4.0, 20: 0.5, 52: 0.5},
    "mpd": {8: 1.0, 20: 0.5, 52: 1.0},
    "minucb": {8: 4.0, 20: 1.0, 52: 4.0},
    "la-minucb": {8: 1.0, 20: 1.0, 52: 1.0},
}


def tuned_scale(method: str, d: int) -> float:
    """The tuning scale of `method` at dimension `d`: :data:`TUNED` at the nearest tuned d."""
    per_dim = TUNED.get(method)
    if not per_dim:
        return 1.0
    nearest = min(per_dim, key=lambda tuned: (abs(np.log(tuned / d)), tuned))
    return per_dim[nearest]


#: The equal-effort tuning protocol (issue 13; `python benchmarks/tune_methods.py`): every
#: method with a step or search-region setting gets the same four settings, its published
#: value times each scale below, on the same held-out objectives (objective seed 1) and budget.
TUNING_SCALES: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0)
#: CRBO's confidence-region level γ < 1 for each scale (γ is not a length: the four levels
#: bracket the published 0.6 as the scales bracket 1).
CRBO_GAMMAS: dict[float, float] = {0.5: 0.3, 1.0: 0.6, 2.0: 0.8, 4.0: 0.9}


def tuned_keywords(method: str, d: int, scale: float) -> dict[str, Any]:
    """The configuration keywords of `method` at tuning scale `scale` (1: the published ones).

    The scale multiplies the method's step and search-region sizes: ARS's step α and noise ν
    (published 0.02 and 0.2·l(d)); the GIBO family's η and δ (0.25, 0.2); MinUCB's and
    LA-MinUCB's δ (0.2; they take no η, their bound sets the step);
    MPD δ and its walk step (0.2, 0.01); TuRBO-1's initial trust-region length (0.8; the
    largest length 1.6 rises with it); CRBO takes γ from :data:`CRBO_GAMMAS`. EI-BO and LES
    have no such setting (their acquisition ranges over the whole box): an empty dict.
    """
    from simtune.tasks.synthetic import mean_lengthscale

    if scale not in TUNING_SCALES:
        raise ValueError(f"scale must be one of {TUNING_SCALES}, got {scale!r}")
    if method == "ars":
        return {"nu": 0.2 * scale * mean_lengthscale(d), "step_size": 0.02 * scale}
    if method in ("gibo", "hci-gibo", "s-hci-gibo"):
        return {"eta": 0.25 * scale, "delta": 0.2 * scale}
    if method in ("minucb", "la-minucb"):
        return {"delta": 0.2 * scale}
    if method == "mpd":
        return {"delta": 0.2 * scale, "walk_step": 0.01 * scale}
    if method == "turbo":
        return {"length_init": 0.8 * scale, "length_max": max(1.6, 0.8 * scale)}
    if method == "crbo":
        return {"gamma": CRBO_GAMMAS[scale]}
    if method in ("ei-bo", "les"):
        return {}
    raise ValueError(f"unknown method {method!r}")


GIBO_FAMILY = ("gibo", "hci-gibo", "s-hci-gibo")
BASELINES = ("ars", "ei-bo", "crbo", "turbo", "les")
# The newer local-BO peers on the same derivative GP (one configuration each, no convention).
LOCAL_PEERS = ("mpd", "minucb", "la-minucb")
ALL_METHODS = GIBO_FAMILY + BASELINES + LOCAL_PEERS
# Named configuration variants of the GIBO family (combine with "+", e.g. "lipschitz+stay"):
# the alternatives measured against the defaults (docs/synthetic-results.md, calibration).
VARIANTS: dict[str, dict[str, Any]] = {
    "exact": {"commitment": "exact"},
    "lipschitz": {"commitment": "lipschitz"},
    "heuristic": {"commitment": "heuristic", "step_halvings": 0},
    "no-halving": {"step_halvings": 0},
    "stay": {"uncommitted": "stay"},
    "best": {"uncommitted": "best"},
    "patient": {"shorter_steps": "at-cap"},
    "step": {"uncommitted": "step"},
    "incumbent": {"evaluate_incumbent": True},
    "no-incumbent": {"evaluate_incumbent": False},
    # Nothing hand-tuned (issue 14): the true hyperparameters, δ and β are dropped and fitted
    # from the simulator before the first real query (see `method_config`).
    "simulator": {"hyperparameters": "simulator"},
    # The published step and region sizes instead of the equal-effort tuned ones (:data:`TUNED`);
    # the only variant that applies to every method (not to the reference convention, which
    # runs the published settings anyway).
    "published": {},
}
#: Keywords the "simulator" variant removes (they are fitted instead).
FITTED_KEYS = (
    "lengthscale",
    "outputscale",
    "noise",
    "delta",
    "sim_lengthscale",
    "sim_outputscale",
    "beta",
)
PROFILES: dict[str, dict[str, Any]] = {
    "quick": {"functions": 10, "seeds": [0]},
    "paper": {"functions": 100, "seeds": [0]},
}


@dataclass(frozen=True)
class Job:
    """One benchmark run.

    `generator` is the objective generator ("published" or "exact", stored canonical; the
    values "reference" and "corrected" of earlier result files are read as their new names).
    """

    method: str
    convention: str | None
    dim: int
    index: int
    seed: int
    budget: int
    generator: str = "published"
    objective_seed: int = 0
    variant: str = ""
    #: Step and region sizes of the method: the published ones times `scale`
    #: (:func:`tuned_keywords`; :func:`plan` sets the tuned scale, :data:`TUNED`).
    scale: float = 1.0

    def __post_init__(self) -> None:
        from simtune.tasks.synthetic.objective import check_generator

        object.__setattr__(self, "generator", check_generator(self.generator))
        if self.scale not in TUNING_SCALES:
            raise ValueError(f"scale must be one of {TUNING_SCALES}, got {self.scale!r}")

    @property
    def label(self) -> str:
        """Method label, e.g. "hci-gibo[reference]", "ars" or "hci-gibo[corrected]{stay}"."""
        label = f"{self.method}[{self.convention}]" if self.convention else self.method
        return f"{label}{{{self.variant}}}" if self.variant else label

    def path(self, out: Path) -> Path:
        """Result file of this job under `out`."""
        return out / self.label / f"d{self.dim:02d}" / f"f{self.index:03d}-s{self.seed}.json"


def plan(
    methods: Sequence[str],
    dims: Sequence[int],
    functions: int,
    seeds: Sequence[int],
    budget: int,
    *,
    conventions: Sequence[str] = CONVENTIONS,
    generator: str | None = None,
    objective_seed: int = 0,
    variant: str = "",
) -> list[Job]:
    """Every job of a sweep (the GIBO family once per convention).

    `generator` is the objective generator, "published" (default) or "exact". `variant` (names
    of :data:`VARIANTS` joined by "+") applies to the corrected HCI-GIBO and S-HCI-GIBO jobs,
    except "published" (the published step and region sizes instead of the tuned ones,
    :data:`TUNED`), which applies to every job but the reference convention's.
    """
    from simtune.tasks.synthetic.objective import check_generator

    generator = check_generator("published" if generator is None else generator)
    variant_overrides(variant)
    unknown = [m for m in methods if m not in ALL_METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; choose from {list(ALL_METHODS)}")
    bad = [c for c in conventions if c not in CONVENTIONS]
    if bad:
        raise ValueError(f"unknown conventions {bad}; choose from {list(CONVENTIONS)}")
    # Objective-major order: consecutive jobs share an objective, which workers cache.
    jobs = []
    for dim in dims:
        for index in range(functions):
            for method in methods:
                for convention in conventions if method in GIBO_FAMILY else [None]:
                    for seed in seeds:
                        own = _own_variant(method, convention, variant)
                        names = set(own.split("+"))
                        published = convention == "reference" or bool(
                            names & {"published", "simulator"}
                        )
                        scale = 1.0 if published else tuned_scale(method, dim)
                        jobs.append(
                            Job(
                                method,
                                convention,
                                dim,
                                index,
                                seed,
                                budget,
                                generator,
                                objective_seed,
                                own,
                                scale,
                            )
                        )
    return jobs


def _own_variant(method: str, convention: str | None, variant: str) -> str:
    """The part of `variant` that applies to a job of `method` in `convention`.

    Corrected HCI-GIBO and S-HCI-GIBO take the whole variant; every other job only
    "published", and the reference convention nothing (it runs the published settings).
    """
    if method in ("hci-gibo", "s-hci-gibo") and convention == "corrected":
        return variant
    names = variant.split("+")
    return "published" if "published" in names and convention != "reference" else ""


def variant_overrides(variant: str) -> dict[str, Any]:
    """Constructor keywords of a variant name such as "lipschitz+stay"."""
    overrides: dict[str, Any] = {}
    for name in filter(None, variant.split("+")):
        if name not in VARIANTS:
            raise ValueError(f"unknown variant {name!r}; choose from {sorted(VARIANTS)}")
        overrides.update(VARIANTS[name])
    return overrides


def method_config(job: Job, objective: Any) -> OptimizerConfig:
    """The configuration of the job's optimizer for this objective (besides the task's x0).

    The method's configuration class (`METHODS[method].Config`): the keywords below with the
    task's bounds ([0, 1]^d, or None where the method runs unbounded) and direction (maximize,
    the default).
    """
    from simtune.optimizers import METHODS

    config: Any = METHODS[job.method].Config
    unit = (np.zeros(job.dim), np.ones(job.dim))
    return config(**{"bounds": unit, **_method_keywords(job, objective)})


def _method_keywords(job: Job, objective: Any) -> dict[str, Any]:
    """The job's settings of its method: the per-method configuration of the benchmark."""
    from simtune.tasks.synthetic import GAP_OUTPUTSCALE

    d = job.dim
    unit = (np.zeros(d), np.ones(d))
    # Published generator: every method is told the published σ_f² = 1 (and the gap's 0.2).
    # Exact generator: the scale the objective actually has over the cube, E[f²] (and E[gap²]),
    # the same number for every method (docs/synthetic.md, "What each method is told").
    exact = job.generator == "exact"
    outputscale = objective.mean_square("f") if exact else 1.0
    gap_outputscale = objective.mean_square("gap") if exact else GAP_OUTPUTSCALE
    hypers = {"lengthscale": objective.lengthscales, "outputscale": outputscale, "noise": 0.01}
    # The job's step and region sizes (`plan` gives the equal-effort tuned scale, TUNED, except
    # where the published sizes are the point: the reference convention, the "published"
    # variant, and "simulator", nothing hand-tuned, issue 14).
    scale = job.scale
    if job.method in GIBO_FAMILY:
        config: dict[str, Any] = {
            **hypers,
            **tuned_keywords(job.method, d, scale),
            "convention": job.convention,
            "seed": job.seed,
            # reference: f is defined on ℝ^d, the published code does not bound θ.
            "bounds": unit if job.convention == "corrected" else None,
        }
        if job.method in ("hci-gibo", "s-hci-gibo"):
            config["alpha"] = 0.95
        if job.method == "s-hci-gibo":
            config.update(
                sim_lengthscale=objective.gap_lengthscales,
                sim_outputscale=gap_outputscale,
            )
            if job.convention == "reference":
                # Queries anywhere in [0, 1]^d, θ* not clipped (docs/deviations.md S7, B1).
                config.update(acquisition_box=unit, beta=1.0)
            else:
                config.update(beta=1.0 / d)
        if job.variant:
            overrides = variant_overrides(job.variant)
            if overrides.get("hyperparameters") == "simulator":
                for key in FITTED_KEYS:
                    config.pop(key, None)
            config.update(overrides)
        return config
    if job.method == "ars":
        return {**tuned_keywords("ars", d, scale), "seed": job.seed, "bounds": None}
    return {**hypers, **tuned_keywords(job.method, d, scale), "seed": job.seed}


def run_job(job_dict: dict[str, Any]) -> dict[str, Any]:
    """Run one benchmark job (top-level so that pool and Dask workers can import it).

    The job runs on the generic trial runner without storage: the synthetic task's noise is
    one stream in call order (:mod:`simtune.tasks.synthetic.task`), so a run is repeated from
    scratch rather than resumed from a study.
    """
    from simtune.experiments.trials import execute_trial
    from simtune.storage.replay import installed_versions
    from simtune.tasks.registry import make_task

    job = Job(**canonical_job(job_dict))
    task = make_task(
        "synthetic",
        dim=job.dim,
        index=job.index,
        seed=job.seed,
        generator=job.generator,
        objective_seed=job.objective_seed,
    )
    objective = task.objective
    trial = execute_trial(task, job.method, method_config(job, objective), budget=job.budget)
    optimizer, result = trial.optimizer, trial.result
    history = optimizer.history
    # Simulator evaluations before each real one, and in all (last).
    sims, count = [], 0
    for query, _ in history:
        if query.source == "real":
            sims.append(count)
        else:
            count += 1
    sims.append(count)
    updates = getattr(optimizer, "updates", [])
    return {
        "job": asdict(job),
        "label": job.label,
        "config": optimizer.config(),
        "versions": installed_versions(),
        "f_max": float(objective.f_max),
        "values": [task.score(theta) for theta in trial.guesses],
        "n_sim": sims,
        "n_real": result.n_real,
        "n_sim_total": result.n_sim,
        "queries_per_update": [u.queries for u in updates],
        "sim_stops_per_update": [getattr(u, "stops", {}) for u in updates],
        "steps": step_outcomes(updates, objective.f),
        "two_point_returns": two_point_returns([u.theta for u in updates]),
        "optimizer_seconds": trial.seconds,
        **(
            {
                "prior": optimizer.prior.to_dict(),
                "true_lengthscales": objective.lengthscales.tolist(),
            }
            if getattr(optimizer, "prior", None) is not None
            else {}
        ),
    }


def two_point_returns(thetas: Sequence[Any]) -> int:
    """Near two-point returns: k with ‖θ_k − θ_{k−2}‖ < 0.1 ‖θ_k − θ_{k−1}‖ (A → B → A)."""
    points = [np.asarray(theta, dtype=float) for theta in thetas]
    count = 0
    for k in range(2, len(points)):
        back = float(np.linalg.norm(points[k] - points[k - 2]))
        last = float(np.linalg.norm(points[k] - points[k - 1]))
        count += back < 0.1 * last
    return count


def step_outcomes(updates: Sequence[Any], f: Any) -> list[dict[str, Any]]:
    """What each finished policy update did to the true f (the objective is known here).

    One entry per update with a step: whether it committed, its stated probability, the true
    change f(θ + s) − f(θ), the step length and the fraction of η taken.
    """
    outcomes = []
    for update in updates:
        if update.step is None:
            continue
        before = float(f(update.theta))
        after = float(f(update.theta + update.step))
        outcomes.append(
            {
                "committed": bool(update.committed),
                "probability": None if update.probability is None else float(update.probability),
                "change": after - before,
                "norm": float(np.linalg.norm(update.step)),
                "scale": float(getattr(update, "scale", 1.0)),
            }
        )
    return outcomes


def jobs_with_paths(jobs: Iterable[Job], out: Path) -> list[tuple[dict[str, Any], Path]]:
    """(job dictionary, result path) pairs for :func:`simtune.experiments.sweep.run_sweep`
    (run them with ``canonical=canonical_job``, so that result files written before the
    generator's rename still count as finished)."""
    return [(asdict(job), job.path(out)) for job in jobs]


def canonical_job(job: Mapping[str, Any]) -> dict[str, Any]:
    """A stored or planned job dictionary in today's form: the earlier field "mode" becomes
    "generator", and an earlier generator name ("reference", "corrected") its canonical one.

    Raises:
        ValueError: If the generator is unknown, or "mode" and "generator" disagree.
    """
    from simtune.tasks.synthetic.objective import check_generator

    canonical = dict(job)
    if "mode" in canonical:
        mode = check_generator(canonical.pop("mode"))
        if "generator" in canonical and check_generator(canonical["generator"]) != mode:
            raise ValueError(
                f"job has generator={canonical['generator']!r} and mode={job['mode']!r}"
            )
        canonical["generator"] = mode
    if "generator" in canonical:
        canonical["generator"] = check_generator(canonical["generator"])
    # Records written before the equal-effort tuning ran the published sizes.
    canonical.setdefault("scale", 1.0)
    return canonical


def job_generator(record: Mapping[str, Any]) -> str:
    """The canonical generator of a result record (written before or after the rename)."""
    return canonical_job(record["job"]).get("generator", "published")


# ---------------------------------------------------------------------------------- analysis
def solution_accuracy_curves(records: list[dict[str, Any]]) -> dict[tuple[str, int], np.ndarray]:
    """SA curves `objectives x (B+1)` per (method label, dimension).

    Published generator: SA = b_k / f_max as published (f_max may be unreachable). Exact
    generator: f_max is raised to the best value any method reached on that objective, so SA ≤ 1.
    Records written before the generator's rename (job field "mode") are read as well.
    """
    from simtune.experiments.metrics import running_best

    def objective(record: dict[str, Any]) -> tuple[int, int, str, int]:
        job = record["job"]
        return (job["dim"], job["index"], job_generator(record), job["objective_seed"])

    best_reached: dict[tuple[int, int, str, int], float] = {}
    for record in records:
        key = objective(record)
        best_reached[key] = max(best_reached.get(key, -np.inf), max(record["values"]))
    grouped: dict[tuple[str, int], list[np.ndarray]] = {}
    for record in records:
        job = record["job"]
        f_max = record["f_max"]
        if job_generator(record) == "exact":
            f_max = max(f_max, best_reached[objective(record)])
        curve = running_best(record["values"]) / f_max
        grouped.setdefault((record["label"], job["dim"]), []).append(curve)
    return {key: _stack(curves) for key, curves in grouped.items()}


def _objective_key(record: dict[str, Any]) -> tuple[Any, ...]:
    job = record["job"]
    return (job["index"], job["seed"], job_generator(record), job["objective_seed"], job["budget"])


def common_objectives(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The records of the objectives that every method run at their dimension has finished.

    A partial sweep (an expensive method stopped early) otherwise compares means over different
    objectives; this keeps, per dimension, only the (objective, seed) pairs present for every
    method label that has any result at that dimension.
    """
    keys: dict[int, dict[str, set[tuple[Any, ...]]]] = {}
    for record in records:
        by_label = keys.setdefault(record["job"]["dim"], {})
        by_label.setdefault(record["label"], set()).add(_objective_key(record))
    shared = {dim: set.intersection(*by_label.values()) for dim, by_label in keys.items()}
    return [r for r in records if _objective_key(r) in shared[r["job"]["dim"]]]


def timing_table(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Seconds per job per (method label, dimension): mean and maximum wall time, the mean CPU
    time when every job has it (`cpu_seconds`, written by the sweep since it was added; else
    None), and the total in CPU minutes (CPU seconds where recorded, else wall)."""
    wall: dict[tuple[str, int], list[float]] = {}
    cpu: dict[tuple[str, int], list[float | None]] = {}
    for record in records:
        seconds = record.get("wall_time", record.get("optimizer_seconds"))
        if seconds is None:
            continue
        key = (record["label"], record["job"]["dim"])
        wall.setdefault(key, []).append(float(seconds))
        cpu.setdefault(key, []).append(record.get("cpu_seconds"))
    rows = []
    for (label, dim), values in sorted(wall.items(), key=lambda i: (i[0][1], i[0][0])):
        measured = cpu[(label, dim)]
        complete = all(value is not None for value in measured)
        total = [w if c is None else float(c) for w, c in zip(values, measured, strict=True)]
        rows.append(
            {
                "method": label,
                "d": dim,
                "jobs": len(values),
                "mean s/job": float(np.mean(values)),
                "max s/job": float(np.max(values)),
                "mean CPU s/job": float(np.mean(measured)) if complete else None,
                "total CPU min": float(np.sum(total)) / 60.0,
            }
        )
    return rows


def _stack(curves: list[np.ndarray]) -> np.ndarray:
    lengths = sorted({len(c) for c in curves})
    if len(lengths) > 1:
        raise ValueError(f"runs of one method and dimension have different budgets: {lengths}")
    return np.stack(curves)


def summary_table(
    curves: dict[tuple[str, int], np.ndarray],
    at: Sequence[int] = (50, 100, 200),
    levels: Sequence[float] = (0.5, 0.7, 0.9),
) -> list[dict[str, Any]]:
    """Mean SA after `at` evaluations and mean evaluations to reach each SA level."""
    from simtune.experiments.metrics import evaluations_to_reach

    rows = []
    for (label, dim), stack in sorted(curves.items(), key=lambda item: (item[0][1], item[0][0])):
        budget = stack.shape[1] - 1
        row: dict[str, Any] = {"method": label, "d": dim, "objectives": stack.shape[0]}
        for k in at:
            row[f"SA@{k}"] = float(stack[:, k].mean()) if k <= budget else float("nan")
        for level in levels:
            needed = [evaluations_to_reach(curve, level, budget) for curve in stack]
            reached = sum(1 for curve in stack if curve.max() >= level)
            row[f"evals to SA {level}"] = float(np.mean(needed))
            row[f"reached {level}"] = f"{reached}/{stack.shape[0]}"
        rows.append(row)
    return rows


# ---------------------------------------------------------------------------------- estimates
#: Budget of the timing tables under docs/figures/synthetic (their jobs ran 200 evaluations).
TIMING_TABLE_BUDGET = 200


def measured_times(
    paths: Iterable[Path], *, table_budget: int = TIMING_TABLE_BUDGET
) -> dict[tuple[str, int], tuple[float, int, int]]:
    """Measured seconds per job by (method label, dimension): `(mean, jobs, budget)`, in CPU
    seconds where the records or the table have them (else wall seconds).

    Each path is a result directory (its job records are read) or a timing table written by
    :func:`timing_table` (`time.csv`, or the markdown `time.md`), whose jobs are taken to have
    run `table_budget` evaluations. Later paths override earlier ones for the same key.
    """
    import json

    found: dict[tuple[str, int], tuple[float, int, int]] = {}
    for path in paths:
        path = Path(path)
        if path.is_dir():
            seconds: dict[tuple[str, int, int], list[float]] = {}
            for file in sorted(path.rglob("*.json")):
                try:
                    record = json.loads(file.read_text())
                    wall = record.get(
                        "cpu_seconds", record.get("wall_time", record.get("optimizer_seconds"))
                    )
                    key = (record["label"], int(record["job"]["dim"]), int(record["job"]["budget"]))
                except (ValueError, KeyError, TypeError):
                    continue  # not a job record
                if wall is not None:
                    seconds.setdefault(key, []).append(float(wall))
            for (label, dim, budget), values in seconds.items():
                found[(label, dim)] = (float(np.mean(values)), len(values), budget)
        elif path.is_file():
            for row in _table_rows(path):
                cpu = row.get("mean CPU s/job") or ""
                found[(row["method"], int(row["d"]))] = (
                    float(cpu if cpu not in ("", "–", "None", "nan") else row["mean s/job"]),
                    int(row["jobs"]),
                    table_budget,
                )
        else:
            raise FileNotFoundError(f"no result directory or timing table at {path}")
    return found


def _table_rows(path: Path) -> list[dict[str, str]]:
    import csv

    text = path.read_text()
    if path.suffix == ".csv":
        return list(csv.DictReader(text.splitlines()))
    lines = [line.strip() for line in text.splitlines() if line.strip().startswith("|")]
    if len(lines) < 2:
        raise ValueError(f"{path} holds no markdown table")
    names = [cell.strip() for cell in lines[0].strip("|").split("|")]
    return [
        dict(zip(names, (cell.strip() for cell in line.strip("|").split("|")), strict=False))
        for line in lines[2:]
    ]


def estimate(
    jobs: Sequence[Job], measured: dict[tuple[str, int], tuple[float, int, int]]
) -> list[dict[str, Any]]:
    """Projected CPU time per (method label, dimension) of `jobs` from measured per-job times.

    A measurement at another budget is scaled linearly in the budget (a lower bound for the
    GP methods, whose cost per evaluation grows with the data). Rows without a measurement
    have `None` in the projected columns.
    """
    counts: dict[tuple[str, int, int], int] = {}
    for job in jobs:
        key = (job.label, job.dim, job.budget)
        counts[key] = counts.get(key, 0) + 1
    rows = []
    for (label, dim, budget), count in sorted(counts.items(), key=lambda i: (i[0][1], i[0][0])):
        measurement = measured.get((label, dim))
        if measurement is None:
            rows.append(
                {
                    "method": label,
                    "d": dim,
                    "jobs": count,
                    "s/job": None,
                    "measured on": None,
                    "CPU h": None,
                }
            )
            continue
        mean, n, measured_budget = measurement
        per_job = mean * budget / measured_budget
        rows.append(
            {
                "method": label,
                "d": dim,
                "jobs": count,
                "s/job": per_job,
                "measured on": f"{n} jobs, budget {measured_budget}",
                "CPU h": per_job * count / 3600.0,
            }
        )
    return rows
