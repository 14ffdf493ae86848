"""Fine-tuning pre-trained BBRL-PPO policies in fancy_gym (paper Section "Fine-tuning Deep RL
Agents", Fig. "Results of fine-tuning control policies").

Per environment, 5 contexts; at each, every method starts from the pre-trained policy's mean
weights (θ₀ = 0.5 in normalized weights) and gets `budget` real episodes of the artificial real
system (simulator + GP-prior offset + noise, :mod:`simtune.tasks.fancy_gym`). Run `r` at a
context uses seed `r` for the offset, the noise and the method, so every method of a run faces
the same real system. The profile sets the runs per context: `quick` 1 (5 runs per method),
`paper` 4 (20 runs). One trial is one job of :func:`simtune.experiments.sweep.run_sweep`, writing
`trials/<env>/<method>-c<context>-r<run>.json`; the GP methods also store every evaluation in the
study store `studies.sqlite3` (one study per trial), so an interrupted trial resumes.

Score: the noiseless real normalized return of the method's guess θ*, relative to the start,
    improvement_k = score(θ*_k) − score(θ₀),   k = 0..budget
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

ENVS = ("hopper-jump-15", "hopper-jump-60", "reacher5d-25", "box-pushing-70")
"""The environments (`simtune.tasks.fancy_gym.ENVS`, repeated here so the CLI stays light)."""
METHODS = ("gibo", "hci-gibo", "s-hci-gibo", "crbo", "bbrl-ppo")
GP_METHODS = ("gibo", "hci-gibo", "s-hci-gibo", "crbo")
CONTEXTS = (1000, 1001, 1002, 1003, 1004)
"""The 5 fixed contexts (`reset` seeds; disjoint from pre-training's evaluation contexts)."""
PROFILES = {"quick": 1, "paper": 4}
"""Runs per context."""
TABLE_AT = (25, 100, 300)

HYPERPARAMETERS: dict[str, Any] = {
    "lengthscale": 0.1,  # paper (normalized weights)
    "outputscale": 1.0,  # paper
    "alpha": 0.9,  # paper
    "eta": 0.2,  # paper
    "beta": 5.0,  # paper (SimToReal threshold; corrected convention: gradient-trace gain)
    "delta": 0.1,  # not stated for fancy_gym: = lengthscale (docs/fancy-gym.md, "Why δ = 0.1")
    "noise": 0.01,  # the real system's noise variance (σ = 0.1)
}

HYPERPARAMETER_SOURCES = ("fixed", "simulator")
"""Where the GIBO family's hyperparameters come from: "fixed" (the paper's hand-tuned values
above) or "simulator" (fitted on simulator rollouts around θ₀ before the first real episode,
`hyperparameters="simulator"`; docs/hyperparameters.md)."""
FITTED_METHODS = ("gibo", "hci-gibo", "s-hci-gibo")
"""The methods that can fit their hyperparameters from the simulator."""
FITTED_KEYS = ("lengthscale", "outputscale", "noise", "delta", "beta")
"""The hand-tuned keywords that the simulator fit replaces (with the gap prior's)."""

MAX_SIM_QUERIES_PER_STEP = 5
"""S-HCI-GIBO's cap on simulator queries per update (default 10·d): docs/fancy-gym.md, timings."""


@dataclass(frozen=True)
class Job:
    """One trial: a method on one environment, context and run."""

    env: str
    method: str
    context: int
    run: int
    budget: int
    storage: str | None = None
    checkpoint: str | None = None
    hyperparameters: str = "fixed"

    @property
    def label(self) -> str:
        """The method and, when fitted, its hyperparameter source: "hci-gibo+simulator"."""
        suffix = "" if self.hyperparameters == "fixed" else f"+{self.hyperparameters}"
        return f"{self.method}{suffix}"

    @property
    def study(self) -> str:
        """Study name in the store."""
        return f"fancy-{self.env}-{self.label}-c{self.context}-r{self.run}"


def job_label(job: dict[str, Any]) -> str:
    """The label of a stored job dictionary (records written before the option have none)."""
    return Job(**job).label


def check_hyperparameters(hyperparameters: str, methods: Sequence[str]) -> None:
    """Refuse an unknown hyperparameter source, or "simulator" with a method that cannot fit."""
    if hyperparameters not in HYPERPARAMETER_SOURCES:
        raise ValueError(
            f"unknown hyperparameters {hyperparameters!r}; choose from {HYPERPARAMETER_SOURCES}"
        )
    cannot = [m for m in methods if m not in FITTED_METHODS]
    if hyperparameters != "fixed" and cannot:
        raise ValueError(
            f"hyperparameters={hyperparameters!r} fits the GIBO family only {FITTED_METHODS}; "
            f"{cannot} keep the paper's values (run them without it)"
        )


def method_config(job: Job, task: Any) -> dict[str, Any]:
    """Constructor keywords of the job's optimizer (besides x0, bounds, direction)."""
    h = HYPERPARAMETERS
    common = {
        "lengthscale": h["lengthscale"],
        "outputscale": h["outputscale"],
        "noise": h["noise"],
        "seed": job.run,
    }
    if job.method == "crbo":
        return {**common, "gamma": task.spec.crbo_gamma}
    config: dict[str, Any] = {**common, "eta": h["eta"], "delta": h["delta"]}
    if job.method in ("hci-gibo", "s-hci-gibo"):
        config["alpha"] = h["alpha"]
    if job.method == "s-hci-gibo":
        # The gap prior is known: it is the offset's (real = sim + offset).
        config.update(
            beta=h["beta"],
            sim_lengthscale=task.offset.lengthscales,
            sim_outputscale=task.offset.outputscale,
            gap_on="real",
            max_sim_queries_per_step=MAX_SIM_QUERIES_PER_STEP,
        )
    if job.hyperparameters != "fixed":
        # Nothing hand-tuned but α and η (as in every configuration): the prior, δ, β and the
        # gap prior come from the simulator fit, the robot noise from the robot's own data.
        for key in (*FITTED_KEYS, "sim_lengthscale", "sim_outputscale"):
            config.pop(key, None)
        config["hyperparameters"] = "simulator"
    return config


def make_job_task(job: Job) -> Any:
    """The job's task (the pre-trained start at its context, the run's offset and noise)."""
    from simtune.tasks.registry import make_task

    return make_task(
        "fancy-gym", name=job.env, context=job.context, seed=job.run, checkpoint=job.checkpoint
    )


def run_job(job_dict: dict[str, Any]) -> dict[str, Any]:
    """Run one trial (top-level, for process pools and Dask); returns its record."""
    from importlib.metadata import version

    from simtune.experiments.trials import record_from_guesses, run_trial
    from simtune.tasks.fancy_gym.bbrl import bundled_checkpoint, continue_training

    job = Job(**job_dict)
    task = make_job_task(job)
    if job.method == "bbrl-ppo":
        checkpoint = job.checkpoint or bundled_checkpoint(job.env)
        start = time.perf_counter()
        outcome = continue_training(task, checkpoint, job.budget, seed=job.run)
        record = record_from_guesses(
            task,
            job.method,
            outcome["thetas"],
            outcome["values"],
            time.perf_counter() - start,
            {"checkpoint": Path(checkpoint).name, **outcome["config"]},
        )
    elif job.method in GP_METHODS:
        check_hyperparameters(job.hyperparameters, [job.method])
        record = run_trial(
            task,
            job.method,
            method_config(job, task),
            budget=job.budget,
            storage=job.storage,
            study=job.study if job.storage else None,
        )
    else:
        raise ValueError(f"unknown method {job.method!r}; choose from {METHODS}")
    episodes = task.episodes.episodes
    return {
        "job": asdict(job),
        "task": task.describe(),
        # fancy_gym's rewards changed between releases: keep the version with the result.
        "fancy_gym_version": version("fancy_gym"),
        "episodes_run": episodes,
        **record.to_dict(),
        "returns": [task.to_return(s) for s in record.scores],
    }


def plan(
    out: Path,
    envs: Sequence[str],
    methods: Sequence[str] = METHODS,
    *,
    profile: str = "quick",
    budget: int = 300,
    contexts: Sequence[int] = CONTEXTS,
    storage: bool = True,
    checkpoints: dict[str, str] | None = None,
    hyperparameters: str = "fixed",
) -> list[tuple[dict[str, Any], Path]]:
    """(job, result path) pairs for every environment, method, context and run.

    `hyperparameters="simulator"` runs the GIBO family with hyperparameters fitted from the
    simulator; its trials are labelled "<method>+simulator" beside the hand-tuned ones.
    """
    from simtune.tasks.fancy_gym import env_spec

    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; choose from {sorted(PROFILES)}")
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"unknown methods {unknown}; choose from {list(METHODS)}")
    check_hyperparameters(hyperparameters, methods)
    for env in envs:
        env_spec(env)
    store = str(out / "studies.sqlite3") if storage else None
    jobs = []
    for env in envs:
        checkpoint = (checkpoints or {}).get(env)
        for run in range(PROFILES[profile]):
            for context in contexts:
                for method in methods:
                    job = Job(env, method, context, run, budget, store, checkpoint, hyperparameters)
                    path = out / "trials" / env / f"{job.label}-c{context}-r{run}.json"
                    jobs.append((asdict(job), path))
    return jobs


def improvement_curves(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, np.ndarray]]:
    """{env: {method: runs x (budget + 1) improvements}} (runs of unequal length are cut)."""
    grouped: dict[str, dict[str, list[np.ndarray]]] = {}
    for record in records:
        scores = np.asarray(record["scores"], dtype=np.float64)
        env, method = record["job"]["env"], job_label(record["job"])
        grouped.setdefault(env, {}).setdefault(method, []).append(scores - scores[0])
    curves: dict[str, dict[str, np.ndarray]] = {}
    for env, methods in grouped.items():
        curves[env] = {}
        # The methods in their order, each followed by its fitted variant.
        for method in sorted(methods, key=lambda label: _label_order(label)):
            runs = methods[method]
            length = min(len(r) for r in runs)
            curves[env][method] = np.stack([r[:length] for r in runs])
    return curves


def _label_order(label: str) -> tuple[int, str]:
    method = label.split("+")[0]
    return (METHODS.index(method) if method in METHODS else len(METHODS), label)


def summary_table(
    records: Sequence[dict[str, Any]], at: Sequence[int] = TABLE_AT
) -> list[dict[str, Any]]:
    """Mean ± std improvement after `at` real episodes and at the end, per env and method.

    Also the mean noiseless real return of the start and final guesses in environment units.
    """
    rows = []
    seconds: dict[tuple[str, str], list[float]] = {}
    returns: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for record in records:
        key = (record["job"]["env"], job_label(record["job"]))
        seconds.setdefault(key, []).append(float(record.get("wall_time", record["seconds"])))
        returns.setdefault(key, []).append((record["returns"][0], record["returns"][-1]))
    for env, methods in improvement_curves(records).items():
        for method, runs in methods.items():
            row: dict[str, Any] = {"env": env, "method": method, "runs": runs.shape[0]}
            for k in at:
                if k < runs.shape[1]:
                    row[f"after {k}"] = f"{runs[:, k].mean():.3f} ± {runs[:, k].std():.3f}"
                else:
                    row[f"after {k}"] = "–"
            final = runs[:, -1]
            row["budget"] = runs.shape[1] - 1
            row["final"] = f"{final.mean():.3f} ± {final.std():.3f}"
            start, end = np.mean(returns[(env, method)], axis=0)
            row["return start → end"] = f"{start:.1f} → {end:.1f}"
            row["s/run"] = float(np.mean(seconds[(env, method)]))
            rows.append(row)
    return rows
