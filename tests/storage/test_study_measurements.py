"""No lost rollouts (issue 29): a runner stores the value an evaluator returned as a pending
measurement of its query before the optimizer update, and a resumed run tells that value
instead of running the rollout again.

Oracles: the uninterrupted in-memory run with the same seed (told values and θ* equal), and the
evaluator's own log of every rollout it started (each query run once). The kill point is the
fault hook `SIMTUNE_FAULT=before-tell-commit` (the runner SIGKILLs itself after the optimizer
took the value and before the tell's transaction: the 40-90 ms window of the issue, made
deterministic); the in-process tests write the row a killed runner leaves, with plain sqlite3.
"""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from robot_stub import objective
from study_helpers import (
    assert_same_theta,
    cli_env,
    evaluate,
    history,
    make_hci,
    reference,
    simtune_cli,
    stub_command,
    told,
    write_config,
)

from simtune.storage import Study
from simtune.storage.spool import spool_path


def put_measurement(path: Path, query_id: int, value: float, theta: list[float]) -> None:
    """The row a runner killed during the optimizer update leaves behind."""
    connection = sqlite3.connect(path)
    with connection:
        connection.execute(
            "INSERT INTO measurements VALUES (1, ?, ?, ?, 'killed-runner', '2026-01-01')",
            (query_id, value, json.dumps(theta)),
        )
    connection.close()


def measurements(path: Path) -> list[tuple]:
    connection = sqlite3.connect(path)
    try:
        return connection.execute("SELECT query_id, value FROM measurements").fetchall()
    finally:
        connection.close()


def test_a_resumed_run_tells_the_stored_value_instead_of_running_the_rollout(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "t", make_hci(), budget=4) as study:
        first = study.ask()
    put_measurement(path, first.id, evaluate(first), first.theta.tolist())
    evaluated = []

    def robot(theta: np.ndarray) -> float:
        evaluated.append(theta.tolist())
        return objective(theta.tolist())

    with Study.load(path, "t") as study:
        assert study.measured is not None and study.measured.query_id == first.id
        result = study.optimize(robot, budget=4)
        assert study.measured is None
    # The measured query was told from the store, not run again: 3 rollouts for 4 values.
    assert len(evaluated) == 3 and first.theta.tolist() not in evaluated
    expected = reference(make_hci, 4)
    assert history(result) == history(expected)
    with Study.load(path, "t") as study:
        assert told(study) == history(expected)
        assert_same_theta(study.theta, expected.theta)
    assert measurements(path) == []


def test_a_tell_or_failure_by_hand_or_an_undo_drops_the_measurement(tmp_path, monkeypatch):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where spool files go
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "t", make_hci(), budget=4) as study:
        query = study.ask()
    put_measurement(path, query.id, 0.5, query.theta.tolist())
    with Study.load(path, "t") as study:
        study.fail(query.id, "the operator saw the robot slip")
        assert measurements(path) == []
        retry = study.ask()
    put_measurement(path, retry.id, 0.25, retry.theta.tolist())
    with Study.load(path, "t") as study:
        study.tell(retry.id, 0.75)  # the human's value wins
        assert study.trial(retry.id).value == 0.75
        follow = study.ask()
    put_measurement(path, follow.id, 0.1, follow.theta.tolist())
    with Study.load(path, "t") as study:
        spooled = spool_path(path, study.header, follow)  # its evaluator's spooled output
        spooled.write_text("0.1\n")
        study.undo()  # retracts `follow` with the tell before it
    assert measurements(path) == [] and not spooled.exists()


_FULL_DISK = """
import resource, signal, sys
sys.path.insert(0, sys.argv[2])
from study_helpers import make_hci
from simtune.storage import StorageError, Study

signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
study = Study.create(sys.argv[1], "t", make_hci(), budget=3)

def robot(theta):
    # From now on no file of this process may grow: the disk is full.
    resource.setrlimit(resource.RLIMIT_FSIZE, (0, resource.RLIM_INFINITY))
    return 0.4321

try:
    study.optimize(robot, budget=3)
except StorageError as error:
    print(type(error).__name__, error)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="needs resource.RLIMIT_FSIZE")
def test_a_value_that_cannot_be_stored_is_in_the_error_with_the_command_to_tell_it(tmp_path):
    path = tmp_path / "s.sqlite3"
    script = subprocess.run(
        [sys.executable, "-c", _FULL_DISK, str(path), str(Path(__file__).parent)],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=300,
    )
    assert script.stdout.startswith("StorageWriteError"), (script.stdout, script.stderr)
    assert "0.4321" in script.stdout
    assert "simtune study tell t 0 --value=0.4321" in script.stdout
    with Study.load(path, "t") as study:
        assert study.pending is not None and study.pending.id == 0  # nothing half-written
        assert study.measured is None


def test_status_and_ask_show_a_measured_value(tmp_path):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 3)
    assert (
        simtune_cli("study", "create", "t", "--storage", path, "--config", config).returncode == 0
    )
    asked = simtune_cli("study", "ask", "t", "--storage", path, "--json")
    query = json.loads(asked.stdout)
    put_measurement(path, query["id"], -0.0625, query["theta"])
    status = simtune_cli("study", "status", "t", "--storage", path)
    assert "measured       -0.0625 for query 0" in status.stdout
    assert "the next `study run` tells it" in status.stdout
    again = simtune_cli("study", "ask", "t", "--storage", path)
    assert "simtune study tell t 0 --value=-0.0625" in again.stderr


def _run(path: Path, log: Path, *, fault: bool) -> subprocess.CompletedProcess[str]:
    env = cli_env()
    if fault:
        env["SIMTUNE_FAULT"] = "before-tell-commit"
    command = [
        sys.executable, "-m", "simtune", "study", "run", "t", "--storage", str(path),
        "--real-cmd", stub_command("--log", str(log)),
    ]  # fmt: skip
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=300)


def test_a_runner_killed_between_the_value_and_its_commit_loses_no_rollout(tmp_path):
    """The issue's 19 of 94: a SIGKILL after the evaluator printed its value and before the
    tell committed. The resumed run tells the stored value; no rollout is run twice, and the
    study ends equal to an uninterrupted run."""
    path, log, budget = tmp_path / "s.sqlite3", tmp_path / "rollouts.log", 4
    Study.create(path, "t", make_hci(), budget=budget).close()
    killed = _run(path, log, fault=True)
    assert killed.returncode == -9, killed.stderr
    with Study.load(path, "t") as study:
        assert study.n_real == 0 and study.measured is not None
    # Killed again at the same point, while telling the stored value: it is still there.
    again = _run(path, log, fault=True)
    assert again.returncode == -9, again.stderr
    assert "telling that value instead of running the rollout again" in again.stderr
    done = _run(path, log, fault=False)
    assert done.returncode == 0, done.stderr
    starts = [json.loads(line) for line in log.read_text().splitlines()]
    started = [record["id"] for record in starts if record["event"] == "start"]
    assert sorted(started) == list(range(budget)), started  # every query run exactly once
    expected = reference(make_hci, budget)
    with Study.load(path, "t") as study:
        assert told(study) == history(expected)
        assert_same_theta(study.theta, expected.theta)
    assert measurements(path) == []


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads process states in /proc")
def test_a_stop_signal_while_telling_keeps_the_value(tmp_path):
    """SIGTERM at the same point (the runner stops itself there, the test signals it and lets
    it continue): the tell unwinds, the measurement stays, the next run tells it."""
    path, log = tmp_path / "s.sqlite3", tmp_path / "rollouts.log"
    Study.create(path, "t", make_hci(), budget=2).close()
    env = {**cli_env(), "SIMTUNE_FAULT": "before-tell-commit:stop"}
    command = [
        sys.executable, "-m", "simtune", "study", "run", "t", "--storage", str(path),
        "--real-cmd", stub_command("--log", str(log)),
    ]  # fmt: skip
    runner = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 120
        while _state(runner.pid) != "T":
            assert runner.poll() is None and time.monotonic() < deadline
            time.sleep(0.02)
        runner.send_signal(15)
        runner.send_signal(18)  # SIGCONT
        _, stderr = runner.communicate(timeout=60)
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
    assert runner.returncode == 143, stderr
    assert [query_id for query_id, _ in measurements(path)] == [0]
    done = _run(path, log, fault=False)
    assert done.returncode == 0, done.stderr
    records = [json.loads(line) for line in log.read_text().splitlines()]
    started = [record["id"] for record in records if record["event"] == "start"]
    assert sorted(started) == [0, 1], started  # query 0 was not run again


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_bytes().rsplit(b")", 1)[1].split()[0].decode()
    except OSError:
        return "?"


def test_a_runner_killed_before_it_stored_the_value_takes_it_from_the_spool(tmp_path):
    """The value exists only in the runner's memory between the evaluator's exit and the
    measurement's commit; the guard spools the output first, so a SIGKILL there (the fault
    point `before-measurement`) costs no rollout either. `undo` removes a study's spools."""
    path, log, spools = tmp_path / "s.sqlite3", tmp_path / "rollouts.log", tmp_path / "tmp"
    spools.mkdir()
    Study.create(path, "t", make_hci(), budget=3).close()
    command = [
        sys.executable, "-m", "simtune", "study", "run", "t", "--storage", str(path),
        "--real-cmd", stub_command("--log", str(log)),
    ]  # fmt: skip
    env = {**cli_env(), "TMPDIR": str(spools)}
    killed = subprocess.run(
        command, capture_output=True, text=True, timeout=300,
        env={**env, "SIMTUNE_FAULT": "before-measurement"},
    )  # fmt: skip
    assert killed.returncode == -9, killed.stderr
    assert measurements(path) == []
    [spooled] = [p for p in spools.iterdir() if p.name.startswith("simtune-value-")]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300, env=env)
    assert done.returncode == 0, done.stderr
    assert "had finished, printing" in done.stderr and "using that value" in done.stderr
    records = [json.loads(line) for line in log.read_text().splitlines()]
    started = [record["id"] for record in records if record["event"] == "start"]
    assert sorted(started) == [0, 1, 2], started  # query 0 was not run again
    expected = reference(make_hci, 3)
    with Study.load(path, "t") as study:
        assert told(study) == history(expected)
    assert not spooled.exists() and not list(spools.iterdir())  # removed when the run ended
