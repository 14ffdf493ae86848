"""The evaluator (the process moving the robot) never outlives `simtune study run` (issue 12).

Each test starts a real `study run` whose evaluator is a grandchild of the shell (`sh -c
"python evaluator.py; true"`), writes its PID to a file and sleeps; the runner is then
signalled, and the evaluator's PID must be gone within a few seconds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from study_helpers import (
    cli_env,
    simtune_cli,
    sleeping_evaluator,
    stub_command,
    wait_for,
    write_config,
)

from simtune.storage.export import stored_studies
from simtune.storage.lease import pid_alive

RUN = [sys.executable, "-m", "simtune", "study", "run", "t"]
GONE_WITHIN = 5.0  # generous: the machine may be loaded; the guard polls every 50 ms


def alive(pid: int) -> bool:
    return pid_alive(pid)  # a zombie (exited, unreaped by PID 1) counts as gone


def start_run(tmp_path: Path, command: str, *extra: str) -> subprocess.Popen[str]:
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 2)
    if not path.exists():
        created = simtune_cli("study", "create", "t", "--storage", path, "--config", config)
        assert created.returncode == 0, created.stderr
    return subprocess.Popen(
        [*RUN, "--storage", str(path), "--real-cmd", command, *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
        # A test run in the background inherits an ignored SIGINT; a terminal's runner has not.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT, signal.SIGKILL])
def test_the_evaluator_dies_with_its_runner(tmp_path, signum):
    command, pid_file = sleeping_evaluator(tmp_path, 60, "; true")
    runner = start_run(tmp_path, command)
    evaluator = None
    try:
        wait_for(pid_file.exists, what="the evaluator to start")
        evaluator = int(pid_file.read_text())
        assert alive(evaluator)
        runner.send_signal(signum)
        deadline = time.monotonic() + GONE_WITHIN
        while alive(evaluator) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not alive(evaluator), f"evaluator {evaluator} outlived the runner ({signum!r})"
        _, stderr = runner.communicate(timeout=60)
        if signum == signal.SIGKILL:
            assert runner.returncode == -signal.SIGKILL
        elif signum == signal.SIGINT:
            assert runner.returncode == 130
        else:
            assert runner.returncode == 128 + signum, stderr
            assert f"stopped by {signal.Signals(signum).name}" in stderr
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
        if evaluator is not None and alive(evaluator):
            os.kill(evaluator, signal.SIGKILL)
    # Nothing was told; the next run evaluates the same query and finishes the study.
    [view] = stored_studies(tmp_path / "s.sqlite3", "t")
    assert [t.state for t in view.trials] == ["pending"]
    rerun = start_run(tmp_path, stub_command())
    _, stderr = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, stderr
    [view] = stored_studies(tmp_path / "s.sqlite3", "t")
    assert [t.state for t in view.trials] == ["told", "told"]
    assert view.trials[0].id == 0
