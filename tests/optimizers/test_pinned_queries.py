"""The first queries of every optimizer for a fixed seed, pinned to recorded values.

The contract tests check that a run repeats itself within one version; this file checks that it
repeats across versions: a refactoring that changes what a method asks (another random draw, a
different start for the acquisition maximizer) fails here. The recorded values
(`data/pinned_queries.json`) are written by running this file as a script
(`PYTHONPATH=src python tests/optimizers/test_pinned_queries.py`), which is only right when a
change of the queries is intended.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from simtune.optimizers import METHODS

PINNED = Path(__file__).with_name("data") / "pinned_queries.json"
DIM = 3
LENGTHSCALE = [0.3, 0.4, 0.35]
BOUNDS = ([0.0] * DIM, [1.0] * DIM)
X0 = [0.5, 0.45, 0.55]
ASKS = 10
CHEAP = {"num_restarts": 2, "raw_samples": 16}
GP = {"lengthscale": LENGTHSCALE, "bounds": BOUNDS}

# name: (method, settings); the variants cover the baselines' alternative code paths.
CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "gibo": ("gibo", {**GP, **CHEAP}),
    "hci-gibo": ("hci-gibo", {**GP, **CHEAP}),
    "s-hci-gibo": (
        "s-hci-gibo",
        {
            **GP,
            **CHEAP,
            "sim_lengthscale": LENGTHSCALE,
            "sim_outputscale": 0.2,
            "max_sim_queries_per_step": 2,
        },
    ),
    "ars": ("ars", {"nu": 0.05, "bounds": BOUNDS}),
    "ei-bo": ("ei-bo", {**GP, **CHEAP}),
    "ei-bo-map": ("ei-bo", {**GP, **CHEAP, "hyperparameters": "map"}),
    "ei-bo-minimize": ("ei-bo", {**GP, **CHEAP, "direction": "minimize"}),
    "ei-bo-botorch": ("ei-bo", {**GP, **CHEAP, "posterior": "botorch"}),
    "crbo": ("crbo", {**GP, "num_restarts": 2, "raw_samples": 32}),
    "crbo-unbounded": ("crbo", {"lengthscale": LENGTHSCALE, "num_restarts": 2, "raw_samples": 32}),
    "crbo-map": ("crbo", {**GP, "num_restarts": 2, "raw_samples": 32, "hyperparameters": "map"}),
    "turbo": ("turbo", {**GP, "n_candidates": 64}),
    "turbo-ei": ("turbo", {**GP, **CHEAP, "acquisition": "ei"}),
    "turbo-pathwise": ("turbo", {**GP, "n_candidates": 64, "sampler": "pathwise", "n_init": 3}),
    "turbo-map": ("turbo", {**GP, "n_candidates": 64, "hyperparameters": "map"}),
    "les": ("les", {**GP, "num_path_samples": 4, "num_descent_steps": 8}),
    "les-continuous": (
        "les",
        {
            **GP,
            "num_path_samples": 4,
            "num_descent_steps": 8,
            "sequence_subsample_size": 4,
            "query": "continuous",
            "num_restarts": 2,
            "raw_samples": 8,
        },
    ),
    "mpd": ("mpd", {**GP, **CHEAP}),
    "minucb": ("minucb", {**GP, **CHEAP}),
    "minucb-autograd": ("minucb", {**GP, **CHEAP, "gradient": "autograd"}),
    "la-minucb": ("la-minucb", {**GP, **CHEAP}),
    "la-minucb-autograd": ("la-minucb", {**GP, **CHEAP, "gradient": "autograd"}),
}


def objective(theta: np.ndarray) -> float:
    x = np.asarray(theta, dtype=np.float64)
    return float(np.exp(-np.sum((x - [0.65, 0.35, 0.5]) ** 2) / 0.1) + 0.2 * np.sin(3.0 * x[0]))


def simulator(theta: np.ndarray) -> float:
    return objective(theta) + 0.1 * float(np.cos(2.0 * theta[1]))


def record(name: str) -> dict[str, Any]:
    """The first `ASKS` queries (told the objective or simulator) and the recommendation."""
    method, settings = CASES[name]
    optimizer = METHODS[method](X0, seed=5, **settings)
    queries = []
    for _ in range(ASKS):
        query = optimizer.ask()
        queries.append([query.source, query.role, query.update, query.theta.tolist()])
        optimizer.tell(query, (objective if query.source == "real" else simulator)(query.theta))
    return {"queries": queries, "theta": optimizer.theta.tolist()}


def test_every_method_is_pinned() -> None:
    assert {method for method, _ in CASES.values()} == set(METHODS)
    assert set(json.loads(PINNED.read_text())) == set(CASES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_first_queries_match_the_recorded_ones(name: str) -> None:
    expected = json.loads(PINNED.read_text())[name]
    actual = record(name)
    assert [q[:3] for q in actual["queries"]] == [q[:3] for q in expected["queries"]]
    # Not bit-exact: the recorded values must survive another BLAS; any change of a random
    # draw or an acquisition start moves the queries by far more than this.
    np.testing.assert_allclose(
        [q[3] for q in actual["queries"]], [q[3] for q in expected["queries"]], atol=1e-9, rtol=0
    )
    np.testing.assert_allclose(actual["theta"], expected["theta"], atol=1e-9, rtol=0)


if __name__ == "__main__":
    PINNED.write_text(json.dumps({name: record(name) for name in sorted(CASES)}, indent=1) + "\n")
