"""The first queries of every optimizer for a fixed seed, pinned to recorded values.

The contract tests check that a run repeats itself within one version; this file checks that it
repeats across versions: a refactoring that changes what a method asks (another random draw, a
different start for the acquisition maximizer) fails here. The recorded values
(`data/pinned_queries.json`) are written by running this file as a script
(`PYTHONPATH=src python tests/optimizers/test_pinned_queries.py [METHOD ...]`), which is only
right when a change of the queries is intended.

Across machines the queries of most methods agree to ~1e-13 (another BLAS kernel changes only
the last bits), and they are compared at 1e-9. A few methods maximize an acquisition with
exactly tied optima, so the last bits of the linear algebra decide which optimum is returned
and the whole run after it differs (:data:`TIED`). For those only the prefix before the tie
and the structure (source, role, update of every query) are compared with the recorded file;
the values are compared bit-exactly with a reference that the first run on each machine and
BLAS configuration records in pytest's cache (`pytest --cache-clear` forgets it, as does an
intended change of the queries).
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from simtune.optimizers import METHODS, make_optimizer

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
    "s-hci-gibo-price": (
        "s-hci-gibo",
        {
            **GP,
            **CHEAP,
            "sim_lengthscale": LENGTHSCALE,
            "sim_outputscale": 0.2,
            "max_sim_queries_per_step": 2,
            "sim_price": 0.01,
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


# name: (queries compared with the recorded file, why the rest cannot be).
TIED: dict[str, tuple[int, str]] = {
    "mpd": (1, "the first query after x0 maximizes an acquisition symmetric about theta* (mu = 0)"),
    "la-minucb": (2, "the look-ahead bound's maximizer is tied between mirrored candidates"),
    "la-minucb-autograd": (2, "as la-minucb"),
}


def machine_key() -> str:
    """What decides the last bits of the linear algebra: CPU, BLAS builds and their settings."""
    import scipy.linalg  # noqa: F401  (loads scipy's BLAS, so that it is listed)
    import torch
    from threadpoolctl import threadpool_info

    cpu = ""
    if Path("/proc/cpuinfo").exists():
        lines = Path("/proc/cpuinfo").read_text(errors="replace").splitlines()
        cpu = next((line for line in lines if line.startswith(("model name", "CPU part"))), "")
    libraries = sorted(
        {
            f"{lib.get('internal_api')} {lib.get('version')} {lib.get('architecture')}"
            for lib in threadpool_info()
        }
    )
    facts = [
        platform.machine(),
        cpu,
        np.__version__,
        torch.__version__,
        *libraries,
        *(f"{name}={os.environ.get(name, '')}" for name in BLAS_VARIABLES),
    ]
    return hashlib.sha256("\n".join(facts).encode()).hexdigest()[:16]


BLAS_VARIABLES = ("OPENBLAS_CORETYPE", "MKL_CBWR", "MKL_ENABLE_INSTRUCTIONS", "MKL_DEBUG_CPU_TYPE")


def objective(theta: np.ndarray) -> float:
    x = np.asarray(theta, dtype=np.float64)
    return float(np.exp(-np.sum((x - [0.65, 0.35, 0.5]) ** 2) / 0.1) + 0.2 * np.sin(3.0 * x[0]))


def simulator(theta: np.ndarray) -> float:
    return objective(theta) + 0.1 * float(np.cos(2.0 * theta[1]))


def record(name: str) -> dict[str, Any]:
    """The first `ASKS` queries (told the objective or simulator) and the recommendation."""
    method, settings = CASES[name]
    optimizer = make_optimizer(method, x0=X0, seed=5, **settings)
    queries = []
    for _ in range(ASKS):
        query = optimizer.ask()
        queries.append([query.source, query.role, query.update, query.theta.tolist()])
        optimizer.tell(query, (objective if query.source == "real" else simulator)(query.theta))
    return {"queries": queries, "theta": optimizer.theta.tolist()}


def test_every_method_is_pinned() -> None:
    assert {method for method, _ in CASES.values()} == set(METHODS)
    assert set(json.loads(PINNED.read_text())) == set(CASES)


def test_the_tied_methods_are_pinned_methods() -> None:
    assert set(TIED) <= set(CASES)
    assert all(1 <= prefix < ASKS for prefix, _ in TIED.values())


@pytest.mark.parametrize("name", sorted(CASES))
def test_the_first_queries_match_the_recorded_ones(
    name: str, request: pytest.FixtureRequest
) -> None:
    expected = json.loads(PINNED.read_text())[name]
    actual = record(name)
    assert [q[:3] for q in actual["queries"]] == [q[:3] for q in expected["queries"]]
    values = np.array([q[3] for q in actual["queries"]])
    recorded = np.array([q[3] for q in expected["queries"]])
    if name not in TIED:
        # Not bit-exact: the recorded values must survive another BLAS; any change of a random
        # draw or an acquisition start moves the queries by far more than this.
        np.testing.assert_allclose(values, recorded, atol=1e-9, rtol=0)
        np.testing.assert_allclose(actual["theta"], expected["theta"], atol=1e-9, rtol=0)
        return
    prefix, _ = TIED[name]
    np.testing.assert_allclose(values[:prefix], recorded[:prefix], atol=1e-9, rtol=0)
    # Bit-exact on one machine: the first run there records the reference.
    key = f"simtune/pinned-queries/{machine_key()}/{name}"
    cache = getattr(request.config, "cache", None)
    if cache is None:  # run with -p no:cacheprovider: a second run must repeat the first
        assert record(name) == actual, f"{name}: a same-seed run asked different queries"
        return
    reference = cache.get(key, None)
    if reference is None:
        cache.set(key, actual)
    else:
        assert actual == reference, f"{name}: the queries changed on this machine ({key})"


if __name__ == "__main__":
    import sys

    # Arguments: re-record only these methods (an intended change of their queries).
    names = sys.argv[1:] or sorted(CASES)
    pinned = json.loads(PINNED.read_text()) if PINNED.exists() else {}
    pinned.update({name: record(name) for name in names})
    PINNED.write_text(json.dumps(dict(sorted(pinned.items())), indent=1) + "\n")
