"""The generic trial runner on a closed-form task.

Oracles: the optimizer's own history (every real value is recorded, the scores are the task's
score of the incumbents), and an uninterrupted run (a trial resumed from its study continues
exactly where the stored one stopped).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from simtune.experiments.trials import record_from_guesses, run_trial


class Quadratic:
    """f(θ) = −‖θ − 0.7‖², the simulator −‖θ − 0.65‖², with seeded noise on the real one."""

    name = "quadratic"
    direction = "maximize"
    dim = 2
    x0 = np.full(2, 0.3)
    bounds = (np.zeros(2), np.ones(2))

    def score(self, theta: np.ndarray) -> float:
        return -float(np.sum((np.asarray(theta) - 0.7) ** 2))

    def real(self, theta: np.ndarray) -> float:
        rng = np.random.default_rng(abs(hash(np.asarray(theta).tobytes())) % 2**32)
        return self.score(theta) + 0.01 * float(rng.standard_normal())

    def sim(self, theta: np.ndarray) -> float:
        return -float(np.sum((np.asarray(theta) - 0.65) ** 2))


CONFIG = {"lengthscale": 0.3, "outputscale": 1.0, "noise": 1e-4, "seed": 0}


@pytest.mark.parametrize("method", ["gibo", "s-hci-gibo"])
def test_record_has_a_score_per_real_evaluation(method: str) -> None:
    config = dict(CONFIG)
    if method == "s-hci-gibo":
        config.update(sim_lengthscale=0.5, sim_outputscale=0.1, max_sim_queries_per_step=2)
    record = run_trial(Quadratic(), method, config, budget=6)
    assert record.n_real == 6 and len(record.values) == 6
    assert len(record.scores) == 7 and len(record.thetas) == 7
    assert record.scores[0] == Quadratic().score(Quadratic.x0)
    assert record.scores == [Quadratic().score(np.array(t)) for t in record.thetas]
    assert (record.n_sim > 0) == (method == "s-hci-gibo")


def test_stored_trial_resumes_where_it_stopped(tmp_path: Path) -> None:
    storage = str(tmp_path / "studies.sqlite3")
    whole = run_trial(Quadratic(), "gibo", CONFIG, budget=6)
    run_trial(Quadratic(), "gibo", CONFIG, budget=3, storage=storage, study="t")
    resumed = run_trial(Quadratic(), "gibo", CONFIG, budget=6, storage=storage, study="t")
    assert resumed.scores == whole.scores and resumed.values == whole.values


def test_record_from_guesses_checks_lengths() -> None:
    with pytest.raises(ValueError, match="one guess more"):
        record_from_guesses(Quadratic(), "x", [Quadratic.x0], [0.0], 0.0)


def test_keywords_go_through_the_methods_config_with_the_tasks_bounds_and_direction() -> None:
    from simtune.experiments.trials import execute_trial, task_config
    from simtune.optimizers import ARS, GIBO

    config = task_config(Quadratic(), "gibo", CONFIG)
    assert type(config) is GIBO.Config
    assert config.bounds == Quadratic.bounds and config.direction == "maximize"
    assert config.lengthscale == 0.3
    unbounded = task_config(Quadratic(), "gibo", {**CONFIG, "bounds": None})
    assert unbounded.bounds is None  # the keywords override the task's
    ars = task_config(Quadratic(), "ars", {"nu": 0.1})
    assert ars.arguments() == {
        **ARS.Config(nu=0.1).arguments(),
        "bounds": Quadratic.bounds,
        "direction": "maximize",
    }
    with pytest.raises(ValueError, match="eta must be a positive"):
        task_config(Quadratic(), "gibo", {**CONFIG, "eta": -1.0})
    with pytest.raises(TypeError, match=r"\['eta'\] \(eta: .*method 'minucb' takes"):
        task_config(Quadratic(), "minucb", {**CONFIG, "eta": 0.2})
    with pytest.raises(ValueError, match="unknown method 'bo'"):
        task_config(Quadratic(), "bo", CONFIG)
    from_keywords = execute_trial(Quadratic(), "gibo", CONFIG, budget=5).optimizer
    from_config = execute_trial(Quadratic(), "gibo", config, budget=5).optimizer
    assert from_config.config() == from_keywords.config()
    assert [q.theta.tolist() for q, _ in from_config.history] == [
        q.theta.tolist() for q, _ in from_keywords.history
    ]
