"""`Study.optimize`, the storing loop: same queries as in memory, failures stored and retried
in place. Oracle: the uninterrupted in-memory run with the same seed (`reference`)."""

from __future__ import annotations

import numpy as np
import pytest
from robot_stub import objective
from study_helpers import history, make_hci, reference, told

import simtune
from simtune.sources import QuerySource
from simtune.storage import Study

BUDGET = 6


def robot(theta: np.ndarray) -> float:
    return objective(theta.tolist())


def test_study_optimize_makes_the_in_memory_run(tmp_path):
    with Study.create(tmp_path / "s.sqlite3", "same", make_hci(), budget=BUDGET) as study:
        result = study.optimize(robot)
        assert told(study) == history(reference(make_hci, BUDGET)) == history(result)
        np.testing.assert_array_equal(result.theta, study.theta)


def test_failures_are_stored_and_retried_with_the_same_theta(tmp_path):
    calls = []

    def flaky(query):
        calls.append(query)
        if len(calls) in (3, 4):
            raise RuntimeError("cable unplugged")
        return robot(query.theta)

    seen = []
    with Study.create(tmp_path / "s.sqlite3", "retry", make_hci(), budget=BUDGET) as study:
        study.optimize(
            QuerySource(flaky), retries=2, on_failure=lambda *args: seen.append(args[1:])
        )
        failed = [t for t in study.trials if t.state == "failed"]
        assert [t.attempt for t in failed] == [0, 1]
        assert [t.reason for t in failed] == ["RuntimeError: cable unplugged"] * 2
        assert seen == [("RuntimeError: cable unplugged", True)] * 2
        # The retry is the failed point itself, so the told run is the uninterrupted one.
        assert told(study) == history(reference(make_hci, BUDGET))


def test_a_run_that_runs_out_of_retries_stops_and_the_next_run_continues(tmp_path):
    path = tmp_path / "s.sqlite3"
    Study.create(path, "stop", make_hci(), budget=BUDGET).close()

    calls = []

    def broken_after_two(theta):
        calls.append(theta)
        if len(calls) > 2:
            raise RuntimeError("e-stop")
        return robot(theta)

    with Study.load(path, "stop") as study:
        with pytest.raises(simtune.EvaluationError, match="e-stop") as info:
            study.optimize(broken_after_two, retries=1)
        assert info.value.result.n_real == 2
        assert [t.state for t in study.trials][-2:] == ["failed", "failed"]
    with Study.load(path, "stop") as study:
        study.optimize(robot)
        assert told(study) == history(reference(make_hci, BUDGET))


def test_a_study_without_a_budget_needs_one_to_run(tmp_path):
    with Study.create(tmp_path / "s.sqlite3", "open", make_hci()) as study:
        with pytest.raises(ValueError, match="has no budget; set one before running it"):
            study.optimize(robot)
        result = study.optimize(robot, budget=2)
        assert result.n_real == 2 and study.budget == 2
