"""Everyday commands (issue 12): undo, rename, set-budget, delete, and `run` progress lines."""

from __future__ import annotations

import json
import os
import pty
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from study_helpers import (
    cli_env,
    drive,
    evaluate,
    make_hci,
    simtune_cli,
    simtune_main,
    stub_command,
    told,
    write_config,
)

from simtune.errors import ReplayError
from simtune.storage import NothingToUndoError, Study
from simtune.storage.export import stored_studies, to_json

RUN = [sys.executable, "-m", "simtune", "study", "run", "t"]


def file_bytes(path: Path) -> tuple[bytes, bytes]:
    wal = Path(f"{path}-wal")
    return path.read_bytes(), wal.read_bytes() if wal.exists() else b""


@pytest.fixture
def cli(capsys):
    """`simtune study ARGS --storage PATH` in this process (`run_cli` for a real process)."""

    def run(*args, path):
        return simtune_main(capsys, "study", *args, "--storage", path)

    return run


def run_cli(*args, path):
    return simtune_cli("study", *args, "--storage", path)


@pytest.fixture
def store(tmp_path):
    """Two studies: 't' (CLI config, 2 told) and 'other' (untouched)."""
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "t", make_hci(), budget=6) as study:
        drive(study, 2)
    Study.create(path, "other", make_hci(), budget=2).close()
    return path


def test_undo_takes_back_a_mistyped_value_and_keeps_it_in_the_log(store, tmp_path, cli):
    twin = tmp_path / "twin.sqlite3"
    with Study.create(twin, "t", make_hci(), budget=6) as study:
        drive(study, 3)
        expected = told(study), study.theta.tolist()
    with Study.load(store, "t") as study:
        query = study.ask()
    assert cli("tell", "t", str(query.id), "83", path=store).returncode == 0  # meant 0.83...
    undone = cli("undo", "t", path=store)
    assert undone.returncode == 0, undone.stderr
    assert f"retracted the value 83.0 of query {query.id}" in undone.stdout
    status = json.loads(cli("status", "t", "--json", path=store).stdout)
    assert status["pending"]["id"] == query.id and status["evaluations"]["told"] == {"real": 2}
    assert cli("tell", "t", str(query.id), repr(evaluate(query)), path=store).returncode == 0
    with Study.load(store, "t") as study:
        assert (told(study), study.theta.tolist()) == expected
    # The retracted tell is still in the file, marked, and in the export.
    connection = sqlite3.connect(store)
    rows = connection.execute(
        "SELECT query_id, value FROM events WHERE retracted_at IS NOT NULL"
    ).fetchall()
    connection.close()
    assert rows == [(query.id, 83.0)]
    exported = json.loads(cli("export", "t", path=store).stdout)
    assert [(r["query_id"], r["value"]) for r in exported["retracted"]] == [(query.id, 83.0)]


def test_undo_rescues_a_study_whose_last_value_breaks_replay(store, cli):
    connection = sqlite3.connect(store)
    with connection:  # what an older simtune accepted: a told 1e308
        connection.execute("UPDATE events SET value = 1e308 WHERE kind = 'tell' AND seq = 4")
    connection.close()
    with pytest.raises(ReplayError):
        Study.load(store, "t")
    assert cli("undo", "t", path=store).returncode == 0
    with Study.load(store, "t") as study:
        assert study.n_real == 1 and study.pending.id == 1
        drive(study, 1)


def test_undo_in_one_process_is_seen_by_another(store):
    with Study.load(store, "t") as first, Study.load(store, "t") as second:
        trial = first.undo()
        assert trial.id == 1 and trial.state == "told"
        assert first.pending.id == 1
        second.sync()
        assert second.pending.id == 1 and second.n_real == 1
        second.tell(1, 0.25)
        first.sync()
        assert first.n_real == 2 and first.trial(1).value == 0.25


def test_nothing_to_undo_is_refused_without_writing(store, cli):
    with Study.load(store, "other") as study:
        with pytest.raises(NothingToUndoError, match="no told value to undo"):
            study.undo()
    before = file_bytes(store)
    result = cli("undo", "other", path=store)
    assert result.returncode == 1 and "no told value to undo" in result.stderr
    assert file_bytes(store) == before


def test_rename_and_its_refusals(store, cli):
    before = file_bytes(store)
    for args, message in [
        (["rename", "t", "other"], "a study named 'other' already exists"),
        (["rename", "t", "bad name"], "study name must be"),
        (["rename", "missing", "x"], "no study named 'missing'"),
    ]:
        result = cli(*args, path=store)
        assert result.returncode == 1 and message in result.stderr, result.stderr
        assert file_bytes(store) == before
    assert cli("rename", "t", "pole-v2", path=store).returncode == 0
    assert [view.name for view in stored_studies(store)] == ["pole-v2", "other"]
    with Study.load(store, "pole-v2") as study:
        assert study.n_real == 2


def test_set_budget_and_its_refusals(store, cli):
    before = file_bytes(store)
    for bad in ("-1", "ten", "1e3", str(2**64)):
        result = cli("set-budget", "t", bad, path=store)
        assert result.returncode == 1, result.stderr
        assert "N must be" in result.stderr or "budget must be" in result.stderr, result.stderr
        assert file_bytes(store) == before
    assert cli("set-budget", "t", "9", path=store).returncode == 0
    assert stored_studies(store, "t")[0].budget == 9
    assert cli("set-budget", "t", "unlimited", path=store).returncode == 0
    assert stored_studies(store, "t")[0].budget is None


def test_delete_needs_confirmation(store, cli):
    before = file_bytes(store)
    refused = cli("delete", "t", path=store)  # stdin is not a terminal here
    assert refused.returncode == 1 and "pass --yes" in refused.stderr
    assert file_bytes(store) == before
    deleted = cli("delete", "t", "--yes", path=store)
    assert deleted.returncode == 0, deleted.stderr
    assert [view.name for view in stored_studies(store)] == ["other"]
    assert cli("status", "t", path=store).returncode == 1
    with Study.load(store, "other") as study:
        assert study.trials == []


@pytest.mark.parametrize(
    "args",
    [["undo", "t"], ["rename", "t", "u"], ["set-budget", "t", "3"], ["delete", "t", "--yes"]],
)
def test_edits_are_refused_while_a_runner_holds_the_study(store, args):
    connection = sqlite3.connect(store)
    with connection:
        connection.execute(
            "INSERT INTO leases (study_id, owner, pid, host, acquired_at, heartbeat) "
            "VALUES (1, 'runner', ?, ?, 'now', ?)",
            (os.getpid(), socket.gethostname(), time.time()),
        )
    connection.close()
    before = to_json(stored_studies(store, "t")[0])
    result = run_cli(*args, path=store)  # a process of its own: the lease holds this PID
    assert result.returncode == 1
    assert f"is being run by PID {os.getpid()}" in result.stderr
    assert to_json(stored_studies(store, "t")[0]) == before


def test_run_prints_a_line_when_each_evaluation_starts(tmp_path):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 2)
    assert run_cli("create", "t", "--config", config, path=path).returncode == 0
    run = run_cli("run", "t", "--real-cmd", stub_command(), "--json", path=path)
    assert run.returncode == 0, run.stderr
    events = [json.loads(line) for line in run.stdout.splitlines()]
    assert [e["event"] for e in events] == ["start", "tell", "start", "tell", "summary"]
    assert [e["id"] for e in events[:4]] == [0, 0, 1, 1]
    assert all(e["seconds"] >= 0 for e in events if e["event"] == "tell")
    assert run_cli("set-budget", "t", "3", path=path).returncode == 0
    text = run_cli("run", "t", "--real-cmd", stub_command(), path=path)
    assert text.returncode == 0, text.stderr
    first, second = text.stdout.splitlines()[:2]
    assert first.startswith("query 2 real update") and "evaluating theta [" in first
    assert second.startswith("[real 3/3] query 2 real") and second.endswith(" s)")


def test_undo_also_retracts_the_query_asked_after_the_wrong_value(store, tmp_path):
    twin = tmp_path / "twin.sqlite3"
    with Study.create(twin, "t", make_hci(), budget=6) as study:
        drive(study, 4)
        expected = told(study), study.theta.tolist()
    with Study.load(store, "t") as study:
        query = study.ask()
        study.tell(query.id, -50.0)  # wrong
        asked_after = study.ask()  # computed from the wrong value
        assert study.undo().value == -50.0
        assert study.pending.id == query.id
        study.tell(query.id, evaluate(query))
        again = study.ask()  # the same id as the retracted ask, another theta
        assert again.id == asked_after.id
        assert again.theta.tolist() != asked_after.theta.tolist()
        study.tell(again.id, evaluate(again))
    with Study.load(store, "t") as study:
        assert (told(study), study.theta.tolist()) == expected
        assert [event.kind for event in stored_studies(store, "t")[0].retracted] == ["tell", "ask"]


def test_run_shows_the_elapsed_time_on_a_terminal(tmp_path):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 1)
    assert run_cli("create", "t", "--config", config, path=path).returncode == 0
    leader, follower = pty.openpty()
    try:
        process = subprocess.Popen(
            [*RUN, "--storage", str(path), "--real-cmd", stub_command("--sleep", "2.5")],
            stdout=subprocess.DEVNULL,
            stderr=follower,
            env=cli_env(),
        )
        os.close(follower)
        output = b""
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:  # the terminal closed: the run ended
                break
            if not chunk:
                break
            output += chunk
        assert process.wait(timeout=120) == 0
    finally:
        os.close(leader)
    assert b"query 0 running for 1 s" in output, output
