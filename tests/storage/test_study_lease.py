"""One runner per study: the lease in the store (issue 12)."""

from __future__ import annotations

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from study_helpers import (
    cli_env,
    make_hci,
    simtune_cli,
    stub_command,
    wait_for,
    write_config,
)

import simtune
from simtune.storage import Study, StudyBusyError
from simtune.storage import lease as lease_module
from simtune.storage.export import stored_studies, to_json
from simtune.storage.lease import STALE_AFTER

RUN = [sys.executable, "-m", "simtune", "study", "run", "t"]


@pytest.fixture
def store(tmp_path):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 2)
    created = simtune_cli("study", "create", "t", "--storage", path, "--config", config)
    assert created.returncode == 0, created.stderr
    return path


def events(path: Path) -> dict:
    """The exported study (events and header), which a refused command must not change."""
    return to_json(stored_studies(path, "t")[0])


def put_lease(path: Path, *, pid: int, host: str, age: float, evaluator: int | None = None):
    connection = sqlite3.connect(path)
    with connection:
        connection.execute(
            "INSERT OR REPLACE INTO leases (study_id, owner, pid, host, acquired_at, heartbeat, "
            "evaluator_pid) VALUES (1, 'someone', ?, ?, '2026-01-01', ?, ?)",
            (pid, host, time.time() - age, evaluator),
        )
    connection.close()


def dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid


def test_a_second_runner_is_refused_while_the_first_evaluates(store, tmp_path):
    log = tmp_path / "starts.log"
    script = tmp_path / "slow.py"
    script.write_text(
        "import os, sys, time\nsys.stdin.read()\n"
        f"open({str(log)!r}, 'a').write(str(os.getpid()) + '\\n')\n"
        "time.sleep(60)\nprint(1.0)\n"
    )
    command = f"{sys.executable} {script}"
    first = subprocess.Popen(
        [*RUN, "--storage", str(store), "--real-cmd", command],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
    )
    try:
        wait_for(log.exists, what="the first evaluator")
        before = events(store)
        second = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", command)
        assert second.returncode == 1
        assert f"already being run by PID {first.pid} on host {socket.gethostname()}" in (
            second.stderr
        )
        assert events(store) == before
        assert len(log.read_text().splitlines()) == 1  # one rollout, not two
    finally:
        first.send_signal(signal.SIGTERM)
        first.communicate(timeout=60)
    # The first runner released the lease when it stopped: a new run goes ahead.
    done = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
    assert done.returncode == 0, done.stderr
    assert "took over" not in done.stderr


@pytest.mark.parametrize(
    ("host", "pid", "age", "why"),
    [
        (socket.gethostname(), "dead", 0.0, "no longer exists on this host"),
        (socket.gethostname(), "dead", STALE_AFTER + 30, "no longer exists on this host"),
        ("another-host", 1, STALE_AFTER + 30, "heartbeat is"),
        ("another-host", 1, -(STALE_AFTER + 30), "in the future"),
    ],
)
def test_a_stale_lease_is_taken_over_with_a_note(store, host, pid, age, why):
    put_lease(store, pid=dead_pid() if pid == "dead" else pid, host=host, age=age)
    run = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
    assert run.returncode == 0, run.stderr
    assert "took over the runner lease" in run.stderr and why in run.stderr
    connection = sqlite3.connect(store)
    assert connection.execute("SELECT count(*) FROM leases").fetchone() == (0,)
    connection.close()


def test_a_paused_runner_on_this_host_keeps_its_lease_whatever_its_heartbeat(store):
    """Issue 29: a runner stopped with SIGSTOP (its heartbeat lapses) is alive; on its own
    host the PID decides, so a second runner is refused instead of repeating its rollout."""
    paused = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        os.kill(paused.pid, signal.SIGSTOP)
        put_lease(store, pid=paused.pid, host=socket.gethostname(), age=STALE_AFTER + 600)
        before = events(store)
        run = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
        assert run.returncode == 1, run.stderr
        assert f"already being run by PID {paused.pid}" in run.stderr
        assert events(store) == before
    finally:
        os.kill(paused.pid, signal.SIGKILL)
        paused.wait()


def test_a_live_lease_on_another_host_is_respected(store):
    put_lease(store, pid=4242, host="robot-pc", age=1.0)
    before = events(store)
    run = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
    assert run.returncode == 1
    assert "already being run by PID 4242 on host robot-pc" in run.stderr
    assert events(store) == before


def test_a_still_running_evaluator_of_a_dead_runner_blocks_a_second_rollout(store):
    rollout = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        put_lease(store, pid=dead_pid(), host=socket.gethostname(), age=0.0, evaluator=rollout.pid)
        before = events(store)
        run = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
        assert run.returncode == 1
        assert f"evaluator (PID {rollout.pid})" in run.stderr
        assert "refusing to start a second rollout" in run.stderr
        assert events(store) == before
    finally:
        rollout.kill()
        rollout.wait()
    run = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
    assert run.returncode == 0, run.stderr


def test_optimize_with_storage_takes_the_lease_too(tmp_path):
    path = tmp_path / "api.sqlite3"
    with Study.create(path, "t", make_hci(), budget=3):
        pass
    put_lease(path, pid=os.getpid(), host=socket.gethostname(), age=0.0)
    with pytest.raises(StudyBusyError, match="already being run by PID"):
        simtune.optimize(make_hci(), lambda t: 0.0, budget=3, storage=str(path), study="t")
    connection = sqlite3.connect(path)
    with connection:
        connection.execute("DELETE FROM leases")
    connection.close()
    with Study.load(path, "t") as study:
        assert study.trials == []
        with study.lease():  # released on exit; the store records the holder meanwhile
            connection = sqlite3.connect(path)
            [row] = connection.execute("SELECT pid, host FROM leases").fetchall()
            connection.close()
    assert row == (os.getpid(), socket.gethostname())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="zombies are read from /proc")
def test_an_exited_but_unreaped_evaluator_does_not_block_the_next_run(store):
    # An evaluator guard orphaned by a killed runner is adopted by PID 1; a container's PID 1
    # may never reap it, so it stays a zombie, which kill(pid, 0) still finds.
    zombie = subprocess.Popen([sys.executable, "-c", "pass"])
    wait_for(lambda: lease_module._is_zombie(zombie.pid), what="the child to exit")
    try:
        os.kill(zombie.pid, 0)  # the PID exists ...
        assert not lease_module.pid_alive(zombie.pid)  # ... but nothing runs under it
        put_lease(store, pid=dead_pid(), host=socket.gethostname(), age=0.0, evaluator=zombie.pid)
        run = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
        assert run.returncode == 0, run.stderr
        assert "took over the runner lease" in run.stderr
    finally:
        zombie.wait()


def test_a_new_runner_waits_for_the_evaluator_of_a_just_killed_runner(store):
    # The guard of a killed runner needs a moment to stop its evaluator: a rollout that ends
    # within the grace period does not make the next run fail.
    rollout = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(1.5)"])
    try:
        put_lease(store, pid=dead_pid(), host=socket.gethostname(), age=0.0, evaluator=rollout.pid)
        run = simtune_cli("study", "run", "t", "--storage", store, "--real-cmd", stub_command())
        assert run.returncode == 0, run.stderr
        assert rollout.poll() is not None  # the run started only after the rollout ended
    finally:
        rollout.kill()
        rollout.wait()
