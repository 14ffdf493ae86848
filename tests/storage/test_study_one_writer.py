"""One writer per study (issue 29): while a live runner holds the lease, no other writer may
tell, fail or change the budget of its study (a second terminal's tell would race the rollout),
and a runner whose lease was taken over commits nothing (a fencing token). In process, with a
real SQLite file; the lease rows are what a runner on another host would have written."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

import pytest
from study_helpers import drive, evaluate, make_hci

import simtune
from simtune.storage import Study, StudyBusyError
from simtune.storage.export import stored_studies, to_json


def _put_lease(path: Path, *, owner: str = "someone", host: str = "robot-pc", age: float = 1.0):
    connection = sqlite3.connect(path)
    with connection:
        connection.execute(
            "INSERT OR REPLACE INTO leases (study_id, owner, pid, host, acquired_at, heartbeat) "
            "VALUES (1, ?, 4242, ?, '2026-01-01', ?)",
            (owner, host, time.time() - age),
        )
    connection.close()


def _exported(path: Path) -> dict:
    return to_json(stored_studies(path, "t")[0])


@pytest.fixture
def store(tmp_path: Path) -> Path:
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "t", make_hci(), budget=6) as study:
        drive(study, 2)
        study.ask()  # query 2 pending, as while a runner evaluates it
    return path


def test_tell_fail_and_budget_are_refused_while_another_runner_holds_the_lease(store):
    _put_lease(store)
    before = _exported(store)
    with Study.load(store, "t") as study:
        pending = study.pending
        assert pending is not None
        with pytest.raises(StudyBusyError, match="being run by PID 4242 on host robot-pc"):
            study.tell(pending.id, 0.123)
        with pytest.raises(StudyBusyError, match="Nothing was written"):
            study.fail(pending.id, "operator e-stop")
        with pytest.raises(StudyBusyError, match="change its budget"):
            study.set_budget(9)
        # The refused tell left the object usable and in the file's state.
        assert study.pending is not None and study.pending.id == pending.id
    assert _exported(store) == before


def test_a_stale_lease_of_another_host_does_not_block_a_tell(store):
    from simtune.storage.lease import STALE_AFTER

    _put_lease(store, age=STALE_AFTER + 30)
    with Study.load(store, "t") as study:
        pending = study.pending
        assert pending is not None
        study.tell(pending.id, evaluate(pending))
        assert study.trial(pending.id).state == "told"


def test_a_runner_whose_lease_was_taken_over_commits_nothing(store):
    """The fencing token: the runner's tell checks, in its write transaction, that the lease
    row is still its own; a runner that was paused and taken over stops without writing."""
    taken = []

    with Study.load(store, "t") as study:

        def robot(theta):
            if not taken:
                # Another runner takes the lease while this one evaluates.
                _put_lease(store, owner="the-new-runner")
                taken.append(True)
            return float(sum(theta))

        before = _exported(store)
        with pytest.raises(StudyBusyError, match="taken over by PID 4242"):
            study.optimize(robot, budget=6)
    after = _exported(store)
    assert after["trials"] == before["trials"]  # query 2 still pending, nothing told


def test_the_runner_itself_writes_while_it_holds_the_lease(tmp_path: Path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "t", make_hci(), budget=4) as study:
        result = study.optimize(lambda theta: float(sum(theta)), budget=4)
        assert result.n_real == 4
        study.set_budget(5)  # after the run: no lease, no other runner
    assert isinstance(result, simtune.Result)


def test_undo_rename_delete_and_budget_from_python_are_refused_naming_the_runner(store):
    from simtune.storage import edit

    _put_lease(store)
    before = _exported(store)
    holder = "being run by PID 4242 on host robot-pc"
    for attempt in (
        lambda: edit.undo(store, "t"),
        lambda: edit.rename(store, "t", "u"),
        lambda: edit.delete(store, "t"),
        lambda: edit.set_budget(store, "t", 9),
    ):
        with pytest.raises(StudyBusyError, match=holder):
            attempt()
    with Study.load(store, "t") as study, pytest.raises(StudyBusyError, match=holder):
        study.undo()
    assert _exported(store) == before
