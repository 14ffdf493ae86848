"""The optimization loop: exact budget, free simulators, failures and source resolution."""

from __future__ import annotations

import numpy as np
import pytest

import simtune
from simtune import GIBO, SHCIGIBO, SimulatorPrior, optimize


def bowl(theta: np.ndarray) -> float:
    return float(-np.sum((theta - 0.3) ** 2))


def bowl_sim(theta: np.ndarray) -> float:
    return bowl(theta) + 0.1 * float(np.sin(3 * theta[0]))


def _gibo(**kwargs):
    return GIBO(np.zeros(2), lengthscale=0.4, seed=0, **kwargs)


def _shci(**kwargs):
    config = {
        "lengthscale": 0.4,
        "sim_lengthscale": 0.4,
        "sim_outputscale": 0.2,
        "beta": 0.2,
        "seed": 0,
        "evaluate_incumbent": True,
        **kwargs,
    }
    return SHCIGIBO(np.zeros(2), **config)


@pytest.mark.parametrize("budget", [0, 1, 4, 6])
def test_stops_exactly_at_the_budget(budget: int) -> None:
    calls = []

    def real(theta):
        calls.append(theta)
        return bowl(theta)

    result = optimize(_gibo(), real, budget=budget)
    assert len(calls) == result.n_real == budget
    assert len(result.history) == budget
    np.testing.assert_array_equal(result.theta, result.optimizer.theta)


def test_simulator_evaluations_are_free_and_budget_is_not_overshot() -> None:
    counts = {"real": 0, "sim": 0}

    def real(theta):
        counts["real"] += 1
        return bowl(theta)

    def sim(theta):
        counts["sim"] += 1
        return bowl_sim(theta)

    result = optimize(_shci(), real, sim=sim, budget=5)
    assert counts["real"] == result.n_real == 5
    assert counts["sim"] == result.n_sim > 0
    assert result.history[-1].source == "real"


def test_max_sim_evaluations_caps_simulator_calls() -> None:
    result = optimize(_shci(beta=0.0), bowl, sim=bowl_sim, budget=50, max_sim_evaluations=3)
    assert result.n_sim == 3
    assert result.n_real < 50  # the run stopped at the simulator cap ...
    assert result.stop_reason == "max_sim_evaluations"  # ... and says so
    assert optimize(_shci(), bowl, sim=bowl_sim, budget=3).stop_reason == "budget"


def test_callback_sees_every_evaluation() -> None:
    seen = []
    result = optimize(_shci(), bowl, sim=bowl_sim, budget=4, callback=seen.append)
    assert seen == result.history
    assert all(isinstance(e, simtune.Evaluation) for e in seen)


def test_history_matches_the_optimizer_queries() -> None:
    result = optimize(_gibo(), bowl, budget=5)
    told = result.optimizer.history
    assert [e.id for e in result.history] == [q.id for q, _ in told]
    assert [e.value for e in result.history] == [v for _, v in told]
    assert result.best.value == max(e.value for e in result.history)
    assert result.history[0].to_dict()["source"] == "real"


def test_raising_evaluator_gives_evaluation_error_with_partial_result() -> None:
    calls = []

    def real(theta):
        calls.append(theta)
        if len(calls) == 4:
            raise RuntimeError("robot e-stop pressed")
        return bowl(theta)

    optimizer = _gibo()
    with pytest.raises(simtune.EvaluationError, match="robot e-stop pressed") as info:
        optimize(optimizer, real, budget=10)
    result = info.value.result
    assert result.n_real == 3
    assert "source 'real' at query 3" in str(info.value)
    assert isinstance(info.value.__cause__, RuntimeError)
    # The partial result carries the current guess (one update was completed) ...
    np.testing.assert_array_equal(result.theta, optimizer.theta)
    assert not np.array_equal(result.theta, np.zeros(2))
    # ... and the failed query is still pending: the optimizer can continue where it stopped.
    assert optimizer.ask().id == 3


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), "oops", None])
def test_non_finite_evaluator_value_gives_evaluation_error(bad) -> None:
    calls = []

    def sim(theta):
        calls.append(theta)
        return bad

    with pytest.raises(simtune.EvaluationError, match="source 'sim' at query 1") as info:
        optimize(_shci(), bowl, sim=sim, budget=5)
    assert info.value.result.n_real == 1
    assert info.value.result.n_sim == 0
    assert len(calls) == 1


def test_missing_source_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"queries sources \['sim'\] but no callable was given"):
        optimize(_shci(), bowl, budget=3)


def test_unknown_source_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"sources \['sim'\] are not known to the optimizer"):
        optimize(_gibo(), bowl, sim=bowl_sim, budget=3)
    with pytest.raises(ValueError, match=r"sources \['gazebo'\] are not known"):
        optimize(_shci(), bowl, sims={"sim": bowl_sim, "gazebo": bowl_sim}, budget=3)


def test_sim_and_sims_together_are_rejected() -> None:
    with pytest.raises(ValueError, match="give either sim= or sims=, not both"):
        optimize(_shci(), bowl, sim=bowl_sim, sims={"sim": bowl_sim}, budget=3)


def test_costs_given_to_optimize_must_match_the_optimizer_order() -> None:
    optimizer = SHCIGIBO(
        np.zeros(2),
        lengthscale=0.4,
        seed=0,
        simulators={
            "cheap": SimulatorPrior(0.4, 0.3, cost=1),
            "good": SimulatorPrior(0.4, 0.1, cost=5),
        },
    )
    with pytest.raises(ValueError, match="disagree with the order"):
        optimize(
            optimizer, bowl, sims={"cheap": (bowl_sim, 9.0), "good": (bowl_sim, 1.0)}, budget=2
        )
    result = optimize(
        optimizer, bowl, sims={"cheap": (bowl_sim, 1.0), "good": (bowl_sim, 2.0)}, budget=2
    )
    assert result.n_real == 2


@pytest.mark.parametrize("budget", [-1, 2.5, True, "3"])
def test_invalid_budget_is_rejected(budget) -> None:
    with pytest.raises(ValueError, match="budget must be a non-negative integer"):
        optimize(_gibo(), bowl, budget=budget)


@pytest.mark.parametrize("cap", [-1, 2.5, True, "3"])
def test_invalid_simulator_cap_is_rejected_before_a_study_is_created(cap, tmp_path) -> None:
    store = tmp_path / "s.db"
    with pytest.raises(ValueError, match="max_sim_evaluations must be a non-negative integer"):
        optimize(_shci(), bowl, sim=bowl_sim, budget=3, max_sim_evaluations=cap)
    with pytest.raises(ValueError, match="max_sim_evaluations must be a non-negative integer"):
        optimize(
            _shci(), bowl, sim=bowl_sim, budget=3, max_sim_evaluations=cap, storage=store, study="s"
        )
    assert not store.exists()


def test_minimize_best_is_the_lowest_real_value() -> None:
    optimizer = GIBO(np.zeros(2), lengthscale=0.4, seed=0, direction="minimize")
    result = optimize(optimizer, lambda t: -bowl(t), budget=6)
    assert result.best.value == min(e.value for e in result.history)


def test_equal_costs_given_to_optimize_are_accepted_in_any_order() -> None:
    optimizer = SHCIGIBO(
        np.zeros(2),
        lengthscale=0.4,
        seed=0,
        simulators={"a": SimulatorPrior(0.4, 0.3), "b": SimulatorPrior(0.4, 0.1)},
    )
    result = optimize(optimizer, bowl, sims={"b": (bowl_sim, 1.0), "a": (bowl_sim, 1.0)}, budget=2)
    assert result.n_real == 2
