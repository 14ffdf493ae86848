"""Sim-to-real pendulum experiment (paper Section "Learning from Scratch", Table II, Figs. 11-13).

Three settings of the paper, each run for several trials (different noise and optimizer seeds):
    hci-real   (i)   HCI-GIBO on the robot ("reality")
    shci-real  (ii)  S-HCI-GIBO on the robot, with the simulator as a free second source
    hci-sim    (iii) HCI-GIBO on the simulator only; its final policy is then run on the robot
and the newer local-BO peers on the robot, with the same kernel, box and δ:
    mpd-real, minucb-real, la-minucb-real   MPD, MinUCB, LA-MinUCB (their papers' defaults)
Costs are minimized. Progress is measured as the reward level
    level(θ) = (c(θ₀) − c(θ)) / c(θ₀),  θ₀ = 0   (the paper's "worst = initial, best = 0")
of the best guess so far, where c is the *expected* reality cost (mean over a fixed set of noise
seeds), evaluated after every real evaluation: the score of the task
:class:`simtune.tasks.pendulum.task.PendulumTask`. Each trial runs on the generic runner
(:func:`simtune.experiments.trials.execute_trial`; setting (iii) on the task's
:class:`~simtune.tasks.protocol.SimulatorOnly` view). One trial is one job of
:func:`simtune.experiments.sweep.run_sweep`, writing `trials/<setting>-<trial>.json`; every
evaluation also goes to the study store `studies.sqlite3` (one study per trial).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from simtune.optimizers.base import OptimizerConfig

SETTINGS = ("hci-real", "shci-real", "hci-sim", "mpd-real", "minucb-real", "la-minucb-real")
# The paper's three settings; the local-BO peers are appended after them (robot only), since a
# trial's seed is 1000·SETTINGS.index(setting) + trial and earlier results must keep theirs.
PAPER_SETTINGS = SETTINGS[:3]
PEER_SETTINGS = {"mpd-real": "mpd", "minucb-real": "minucb", "la-minucb-real": "la-minucb"}
LEVELS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
PAPER_TABLE = {
    "hci-real": (24, 49, 62, 71, 90, 90, 113, 132, 175),
    "shci-real": (2, 16, 16, 21, 26, 28, 37, 58, 117),
}


@dataclass(frozen=True)
class PendulumConfig:
    """Optimizer hyperparameters of the experiment (a named, documented configuration).

    The paper writes its SE kernel as ν² exp(−‖Δ‖²/(2λ)): outputscale = ν², lengthscale = √λ.
    """

    name: str
    lengthscale: float
    outputscale: float
    noise: float
    sim_lengthscale: float
    sim_outputscale: float
    alpha: float = 0.95
    eta: float = 0.2
    beta: float = 1.0
    delta: float = 0.15
    lipschitz: float | str = "heuristic"
    #: DMP form (:data:`simtune.tasks.pendulum.DmpForm`): "normalized" (the paper's, h = 1) or
    #: "published" (the published code's: h = 12, unnormalized, ×2).
    dmp: str = "normalized"
    #: "fixed" (the values above) or "simulator": every kernel hyperparameter, δ and β fitted
    #: from the simulator before the first robot rollout (the values above are then unused).
    hyperparameters: str = "fixed"
    #: constant prior mean of the cost (the optimizers' `mean`): None for 0, or "first" for the
    #: first robot cost c(θ₀) (known after one rollout; robot data only).
    mean: float | str | None = None

    def __post_init__(self) -> None:
        """Store the DMP form under its canonical name (an earlier name such as "reference" is
        accepted, see :func:`simtune.tasks.pendulum.policy.check_dmp_form`)."""
        if self.dmp not in ("normalized", "published"):
            # Imported only here: the pendulum package imports numba.
            from simtune.tasks.pendulum.policy import check_dmp_form

            object.__setattr__(self, "dmp", check_dmp_form(self.dmp))

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray]:
        """Search box of the weights for this DMP form."""
        from simtune.tasks.pendulum.task import search_box

        return search_box(self.dmp)

    def optimizer_config(self, setting: str, convention: str, seed: int) -> OptimizerConfig:
        """The configuration of the setting's optimizer (besides the task's x0 = 0): the
        keywords of :meth:`optimizer_kwargs` with the bounds :attr:`box` and direction minimize,
        as the method's configuration class (validated)."""
        from simtune.optimizers import METHODS

        config: Any = METHODS[setting_method(setting)].Config
        keywords = self.optimizer_kwargs(setting, convention, seed)
        return config(bounds=self.box, direction="minimize", **keywords)

    def optimizer_kwargs(self, setting: str, convention: str, seed: int) -> dict[str, Any]:
        """Constructor keywords of the setting's optimizer besides the task's x0 (= 0), bounds
        (:attr:`box`) and direction (minimize)."""
        from simtune.tasks.pendulum import N_WEIGHTS

        # Only a configuration that sets a mean passes one, so that the stored configurations
        # of the other runs stay as they were.
        mean = {} if self.mean is None else {"mean": self.mean}
        if setting in PEER_SETTINGS:
            # GIBO's loop with each peer's own step: no commitment (α, L) and no η.
            return {
                "lengthscale": self.lengthscale,
                "outputscale": self.outputscale,
                "noise": self.noise,
                "delta": self.delta,
                "convention": convention,
                "seed": seed,
                **mean,
            }
        if self.hyperparameters == "simulator":
            # Nothing hand-tuned: α and η keep the optimizers' meaning (η is a fraction of the
            # lengthscale with the normalized step), the rest comes from the simulator.
            return {
                "hyperparameters": "simulator",
                "alpha": self.alpha,
                "eta": self.eta,
                "convention": convention,
                "seed": seed,
            }
        kwargs: dict[str, Any] = {
            "lengthscale": self.lengthscale,
            "outputscale": self.outputscale,
            "noise": self.noise,
            "alpha": self.alpha,
            "eta": self.eta,
            "delta": self.delta,
            "lipschitz": self.lipschitz,
            "convention": convention,
            "seed": seed,
            **mean,
        }
        if setting == "shci-real":
            # The reference convention compares the SimToReal difference with beta/d; the
            # published robot script's threshold is eps/D = 24/24 = 1 = beta, so pass beta*d.
            beta = self.beta * N_WEIGHTS if convention == "reference" else self.beta
            kwargs.update(
                sim_lengthscale=self.sim_lengthscale,
                sim_outputscale=self.sim_outputscale,
                beta=beta,
            )
        return kwargs


#: The kernel fields :func:`_from_simulator` leaves to the fit (NaN marks them).
_FITTED_FIELDS = ("lengthscale", "outputscale", "noise", "sim_lengthscale", "sim_outputscale")


def _from_simulator(name: str, dmp: str) -> PendulumConfig:
    """A configuration with nothing hand-tuned: every kernel value is fitted from the simulator
    (NaN marks the fields the fit replaces)."""
    unset = dict.fromkeys(_FITTED_FIELDS, math.nan)
    return PendulumConfig(name, **unset, dmp=dmp, hyperparameters="simulator")


_TUNED = PendulumConfig(
    "tuned",
    lengthscale=0.3,
    outputscale=4.0,
    noise=0.01,
    sim_lengthscale=0.35,
    sim_outputscale=0.25,
    dmp="published",
)

CONFIGS = {
    # The paper's hand-tuned values (ν = 2, λ = 0.3; K_m: ν = 0.5, λ = 0.35; α 0.95, η 0.2, β 1),
    # the published robot script's δ = 0.15 and noise variance 0.01, and the paper's DMP
    # (normalized, h = 1).
    "paper": PendulumConfig(
        "paper",
        lengthscale=math.sqrt(0.3),
        outputscale=4.0,
        noise=0.01,
        sim_lengthscale=math.sqrt(0.35),
        sim_outputscale=0.25,
    ),
    # The paper's values with two changes that make the task learnable on this model
    # (docs/pendulum-results.md): the published code's DMP (h = 12, unnormalized, ×2; its bases
    # have condition number 3.3 instead of 4e4, so the cost is no longer a narrow valley that
    # isotropic gradient steps cannot follow) with its search box, and λ = 0.3 read as the
    # lengthscale itself (l = 0.3, l_m = 0.35) rather than its square.
    "tuned": _TUNED,
    # `tuned` with the prior mean at the first robot cost c(θ₀) instead of 0: the gradient
    # estimate and MinUCB's bounds depend on the mean's level (docs/pendulum-results.md).
    "tuned-mean": replace(_TUNED, name="tuned-mean", mean="first"),
    # Zero hand-tuning (issue 14): the kernel hyperparameters, δ and β fitted from the
    # simulator at 10·d = 240 simulator rollouts before the first robot rollout; the robot
    # model's noise (and S-HCI-GIBO's gap) from the hyperparameter posterior centred on that fit
    # (docs/deviations.md H11). The published DMP, as `tuned`.
    "simulator": _from_simulator("simulator", dmp="published"),
    # The same with the paper's DMP (normalized, h = 1) and its ±5 box, as `paper`: here the
    # robot falls where the simulator does not.
    "paper-simulator": _from_simulator("paper-simulator", dmp="normalized"),
}
DEFAULT_CONFIG = "tuned"


@dataclass(frozen=True)
class TrialJob:
    """One trial of one setting."""

    setting: str
    trial: int
    budget: int
    config: str = DEFAULT_CONFIG
    convention: str = "corrected"
    storage: str | None = None

    @property
    def study(self) -> str:
        """Study name in the store."""
        return f"pendulum-{self.config}-{self.convention}-{self.setting}-{self.trial}"


def setting_method(setting: str) -> str:
    """The `simtune.METHODS` name a setting runs: S-HCI-GIBO for shci-real, a peer's own name for
    its setting (:data:`PEER_SETTINGS`), else HCI-GIBO."""
    if setting in PEER_SETTINGS:
        return PEER_SETTINGS[setting]
    return "s-hci-gibo" if setting == "shci-real" else "hci-gibo"


def run_trial(job_dict: dict[str, Any]) -> dict[str, Any]:
    """Run one trial (top-level, for process pools); returns the trial record.

    With storage, an interrupted trial resumes from its study; the record is rebuilt from the
    optimizer's full history (stored and new evaluations alike).
    """
    from simtune.experiments.trials import execute_trial
    from simtune.tasks.protocol import SimulatorOnly
    from simtune.tasks.registry import make_task

    job = TrialJob(**job_dict)
    config = CONFIGS[job.config]
    seed = 1000 * SETTINGS.index(job.setting) + job.trial
    task: Any = make_task("pendulum", seed=seed, dmp=config.dmp)
    on_robot = job.setting != "hci-sim"
    trial = execute_trial(
        task if on_robot else SimulatorOnly(task),
        setting_method(job.setting),
        config.optimizer_config(job.setting, job.convention, seed),
        budget=job.budget,
        storage=job.storage,
        study=job.study if job.storage else None,
    )
    optimizer, result = trial.optimizer, trial.result
    # (iii) scores only the policy learned in simulation, deployed once on the robot.
    thetas = trial.guesses if on_robot else [result.theta]
    history = optimizer.history
    return {
        "job": asdict(job),
        "config": asdict(config),
        "optimizer": optimizer.config(),
        "baseline_cost": task.baseline_cost,
        "levels": [task.score(theta) for theta in thetas],
        "thetas": [np.asarray(t).tolist() for t in thetas],
        "final_theta": result.theta.tolist(),
        "final_level": task.score(result.theta),
        "n_real": result.n_real,
        "n_sim": result.n_sim,
        # Rollouts in which the pole fell (finite cost; on a robot, a failed rollout).
        "falls": task.falls(
            [q.theta for q, _ in history if on_robot and q.source == "real"],
            [q.theta for q, _ in history if not on_robot or q.source != "real"],
        ),
        "updates": [
            {
                "index": u.index,
                "queries": u.queries,
                # Why each simulator's queries ended ("sim-to-real", "cap", "committed").
                "stops": u.stops,
                "committed": u.committed,
                "probability": u.probability,
                "theta": u.theta.tolist(),
                # The reward level of the update's starting θ* (the commitment table compares it
                # with the next update's).
                "level": task.score(u.theta),
                # Whether this update evaluated θ* on the robot (the trade-off figure counts it).
                "incumbent": u.incumbent,
            }
            for u in optimizer.updates
        ],
        "seconds": trial.seconds,
        # hyperparameters="simulator": the fitted prior, the last robot-noise estimate and the
        # hyperparameter posterior's factors on the fitted values.
        **(
            {
                "prior": optimizer.prior.to_dict(),
                "robot_noise": optimizer.noise,
                "robot_model": None
                if optimizer.hyperposterior is None
                else optimizer.hyperposterior.summary(),
            }
            if getattr(optimizer, "prior", None) is not None
            else {}
        ),
    }


def plan_trials(
    out: Path,
    trials: int,
    budget: int,
    *,
    config: str = DEFAULT_CONFIG,
    convention: str = "corrected",
    storage: bool = True,
    settings: Sequence[str] = SETTINGS,
    first_trial: int = 0,
) -> list[tuple[dict[str, Any], Path]]:
    """(job, result path) pairs for every setting and trial `first_trial` ..
    `first_trial + trials - 1` (a trial's seeds depend on its index only)."""
    if isinstance(first_trial, bool) or int(first_trial) != first_trial or first_trial < 0:
        raise ValueError(f"first_trial must be a non-negative integer, got {first_trial!r}")
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown:
        raise ValueError(f"unknown settings {unknown}; choose from {list(SETTINGS)}")
    if config not in CONFIGS:
        raise ValueError(f"unknown configuration {config!r}; choose from {sorted(CONFIGS)}")
    store = str(out / "studies.sqlite3") if storage else None
    jobs = []
    for trial in range(int(first_trial), int(first_trial) + trials):
        for setting in settings:
            job = TrialJob(setting, trial, budget, config, convention, store)
            jobs.append((asdict(job), out / "trials" / f"{setting}-{trial}.json"))
    return jobs


def reward_table(records: Sequence[dict[str, Any]], levels: Sequence[float] = LEVELS) -> list[dict]:
    """Mean real evaluations to reach each reward level, per setting (paper Table II).

    A trial that never reaches a level counts as its budget; `reached` says how many did.
    """
    from simtune.experiments.metrics import evaluations_to_reach, running_best

    rows = []
    for setting in ("hci-real", "shci-real", *PEER_SETTINGS):
        runs = [r for r in records if r["job"]["setting"] == setting]
        if not runs:
            continue
        row: dict[str, Any] = {"setting": setting, "trials": len(runs)}
        for level in levels:
            needed = [evaluations_to_reach(running_best(r["levels"]), level) for r in runs]
            reached = sum(1 for r in runs if max(r["levels"]) >= level)
            row[f"{level:.1f}"] = float(np.mean(needed))
            row[f"reached {level:.1f}"] = f"{reached}/{len(runs)}"
        rows.append(row)
    sim_only = [r for r in records if r["job"]["setting"] == "hci-sim"]
    if sim_only:
        levels_reached = [r["final_level"] for r in sim_only]
        rows.append(
            {
                "setting": "hci-sim",
                "trials": len(sim_only),
                "final level on reality": float(np.mean(levels_reached)),
                "std": float(np.std(levels_reached)),
            }
        )
    return rows


def _update_level(record: dict[str, Any], update: dict[str, Any]) -> float | None:
    """The level of an update's starting θ* (stored since issue 27; for older records looked up
    among the per-evaluation θ*, None if it is not among them)."""
    if update.get("level") is not None:
        return float(update["level"])
    theta = np.asarray(update["theta"])
    for guess, level in zip(record["thetas"], record["levels"], strict=True):
        if np.array_equal(np.asarray(guess), theta):
            return float(level)
    return None


def committed_steps(record: dict[str, Any]) -> list[tuple[float, float, float]]:
    """(stated probability, level before, level after) of each committed update that moved θ*,
    the step from an update's starting θ* to the next update's (the last one's to the final θ).

    The promise of the commitment (docs/calibration.md) is that a fraction α of these improve
    the robot's expected cost; the pendulum's reward level is its affine, decreasing image, so
    a step improves f exactly when the level rises."""
    updates = record["updates"]
    steps = []
    for i, update in enumerate(updates):
        if not update["committed"] or update["probability"] is None:
            continue
        after_theta = updates[i + 1]["theta"] if i + 1 < len(updates) else record["final_theta"]
        if np.array_equal(np.asarray(after_theta), np.asarray(update["theta"])):
            continue
        before = _update_level(record, update)
        after = (
            _update_level(record, updates[i + 1])
            if i + 1 < len(updates)
            else float(record["final_level"])
        )
        if before is not None and after is not None:
            steps.append((float(update["probability"]), before, after))
    return steps


def commitment_table(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per robot setting: committed steps, the fraction that raised the reward level, and the
    mean stated probability of improvement (the calibration check of the pendulum)."""
    rows = []
    for setting in ("hci-real", "shci-real", *PEER_SETTINGS):
        runs = [r for r in records if r["job"]["setting"] == setting]
        steps = [s for r in runs for s in committed_steps(r)]
        if not steps:
            continue
        rows.append(
            {
                "setting": setting,
                "trials": len(runs),
                "committed steps": len(steps),
                "improve f": float(np.mean([after > before for _, before, after in steps])),
                "mean stated": float(np.mean([p for p, _, _ in steps])),
            }
        )
    return rows
