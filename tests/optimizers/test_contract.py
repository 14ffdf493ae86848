"""The ask/tell contract, checked for every optimizer in `simtune.optimizers.METHODS`.

Each method runs on a smooth 2-d function in [0, 1]² with a tiny budget and cheap settings.
Oracles: the contract itself (idempotent asks, rejected tells change nothing, exact budgets),
a second run with the same seed, a rebuild by name from the JSON round trip of `config()`
(`make_optimizer(method, **config)`, what a study does), and the
identity "minimizing −f asks exactly the queries of maximizing f".
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import simtune
from simtune.optimizers import METHODS, Optimizer, make_optimizer

DIM = 2
BUDGET = 4
LENGTHSCALE = [0.3, 0.4]
BOUNDS = ([0.0, 0.0], [1.0, 1.0])
X0 = [0.5, 0.5]

# Cheap but representative settings per method (every one keeps its default algorithm).
SETTINGS: dict[str, dict[str, Any]] = {
    "gibo": {"lengthscale": LENGTHSCALE, "bounds": BOUNDS, "num_restarts": 2, "raw_samples": 16},
    "hci-gibo": {
        "lengthscale": LENGTHSCALE,
        "bounds": BOUNDS,
        "num_restarts": 2,
        "raw_samples": 16,
    },
    "s-hci-gibo": {
        "lengthscale": LENGTHSCALE,
        "bounds": BOUNDS,
        "sim_lengthscale": LENGTHSCALE,
        "sim_outputscale": 0.2,
        "max_sim_queries_per_step": 2,
        "num_restarts": 2,
        "raw_samples": 16,
    },
    "ars": {"nu": 0.05, "bounds": BOUNDS},
    "ei-bo": {"lengthscale": LENGTHSCALE, "bounds": BOUNDS, "num_restarts": 2, "raw_samples": 16},
    "crbo": {"lengthscale": LENGTHSCALE, "bounds": BOUNDS, "num_restarts": 2, "raw_samples": 32},
    "turbo": {"lengthscale": LENGTHSCALE, "bounds": BOUNDS, "n_candidates": 64},
    "les": {
        "lengthscale": LENGTHSCALE,
        "bounds": BOUNDS,
        "num_path_samples": 4,
        "num_descent_steps": 8,
        "num_restarts": 2,
        "raw_samples": 8,
    },
    "mpd": {"lengthscale": LENGTHSCALE, "bounds": BOUNDS, "num_restarts": 2, "raw_samples": 16},
    "minucb": {"lengthscale": LENGTHSCALE, "bounds": BOUNDS, "num_restarts": 2, "raw_samples": 16},
    "la-minucb": {
        "lengthscale": LENGTHSCALE,
        "bounds": BOUNDS,
        "num_restarts": 2,
        "raw_samples": 16,
    },
}


def test_every_registered_method_is_covered() -> None:
    assert set(SETTINGS) == set(METHODS)
    for name, cls in METHODS.items():
        assert cls.method == name


def objective(theta: np.ndarray) -> float:
    """A smooth bump with a tilt; the maximum lies inside the unit square."""
    x = np.asarray(theta, dtype=np.float64)
    return float(np.exp(-np.sum((x - [0.65, 0.35]) ** 2) / 0.1) + 0.2 * np.sin(3.0 * x[0]))


def simulator(theta: np.ndarray) -> float:
    return objective(theta) + 0.1 * float(np.cos(2.0 * theta[1]))


def make(method: str, **overrides: Any) -> Optimizer:
    return make_optimizer(method, x0=X0, **{**SETTINGS[method], "seed": 3, **overrides})


def run(optimizer: Optimizer, sign: float = 1.0, budget: int = BUDGET) -> simtune.Result:
    def flip(f: Callable[[np.ndarray], float]) -> Callable[[np.ndarray], float]:
        return lambda theta: sign * f(theta)

    sim = flip(simulator) if "sim" in optimizer.sources else None
    return simtune.optimize(optimizer, flip(objective), sim=sim, budget=budget)


def signature(optimizer: Optimizer) -> list[tuple[Any, ...]]:
    return [
        (q.id, q.source, q.update, q.role, q.theta.tolist(), value)
        for q, value in optimizer.history
    ]


methods = pytest.mark.parametrize("method", sorted(SETTINGS))


@methods
def test_ask_is_idempotent_until_told(method: str) -> None:
    optimizer = make(method)
    first = optimizer.ask()
    assert optimizer.ask() is first
    assert first.theta.shape == (DIM,)
    assert not first.theta.flags.writeable
    optimizer.tell(first, objective(first.theta))
    second = optimizer.ask()
    assert second.id > first.id
    assert optimizer.ask() is second


@methods
def test_rejected_tells_change_nothing(method: str) -> None:
    optimizer = make(method)
    run(optimizer, budget=2)  # reject mid-run, not only on the first query
    pending = optimizer.ask()
    snapshot = (pending.id, pending.theta.copy(), len(optimizer.history))
    rejected: list[tuple[Any, float, type[Exception]]] = [
        (pending.id + 1000, 0.0, simtune.UnknownQueryError),
        (-1, 0.0, simtune.UnknownQueryError),
        (pending, math.nan, simtune.InvalidValueError),
        (pending, math.inf, simtune.InvalidValueError),
        (pending, -math.inf, simtune.InvalidValueError),
    ]
    for query, value, error in rejected:
        with pytest.raises(error):
            optimizer.tell(query, value)
        again = optimizer.ask()
        assert again is pending
        assert (again.id, len(optimizer.history)) == (snapshot[0], snapshot[2])
        np.testing.assert_array_equal(again.theta, snapshot[1])
    optimizer.tell(pending, objective(pending.theta))
    following = optimizer.ask()
    with pytest.raises(simtune.AlreadyToldError):
        optimizer.tell(pending, 0.0)
    assert optimizer.ask() is following


@methods
def test_optimize_stops_at_exactly_the_budget(method: str) -> None:
    optimizer = make(method)
    result = run(optimizer, budget=BUDGET + 1)
    assert result.n_real == BUDGET + 1
    assert sum(1 for q, _ in optimizer.history if q.source == "real") == BUDGET + 1
    assert np.all(np.isfinite(result.theta)) and result.theta.shape == (DIM,)


@methods
def test_same_seed_and_rebuilt_config_reproduce_the_run(method: str) -> None:
    original = make(method)
    config = json.loads(json.dumps(original.config()))
    run(original)
    twin = make(method)
    run(twin)
    rebuilt = make_optimizer(method, **config)
    assert rebuilt.config() == config
    run(rebuilt)
    assert signature(twin) == signature(original)
    assert signature(rebuilt) == signature(original)
    np.testing.assert_array_equal(rebuilt.theta, original.theta)


@methods
def test_minimizing_the_negation_asks_the_same_queries(method: str) -> None:
    maximizer = make(method)
    minimizer = make(method, direction="minimize")
    run(maximizer)
    run(minimizer, sign=-1.0)
    assert [q.theta.tolist() for q, _ in minimizer.history] == [
        q.theta.tolist() for q, _ in maximizer.history
    ]
    assert [v for _, v in minimizer.history] == [-v for _, v in maximizer.history]
    np.testing.assert_array_equal(minimizer.theta, maximizer.theta)
