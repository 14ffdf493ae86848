"""The task protocol: what every experiment task (synthetic, pendulum, fancy_gym, ...) provides.

A task is a tuning problem with two sources and a yardstick:
    dim, x0, bounds    the problem: `d` parameters, the start point, the search box (lower, upper)
    direction          "maximize" or "minimize", of `real` and `sim`
    real(θ)            the counted source (the robot or its stand-in), a float
    sim(θ)             the simulator (free), a float
    score(θ)           what plots and tables show for a guess θ (e.g. the noiseless real
                       objective); higher is better, whatever `direction` says
Both sources are seeded by the task's constructor: two tasks built with the same arguments give
the same values for the same calls. Most tasks go further and seed each noise draw from (seed, θ),
so a value does not depend on what was evaluated before (a trial resumed from its study then
sees what an uninterrupted one would); the synthetic benchmark keeps its published noise stream
instead (:class:`simtune.tasks.synthetic.task.SyntheticTask`).

The generic trial runner (:func:`simtune.experiments.trials.run_trial`) needs nothing else, and
:data:`simtune.tasks.registry.TASKS` names every task. :func:`check_task` validates the shape.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar, get_args, runtime_checkable

import numpy as np
import numpy.typing as npt

from simtune.errors import ShapeError

DIRECTIONS = ("maximize", "minimize")

#: A float64 array: the arrays of the tasks' maths.
Array = npt.NDArray[np.float64]

_Choice = TypeVar("_Choice", bound=str)


def check_choice(
    value: object, choices: Any, name: str, aliases: Mapping[str, str] | None = None
) -> Any:
    """Return `value` after checking that it is one of the `Literal` type `choices`.

    `aliases` maps earlier spellings to the choice they now mean (files and configurations
    written before a rename): such a value is returned as its canonical choice.

    Raises:
        ValueError: For any other value, naming `name`, the choices and the accepted aliases.
    """
    allowed = get_args(choices)
    if value in allowed:
        return value
    if aliases and isinstance(value, str) and value in aliases:
        return aliases[value]
    accepted = ""
    if aliases:
        old = ", ".join(f"{key!r} for {target!r}" for key, target in aliases.items())
        accepted = f" (earlier spellings accepted: {old})"
    raise ValueError(f"{name} must be one of {allowed}{accepted}, got {value!r}")


@dataclass(frozen=True)
class Switch(Generic[_Choice]):
    """A named task switch: one value of a `Literal` type, with the earlier names it accepts.

    Attributes:
        name: What an error calls the switch (e.g. ``"dmp"``).
        choices: The `Literal` type of its values.
        aliases: Earlier names (in result files and configurations written before a rename),
            each mapped to the choice it now means.
    """

    name: str
    choices: Any
    aliases: dict[str, _Choice] = field(default_factory=dict)

    def check(self, value: object) -> _Choice:
        """Return the canonical choice: `value` itself, or the choice an earlier name now means.

        Raises:
            ValueError: For any other value, naming the switch, its choices and its aliases.
        """
        return check_choice(value, self.choices, self.name, self.aliases)


@runtime_checkable
class Task(Protocol):
    """What a trial needs from a task (see the module docstring)."""

    name: str
    direction: str

    @property
    def dim(self) -> int:
        """Number of parameters d."""

    @property
    def x0(self) -> np.ndarray:
        """Start point, `d`."""

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Search box (lower, upper), each `d`."""

    def real(self, theta: np.ndarray) -> float:
        """The counted source (seeded by the task's constructor)."""

    def sim(self, theta: np.ndarray) -> float:
        """The simulator (free)."""

    def score(self, theta: np.ndarray) -> float:
        """What plots and tables show for a guess θ; higher is better."""


def check_task(task: Task) -> Task:
    """`task` if its shape is consistent (dim, x0 inside bounds, direction), else an error.

    Raises:
        TypeError: a member of :class:`Task` is missing.
        ShapeError: x0 or a bound is not `dim` finite numbers, or x0 is outside the box.
        ValueError: unknown direction, or an empty box.
    """
    if not isinstance(task, Task):
        members = ("name", "direction", "dim", "x0", "bounds", "real", "sim", "score")
        missing = [m for m in members if not hasattr(task, m)]
        raise TypeError(f"{type(task).__name__} is not a task: it lacks {missing}")
    if task.direction not in DIRECTIONS:
        raise ValueError(f"task {task.name}: direction must be one of {DIRECTIONS}")
    dim = task.dim
    if isinstance(dim, bool) or not isinstance(dim, int | np.integer) or dim < 1:
        raise ValueError(f"task {task.name}: dim must be a positive integer, got {dim!r}")
    lower, upper = (np.asarray(b, dtype=np.float64) for b in task.bounds)
    x0 = np.asarray(task.x0, dtype=np.float64)
    for label, value in (("x0", x0), ("lower bound", lower), ("upper bound", upper)):
        if value.shape != (dim,) or not np.all(np.isfinite(value)):
            raise ShapeError(f"task {task.name}: {label} must be {dim} finite numbers, got {value}")
    if np.any(lower >= upper):
        raise ValueError(f"task {task.name}: empty box, lower {lower} not below upper {upper}")
    if np.any(x0 < lower) or np.any(x0 > upper):
        raise ShapeError(f"task {task.name}: x0 {x0} is outside the box [{lower}, {upper}]")
    return task


class UnitCube:
    """Mixin for tasks in normalized coordinates: start at the centre 0.5·1 of the box [0, 1]^d
    (the class provides `dim`)."""

    dim: int

    @property
    def x0(self) -> np.ndarray:
        """The centre of the cube, 0.5·1."""
        return np.full(self.dim, 0.5)

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The unit cube [0, 1]^d."""
        return np.zeros(self.dim), np.ones(self.dim)


class SimulatorOnly:
    """A task whose counted source is its simulator: tune in simulation, score on reality.

    The pendulum's setting (iii): the optimizer only ever sees `task.sim` (as its "real"
    source), while `score` stays the wrapped task's, so the learned policy is judged on the real
    objective.
    """

    def __init__(self, task: Task) -> None:
        self.task = check_task(task)
        self.name = f"{task.name}[sim-only]"
        self.direction = task.direction

    @property
    def dim(self) -> int:
        """The wrapped task's d."""
        return self.task.dim

    @property
    def x0(self) -> np.ndarray:
        """The wrapped task's start point."""
        return self.task.x0

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The wrapped task's box."""
        return self.task.bounds

    def real(self, theta: np.ndarray) -> float:
        """The simulator, counted."""
        return self.task.sim(theta)

    def sim(self, theta: np.ndarray) -> float:
        """The simulator."""
        return self.task.sim(theta)

    def score(self, theta: np.ndarray) -> float:
        """The wrapped task's score (on reality)."""
        return self.task.score(theta)
