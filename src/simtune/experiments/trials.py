"""One trial of one method on one task, stored through a study: the generic experiment runner.

A task is anything with the :class:`simtune.tasks.protocol.Task` shape (start point, bounds, the
real source and the simulator as seeded callables, and a score for plots). :func:`execute_trial`
builds the method by name (`simtune.optimizers.make_optimizer`), runs it through
`simtune.optimize(..., storage=, study=)` (so an interrupted trial resumes from its study) and
returns the finished :class:`Trial`; :func:`run_trial` turns that into the generic record, the
score of the method's guess θ* before the first and after every real evaluation:
    scores[k] = task.score(θ* after k real evaluations),  k = 0..budget
Baselines that are not ask/tell optimizers (BBRL-PPO) build the same record with
:func:`record_from_guesses`. Experiments with their own record format (pendulum, synthetic) call
:func:`execute_trial` and read the optimizer's history themselves.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from simtune.optimizers.base import OptimizerConfig
from simtune.tasks.protocol import Task

__all__ = [
    "Task",
    "Trial",
    "TrialRecord",
    "execute_trial",
    "record_from_guesses",
    "run_trial",
    "task_config",
]


@dataclass
class TrialRecord:
    """Outcome of one trial (JSON-serializable with :meth:`to_dict`).

    Attributes:
        method: registry name.
        scores: score of the guess before the first and after each real evaluation, `budget + 1`.
        thetas: the guesses those scores belong to, `(budget + 1) x d`.
        values: the observed real values, `budget`.
        n_real, n_sim: evaluations per kind.
        seconds: wall time of this call (a resumed trial counts only the resumed part).
        config: the optimizer's configuration (or the baseline's settings).
        stop_reason: why the run ended.
        robot_model: for the GIBO family, the hyperparameter posterior's factors on the stated
            (or simulator-fitted) values at the end of the run (`HyperPosterior.summary`).
    """

    method: str
    scores: list[float]
    thetas: list[list[float]]
    values: list[float]
    n_real: int
    n_sim: int
    seconds: float
    config: dict[str, Any] = field(default_factory=dict)
    stop_reason: str = "budget"
    robot_model: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types."""
        return asdict(self)


class _CachedScore:
    """`task.score` memoized on the exact θ (a guess is scored once however often it recurs)."""

    def __init__(self, score: Callable[[np.ndarray], float]) -> None:
        self.score = score
        self.cache: dict[bytes, float] = {}

    def __call__(self, theta: np.ndarray) -> float:
        key = np.asarray(theta, dtype=np.float64).tobytes()
        if key not in self.cache:
            self.cache[key] = float(self.score(np.asarray(theta, dtype=np.float64)))
        return self.cache[key]


@dataclass
class Trial:
    """A finished run of one method on one task (what :func:`execute_trial` returns).

    Attributes:
        optimizer: the optimizer, with its full history (stored and new evaluations alike).
        result: what `simtune.optimize` returned (final θ, counts, stop reason).
        seconds: wall time of this call (a resumed trial counts only the resumed part).
    """

    optimizer: Any
    result: Any
    seconds: float

    @property
    def real_indices(self) -> list[int]:
        """Positions of the real evaluations in `optimizer.history`."""
        history = self.optimizer.history
        return [i for i, (query, _) in enumerate(history) if query.source == "real"]

    @property
    def guesses(self) -> list[np.ndarray]:
        """θ* before the first and after each real evaluation, `n_real + 1`."""
        incumbents = self.optimizer.incumbent_history
        return [self.optimizer.x0] + [incumbents[i] for i in self.real_indices]

    @property
    def values(self) -> list[float]:
        """The observed real values, `n_real`."""
        return [float(self.optimizer.history[i][1]) for i in self.real_indices]


def task_config(task: Task, method: str, keywords: Mapping[str, Any]) -> OptimizerConfig:
    """The configuration of `method` on `task` (the method's `Config`, validated now): the
    task's bounds and direction, then `keywords` (which may override them, e.g. `bounds=None`
    for an unbounded method)."""
    from simtune.optimizers import METHOD_NAMES, METHODS

    if method not in METHOD_NAMES:
        raise ValueError(f"unknown method {method!r}; choose from {list(METHOD_NAMES)}")
    cls = METHODS[method]
    assert cls.Config is not None  # every registered method has one (tests/optimizers)
    config = {"bounds": task.bounds, "direction": task.direction, **keywords}
    return cls.Config.of_keywords(cls.__name__, config, method)


def execute_trial(
    task: Task,
    method: str,
    config: Mapping[str, Any] | OptimizerConfig,
    *,
    budget: int,
    **options: Any,
) -> Trial:
    """Run `method` on `task` for `budget` real evaluations; resumable with `storage`/`study`.

    The optimizer starts at the task's `x0` and is built from `config`: the method's
    configuration (its `Config`, complete), or keywords, which go through :func:`task_config`
    (the task's `bounds` and `direction`, then the keywords); its simulator "sim" is
    `task.sim`, passed only if the method queries it.

    Args:
        task: the task (see :class:`simtune.tasks.protocol.Task`).
        method: a registered method name (`simtune.optimizers.METHOD_NAMES`).
        config: the method's configuration, or constructor keywords of the method.
        budget: real evaluations.
        options: the other keywords of `simtune.optimize`: `storage` and `study` (SQLite file
            and study name, both or neither), `progress`, `max_sim_evaluations` (a cap over
            the whole trial) and `callback`.
    """
    import simtune
    from simtune.optimizers import make_optimizer

    if not isinstance(config, OptimizerConfig):
        config = task_config(task, method, config)
    optimizer = make_optimizer(method, x0=task.x0, **config.arguments())
    uses_sim = "sim" in optimizer.sources
    start = time.perf_counter()
    result = simtune.optimize(
        optimizer,
        task.real,
        sim=task.sim if uses_sim else None,
        budget=budget,
        **options,
    )
    return Trial(optimizer, result, time.perf_counter() - start)


def run_trial(
    task: Task, method: str, config: Mapping[str, Any] | OptimizerConfig, **options: Any
) -> TrialRecord:
    """:func:`execute_trial` (same arguments), recorded as a :class:`TrialRecord`: the score
    of every guess."""
    trial = execute_trial(task, method, config, **options)
    record = record_from_guesses(
        task, method, trial.guesses, trial.values, trial.seconds, trial.optimizer.config()
    )
    record.n_sim = trial.result.n_sim
    record.stop_reason = trial.result.stop_reason
    hyper = getattr(trial.optimizer, "hyperposterior", None)
    record.robot_model = None if hyper is None else hyper.summary()
    return record


def record_from_guesses(
    task: Task,
    method: str,
    guesses: Sequence[np.ndarray],
    values: Sequence[float],
    seconds: float,
    config: Mapping[str, Any] | None = None,
) -> TrialRecord:
    """A :class:`TrialRecord` from the guess after each real evaluation (for any baseline).

    Args:
        guesses: θ* before the first and after each real evaluation, `len(values) + 1`.
        values: the observed real values.
    """
    if len(guesses) != len(values) + 1:
        raise ValueError(
            f"need one guess more than values (the start), got {len(guesses)} and {len(values)}"
        )
    score = _CachedScore(task.score)
    return TrialRecord(
        method=method,
        scores=[score(theta) for theta in guesses],
        thetas=[np.asarray(theta, dtype=np.float64).tolist() for theta in guesses],
        values=[float(v) for v in values],
        n_real=len(values),
        n_sim=0,
        seconds=seconds,
        config=_jsonable(dict(config or {})),
    )


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value
