"""Every registered task follows the task protocol (real sources: GP objectives, pendulum
rollouts, MuJoCo episodes on tiny budgets).

Oracles: a second instance built with the same arguments (same seed, same calls, same values),
another seed (other noise), the task's own simulator (the real source must differ from it),
the box (x0 inside it), and closed forms of the noise streams.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

from simtune.errors import ShapeError
from simtune.tasks.protocol import SimulatorOnly, Switch, Task, check_task
from simtune.tasks.registry import TASKS, TaskEntry, make_task, register_task

NAMES = sorted(TASKS)


def _points(task: Task, count: int = 2) -> list[np.ndarray]:
    """x0 and `count` points drawn inside the box (reproducibly)."""
    lower, upper = task.bounds
    rng = np.random.default_rng(11)
    # Near the start: keeps the pendulum upright and the episodes short, but off x0.
    near = [task.x0 + 0.1 * (upper - lower) * rng.uniform(-1, 1, task.dim) for _ in range(count)]
    return [task.x0, *(np.clip(p, lower, upper) for p in near)]


def _build(name: str, **overrides) -> Task:
    return make_task(name, **{**TASKS[name].example, **overrides})


def test_the_registry_names_the_three_paper_tasks() -> None:
    assert {"synthetic", "pendulum", "fancy-gym"} <= set(TASKS)


@pytest.mark.parametrize("name", NAMES)
def test_dims_bounds_and_start_agree(name: str) -> None:
    task = _build(name)
    assert isinstance(task, Task)
    assert task.direction in ("maximize", "minimize")
    lower, upper = (np.asarray(b) for b in task.bounds)
    assert lower.shape == upper.shape == np.shape(task.x0) == (task.dim,)
    assert np.all(lower < upper)
    assert np.all(lower <= task.x0) and np.all(task.x0 <= upper)
    values = [task.real(task.x0), task.sim(task.x0), task.score(task.x0)]
    assert all(isinstance(v, float) and np.isfinite(v) for v in values)


@pytest.mark.parametrize("name", NAMES)
def test_same_seed_same_values_and_another_seed_other_noise(name: str) -> None:
    first, second = _build(name, seed=3), _build(name, seed=3)
    other = _build(name, seed=4)
    points = _points(first)

    def values(task: Task) -> list[tuple[float, float, float]]:
        return [(task.real(p), task.sim(p), task.score(p)) for p in points]

    ours = values(first)
    assert values(second) == ours
    theirs = values(other)
    assert [v[0] for v in theirs] != [v[0] for v in ours]  # the real noise is seeded
    if name != "fancy-gym":  # fancy_gym's seed also draws the offset, hence the score
        assert [v[2] for v in theirs] == [v[2] for v in ours]


@pytest.mark.parametrize("name", NAMES)
def test_the_real_source_differs_from_the_simulator(name: str) -> None:
    task = _build(name)
    for point in _points(task):
        assert task.real(point) != task.sim(point)


def test_pendulum_score_is_the_reward_level() -> None:
    from simtune.tasks.pendulum import rollout_cost

    task = _build("pendulum")
    assert task.score(task.x0) == 0.0
    theta = _points(task)[1]
    expected = np.mean(
        rollout_cost(np.tile(theta, (8, 1)), "reality", seed=20_251_212, dmp="published")
    )
    baseline = np.mean(
        rollout_cost(np.zeros((8, task.dim)), "reality", seed=20_251_212, dmp="published")
    )
    assert task.score(theta) == pytest.approx((baseline - expected) / baseline, abs=1e-12)
    # Falls recounted in one batch agree with one rollout at a time.
    thetas = [task.x0, theta, 30.0 * task.bounds[1]]  # the last one drops the pole
    single = [rollout_cost(t, "simulator", dmp="published", return_fallen=True)[1] for t in thetas]
    assert single == [False, False, True]
    assert task.falls([], thetas) == {"robot": 0, "simulator": 1}


def test_synthetic_noise_is_one_stream_in_call_order() -> None:
    task = _build("synthetic", seed=2)
    stream = np.random.default_rng([2, task.dim, 0, 7])
    a, b = _points(task)[1:]
    observed = [task.real(a), task.sim(b), task.real(a)]
    objective = task.objective
    closed_form = [
        objective.f(a) + 0.1 * stream.standard_normal(),
        objective.f(b) + objective.gap(b) + 0.1 * stream.standard_normal(),
        objective.f(a) + 0.1 * stream.standard_normal(),
    ]
    assert observed == pytest.approx(closed_form, abs=1e-12)
    assert observed[0] != observed[2]  # not per-θ: the stream moved on


def test_simulator_only_counts_the_simulator_and_scores_reality() -> None:
    task = _build("pendulum")
    view = SimulatorOnly(task)
    theta = _points(task)[1]
    assert view.real(theta) == task.sim(theta) == view.sim(theta)
    assert view.score(theta) == task.score(theta)
    assert (view.dim, view.direction) == (task.dim, task.direction)
    assert np.array_equal(view.x0, task.x0)


class _Box:
    name = "box"
    direction = "maximize"
    dim = 2
    x0 = np.array([0.5, 0.5])
    bounds = (np.zeros(2), np.ones(2))

    def real(self, theta):
        return 0.0

    sim = score = real


def test_check_task_rejects_inconsistent_tasks() -> None:
    assert check_task(_Box()).dim == 2
    outside = _Box()
    outside.x0 = np.array([0.5, 1.5])
    with pytest.raises(ShapeError, match="outside the box"):
        check_task(outside)
    short = _Box()
    short.x0 = np.array([0.5])
    with pytest.raises(ShapeError, match="x0 must be 2 finite numbers"):
        check_task(short)
    backwards = _Box()
    backwards.direction = "up"
    with pytest.raises(ValueError, match="direction"):
        check_task(backwards)
    with pytest.raises(TypeError, match="lacks"):
        check_task(object())  # type: ignore[arg-type]


def test_registry_rejects_unknown_and_duplicate_names() -> None:
    with pytest.raises(ValueError, match="unknown task 'nope'"):
        make_task("nope")
    with pytest.raises(ValueError, match="already registered"):
        register_task("pendulum", TaskEntry("x:y", "dup"))


def test_a_switch_returns_its_choices_maps_its_earlier_names_and_names_itself_in_errors() -> None:
    colour: Switch[Literal["red", "blue"]] = Switch(
        "colour", Literal["red", "blue"], {"crimson": "red"}
    )
    assert [colour.check(v) for v in ("red", "blue", "crimson")] == ["red", "blue", "red"]
    with pytest.raises(
        ValueError,
        match=r"^colour must be one of \('red', 'blue'\) \(earlier spellings accepted: "
        r"'crimson' for 'red'\), got 'green'$",
    ):
        colour.check("green")
    with pytest.raises(ValueError, match=r"^shade must be one of \('dark',\), got 'red'$"):
        Switch("shade", Literal["dark"]).check("red")
