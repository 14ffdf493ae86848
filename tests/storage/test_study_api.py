"""Study through the Python API: header, ask/tell/fail, exact resume, re-issue, several studies."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys

import numpy as np
import pytest
import torch
from robot_stub import objective
from study_helpers import (
    assert_same_theta,
    drive,
    evaluate,
    history,
    make_hci,
    make_shci,
    reference,
    told,
)

import simtune
from simtune.storage import BudgetExhaustedError, Study
from simtune.storage.export import stored_studies

BUDGET = 10


def test_header_records_optimizer_seed_versions_and_time(tmp_path):
    optimizer = make_hci()
    with Study.create(tmp_path / "s.sqlite3", "header", optimizer, budget=BUDGET) as study:
        header = study.header
    assert header.method == "hci-gibo"
    assert header.optimizer_class == "HCIGIBO"
    assert header.config == optimizer.config()
    assert header.seed == 3
    assert header.budget == BUDGET
    assert header.direction == "maximize"
    assert set(header.versions) >= {"simtune", "torch", "botorch", "numpy", "python"}
    assert header.versions["torch"] == torch.__version__
    assert header.created_at.endswith("+00:00")


def test_run_interrupted_after_every_event_equals_the_uninterrupted_run(tmp_path):
    expected = reference(make_hci, BUDGET)
    path = tmp_path / "s.sqlite3"
    Study.create(path, "resume", make_hci(), budget=BUDGET).close()
    # Reopen before every single ask and tell: each step starts from a replayed optimizer.
    while True:
        with Study.load(path, "resume") as study:
            if study.budget_left == 0:
                break
            query = study.ask()
        with Study.load(path, "resume") as study:
            assert study.ask() == query  # the asked query is re-issued unchanged
            study.tell(query.id, evaluate(query))
    with Study.load(path, "resume") as study:
        assert told(study) == history(expected)
        assert_same_theta(study.theta, expected.theta)
        assert study.n_real == BUDGET


def test_loaded_study_asks_the_same_next_query_as_the_live_one(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "next", make_shci()) as live:
        drive(live, 7)
        with Study.load(path, "next") as loaded:
            assert_same_theta(loaded.theta, live.theta)
            assert loaded.trials[-1].to_dict() == live.trials[-1].to_dict()
            assert loaded.ask() == live.ask()  # written once by `loaded`, re-issued to `live`


def test_repeated_ask_of_a_pending_query_writes_nothing(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "pending", make_hci()) as study:
        drive(study, 2)
        first = study.ask()
        events = _count_events(path)
        assert study.ask() == first
        assert study.pending == first
    with Study.load(path, "pending") as study:
        assert study.ask() == first
    assert _count_events(path) == events


def test_query_asked_by_a_killed_process_is_reissued_unchanged(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "killed", make_hci()) as study:
        drive(study, 3)
    code = (
        "import os, sys, json; from simtune.storage import Study; "
        f"q = Study.load({str(path)!r}, 'killed').ask(); "
        "print(json.dumps(q.to_dict()), flush=True); os._exit(9)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 9, out.stderr
    asked = json.loads(out.stdout)
    with Study.load(path, "killed") as study:
        reissued = study.ask()
        assert reissued.to_dict() == asked
        assert study.trial(reissued.id).state == "pending"
        study.tell(reissued.id, 0.25)  # the rollout the robot already did can still be told
        assert study.trial(reissued.id).value == 0.25


def test_failed_query_is_reissued_with_same_theta_and_run_is_unchanged(tmp_path):
    expected = reference(make_hci, BUDGET)
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "fail", make_hci(), budget=BUDGET) as study:
        drive(study, 4)
        failed = study.ask()
        trial = study.fail(failed.id, "e-stop pressed")
        assert trial.state == "failed" and trial.reason == "e-stop pressed"
        retry = study.ask()
        assert retry.id == failed.id + 1 and retry.attempt == 1
        assert_same_theta(retry.theta, failed.theta)
        while study.budget_left:
            drive(study, 1)
    with Study.load(path, "fail") as study:
        assert told(study) == history(expected)  # a failure carries no information
        assert_same_theta(study.theta, expected.theta)
        assert [t.state for t in study.trials].count("failed") == 1


def test_tell_with_the_theta_actually_run_is_stored_and_replayed(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "clipped", make_hci()) as study:
        drive(study, 2)
        query = study.ask()
        ran = query.theta + np.array([0.01, -0.02])
        trial = study.tell(query, 0.1, theta=ran)
        assert_same_theta(trial.theta_run, ran)
        assert_same_theta(trial.theta, query.theta)
        live_theta, live_next = study.theta, study.ask()
    with Study.load(path, "clipped") as study:
        assert_same_theta(study.theta, live_theta)
        assert study.ask() == live_next


def test_several_studies_share_one_file(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "a", make_hci(seed=1)) as a, Study.create(path, "b", make_hci(2)) as b:
        drive(a, 3)
        drive(b, 5)
        drive(a, 2)
    stored = {view.name: view.trials for view in stored_studies(path)}
    assert list(stored) == ["a", "b"]
    assert len([t for t in stored["a"] if t.state == "told"]) == 5
    assert len([t for t in stored["b"] if t.state == "told"]) == 5
    assert Study.load(path, "a").header.seed == 1


def test_budget_is_enforced_and_can_be_raised(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "budget", make_hci(), budget=3) as study:
        drive(study, 3)
        assert study.budget_left == 0
        with pytest.raises(BudgetExhaustedError, match="budget of 3 real evaluations"):
            study.ask()
        study.set_budget(4)
        drive(study, 1)
    with Study.load(path, "budget") as study:
        assert (study.budget, study.budget_left, study.n_real) == (4, 0, 4)


def test_best_and_counts_follow_the_direction(tmp_path):
    optimizer = make_hci(direction="minimize")
    with Study.create(tmp_path / "s.sqlite3", "min", optimizer) as study:
        values = iter([5.0, 2.0, 7.0, 3.0])
        asked = []
        for value in values:
            asked.append(study.ask())
            study.tell(asked[-1], value)
        assert study.best.value == 2.0
        assert study.counts == {"real": 4}
        assert study.n_updates >= 1
        records = study.to_records()
        assert records[0]["theta_0"] == asked[0].theta[0] and records[0]["value"] == 5.0


def test_two_objects_on_one_file_see_each_others_events(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "shared", make_hci()) as first:
        query = first.ask()
        with Study.load(path, "shared") as second:
            first.tell(query, evaluate(query))
            with pytest.raises(simtune.AlreadyToldError):
                second.tell(query, 1.0)  # catches up inside its transaction first
            assert second.trial(query.id).value == evaluate(query)
            assert second.sync() == 0


def test_import_simtune_leaves_storage_and_plotting_unloaded():
    code = (
        "import sys, simtune; loaded = [m for m in ('simtune.storage', 'matplotlib') "
        "if m in sys.modules]; assert not loaded, loaded; "
        "from simtune.storage import Study; assert simtune.Study is Study"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def _count_events(path):
    connection = sqlite3.connect(path)
    try:
        return connection.execute("SELECT COUNT(*) FROM events").fetchone()[0]
    finally:
        connection.close()


def test_optimize_with_storage_creates_resumes_and_extends(tmp_path):
    path = str(tmp_path / "runs.sqlite3")
    calls = []

    def robot(theta):
        calls.append(theta)
        if len(calls) == 5:
            raise RuntimeError("encoder glitch")
        return objective(theta.tolist())

    with pytest.raises(simtune.EvaluationError, match="encoder glitch"):
        simtune.optimize(make_hci(), robot, budget=BUDGET, storage=path, study="opt")
    result = simtune.optimize(make_hci(), robot, budget=BUDGET, storage=path, study="opt")
    expected = reference(make_hci, BUDGET)
    assert history(result) == history(expected)
    assert_same_theta(result.theta, expected.theta)
    assert len(calls) == BUDGET + 1  # the failed call, then every evaluation exactly once

    again = simtune.optimize(make_hci(), robot, budget=BUDGET, storage=path, study="opt")
    assert len(calls) == BUDGET + 1 and history(again) == history(expected)

    longer = simtune.optimize(
        make_hci(), robot, budget=BUDGET + 3, storage=path, study="opt", progress=True
    )
    assert history(longer) == history(reference(make_hci, BUDGET + 3))
    with Study.load(path, "opt") as study:
        assert study.budget == BUDGET + 3
        assert [t.reason for t in study.trials if t.state == "failed"] == [
            "RuntimeError: encoder glitch"
        ]
    with pytest.raises(ValueError, match="needs study=NAME"):
        simtune.optimize(make_hci(), robot, budget=BUDGET, storage=path)


def test_create_with_load_if_exists_creates_then_resumes_the_same_study(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "s", make_hci(), budget=BUDGET, load_if_exists=True) as study:
        drive(study, 3)
        expected = told(study)
        pending = study.ask()
    # The second call resumes: the told events are replayed, the budget is not applied again.
    with Study.create(path, "s", make_hci(), budget=99, load_if_exists=True) as study:
        assert told(study) == expected
        assert study.budget == BUDGET
        assert study.ask() == pending
    # Without it, an existing name is still refused; a differently configured optimizer too.
    with pytest.raises(simtune.storage.StudyExistsError):
        Study.create(path, "s", make_hci())
    with pytest.raises(simtune.storage.ConfigMismatchError):
        Study.create(path, "s", make_hci(seed=4), load_if_exists=True)
