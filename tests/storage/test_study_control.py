"""An operator's control over a running study (issue 29): `study stop` and `tell --failed` reach
the runner, which ends the rollout and records the failure itself; `study unlock` clears the
lease of a dead runner and refuses a live one; a PID reused by another process (its start time
differs) is not taken for the runner.

Real SQLite files throughout; the lease rows of runners that are not this test's processes are
written with plain sqlite3, as such a runner would have written them. The CLI tests start real
`simtune study run` processes with an evaluator that writes its PID and sleeps.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from robot_stub import objective
from study_helpers import (
    cli_env,
    drive,
    make_hci,
    simtune_cli,
    sleeping_evaluator,
    stub_command,
    wait_for,
    write_config,
)

from simtune.storage import StorageError, Study, StudyBusyError, StudyStoppedError
from simtune.storage.control import request_stop, unlock
from simtune.storage.lease import LeaseHolder, pid_alive, process_start, read_lease
from simtune.storage.schema import open_store

LINUX = Path("/proc/self/stat").exists()


def put_lease(
    path: Path,
    *,
    pid: int,
    host: str | None = None,
    age: float = 1.0,
    owner: str = "someone",
    pid_start: int | None = None,
    evaluator: int | None = None,
) -> None:
    connection = sqlite3.connect(path)
    with connection:
        connection.execute(
            "INSERT OR REPLACE INTO leases (study_id, owner, pid, host, acquired_at, heartbeat, "
            "evaluator_pid, pid_start) VALUES (1, ?, ?, ?, '2026-01-01', ?, ?, ?)",
            (owner, pid, host or socket.gethostname(), time.time() - age, evaluator, pid_start),
        )
    connection.close()


def dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def lease_of(path: Path) -> LeaseHolder | None:
    connection = open_store(path, create=False)
    try:
        return read_lease(connection, 1)
    finally:
        connection.close()


@pytest.fixture
def store(tmp_path: Path) -> Path:
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "t", make_hci(), budget=6) as study:
        drive(study, 1)
    return path


# ---------------------------------------------------------------------- in process
def test_a_failure_declared_during_a_python_rollout_wins_over_its_value_and_ends_the_run(store):
    calls = []

    def robot(theta: np.ndarray) -> float:
        calls.append(theta.tolist())
        if len(calls) == 2:  # another terminal: `simtune study tell t 2 --failed ...`
            reason = "operator e-stop: the arm hit the table"
            asked = request_stop(store, "t", reason, query_id=2)
            assert asked is not None and asked[0].pid == os.getpid() and asked[1] == 2
        return objective(theta.tolist())

    with Study.load(store, "t") as study:
        with pytest.raises(StudyStoppedError, match="recorded as failed: operator e-stop") as stop:
            study.optimize(robot, budget=6)
        assert stop.value.result.n_real == 2  # the one told before this run, and query 1
    with Study.load(store, "t") as study:
        states = [(t.id, t.state, t.reason) for t in study.trials]
        assert states == [
            (0, "told", None),
            (1, "told", None),
            (2, "failed", "operator e-stop: the arm hit the table"),
        ]
        assert study.n_real == 2  # the value the robot returned after the stop was not used
    assert lease_of(store) is None  # the runner gave its lease back


def test_a_plain_stop_keeps_the_value_of_a_rollout_that_returned_and_ends_the_run(store):
    def robot(theta: np.ndarray) -> float:
        assert request_stop(store, "t", "end of the shift") is not None  # `study stop t`
        return objective(theta.tolist())

    with Study.load(store, "t") as study:
        with pytest.raises(StudyStoppedError, match="stopped between rollouts"):
            study.optimize(robot, budget=6)
    with Study.load(store, "t") as study:
        assert [t.state for t in study.trials] == ["told", "told"]
    assert lease_of(store) is None


def test_a_stop_naming_another_query_or_without_a_runner_writes_nothing(store):
    assert request_stop(store, "t", "e-stop") is None  # nobody runs the study
    put_lease(store, pid=os.getpid())
    with Study.load(store, "t") as study:
        study.ask()  # query 1 is the one "being evaluated"
    with pytest.raises(ValueError, match=r"query 5 is not the query .*\(query 1 is\)"):
        request_stop(store, "t", "e-stop", query_id=5)
    with pytest.raises(ValueError, match="needs a reason"):
        request_stop(store, "t", "  ")
    holder = lease_of(store)
    assert holder is not None and holder.stop is None


def test_unlock_clears_a_dead_runners_lease_and_refuses_a_live_one(store):
    put_lease(store, pid=dead_pid(), owner="dead-runner")
    cleared = unlock(store, "t", "dead-runner")
    assert cleared.owner == "dead-runner" and lease_of(store) is None
    put_lease(store, pid=os.getpid(), owner="live-runner")
    with pytest.raises(StudyBusyError, match="is a live process on this host"):
        unlock(store, "t", "live-runner")
    with pytest.raises(StorageError, match="changed meanwhile"):
        unlock(store, "t", "dead-runner")  # the user confirmed another holder
    assert lease_of(store) is not None
    unlock(store, "t", "live-runner", force=True)
    assert lease_of(store) is None
    with pytest.raises(StorageError, match="has no lease"):
        unlock(store, "t", "live-runner")


@pytest.mark.skipif(not LINUX, reason="process start times are read from /proc")
def test_a_reused_pid_is_not_taken_for_the_runner_or_its_evaluator(store):
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        start = process_start(other.pid)
        assert start is not None
        here = socket.gethostname()
        mine = LeaseHolder("o", other.pid, here, "", time.time(), other.pid, start, start)
        reused = LeaseHolder("o", other.pid, here, "", time.time(), other.pid, start - 1, start - 1)
        old = LeaseHolder("o", other.pid, here, "", time.time(), other.pid)  # schema 3: no start
        assert mine.stale_reason() is None and mine.live_evaluator() == other.pid
        assert old.stale_reason() is None and old.live_evaluator() == other.pid
        assert "the PID was reused" in (reused.stale_reason() or "")
        assert reused.live_evaluator() is None
        # A study whose lease holds the reused PID is not blocked.
        put_lease(store, pid=other.pid, pid_start=start - 1, age=0.0)
        with Study.load(store, "t") as study:
            with study.lease() as lease:
                assert lease.note is not None and "the PID was reused" in lease.note
    finally:
        other.kill()
        other.wait()


# ---------------------------------------------------------------------- real processes
def start_run(path: Path, command: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "simtune", "study", "run", "t", "--storage", str(path),
         "--real-cmd", command],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
    )  # fmt: skip


@pytest.fixture
def cli_store(tmp_path: Path) -> Path:
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 2)
    created = simtune_cli("study", "create", "t", "--storage", path, "--config", config)
    assert created.returncode == 0, created.stderr
    return path


@pytest.mark.parametrize("how", ["stop", "tell --failed"])
def test_an_operator_stop_reaches_the_runner_which_ends_the_rollout_and_records_it(
    cli_store, tmp_path, how
):
    command, pid_file = sleeping_evaluator(tmp_path, 120)
    runner = start_run(cli_store, command)
    evaluator = None
    try:
        wait_for(pid_file.exists, what="the evaluator to start")
        evaluator = int(pid_file.read_text())
        # A value from a second terminal is refused, naming the runner (issue 29, case 1).
        value = simtune_cli("study", "tell", "t", "0", "0.123", "--storage", cli_store)
        assert value.returncode == 1
        assert f"being run by PID {runner.pid} on host {socket.gethostname()}" in value.stderr
        assert "simtune study stop t" in value.stderr
        if how == "stop":
            wrong = None
            stop = simtune_cli("study", "stop", "t", "--reason", "e-stop", "--storage", cli_store)
        else:
            wrong = simtune_cli(
                "study", "tell", "t", "7", "--failed", "e-stop", "--storage", cli_store
            )
            stop = simtune_cli(
                "study", "tell", "t", "0", "--failed", "e-stop", "--storage", cli_store
            )
        assert stop.returncode == 0, stop.stderr
        assert (
            "ended the rollout of query 0 (real) and recorded it as failed: e-stop" in stop.stdout
        )
        assert not pid_alive(evaluator), "the rollout went on after the stop"
        _, stderr = runner.communicate(timeout=60)
        assert runner.returncode == 4, stderr
        assert "stopped on the operator's stop" in stderr and "recorded as failed: e-stop" in stderr
        if wrong is not None:
            assert wrong.returncode == 1
            assert "query 7 is not the query the runner of study 't'" in wrong.stderr
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        if evaluator is not None and pid_alive(evaluator):
            os.kill(evaluator, signal.SIGKILL)
    status = json.loads(
        simtune_cli("study", "status", "t", "--storage", cli_store, "--json").stdout
    )
    assert status["evaluations"]["failed"] == {"real": 1} and status["evaluations"]["told"] == {}
    # The next run retries the same parameters under a new id and finishes.
    done = simtune_cli("study", "run", "t", "--storage", cli_store, "--real-cmd", stub_command())
    assert done.returncode == 0, done.stderr
    assert lease_of(cli_store) is None


def test_stop_and_unlock_without_a_runner_say_so(cli_store):
    stop = simtune_cli("study", "stop", "t", "--storage", cli_store)
    assert stop.returncode == 0 and "is not being run; nothing to stop" in stop.stdout
    unlocked = simtune_cli("study", "unlock", "t", "--storage", cli_store, "--yes")
    assert unlocked.returncode == 0 and "has no runner lease; nothing to unlock" in unlocked.stdout


def test_unlock_names_the_holder_asks_first_and_refuses_a_live_one(cli_store):
    dead = dead_pid()
    put_lease(cli_store, pid=dead, age=90.0)
    unasked = simtune_cli("study", "unlock", "t", "--storage", cli_store, stdin=subprocess.DEVNULL)
    assert unasked.returncode == 1 and "without confirmation: pass --yes" in unasked.stderr
    assert lease_of(cli_store) is not None
    cleared = simtune_cli("study", "unlock", "t", "--storage", cli_store, "--yes")
    assert cleared.returncode == 0, cleared.stderr
    assert f"held by PID {dead} on host {socket.gethostname()}" in cleared.stdout
    assert re.search(r"last heartbeat 9\d s ago", cleared.stdout), cleared.stdout
    assert "no longer exists" in cleared.stdout
    assert lease_of(cli_store) is None
    # A live process on this host (this test) is refused unless forced.
    put_lease(cli_store, pid=os.getpid(), age=0.0)
    live = simtune_cli("study", "unlock", "t", "--storage", cli_store, "--yes")
    assert live.returncode == 1 and "is a live process on this host" in live.stderr
    assert lease_of(cli_store) is not None
    forced = simtune_cli("study", "unlock", "t", "--storage", cli_store, "--yes", "--force")
    assert forced.returncode == 0 and "forced, although" in forced.stdout
    assert lease_of(cli_store) is None
