"""`study run` refuses settings and situations that would mis-drive a robot (issue 12)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from study_helpers import cli_env, simtune_cli, stub_command, wait_for, write_config


def file_bytes(path: Path) -> tuple[bytes, bytes]:
    """The store file and its write-ahead log, byte for byte."""
    wal = Path(f"{path}-wal")
    return path.read_bytes(), wal.read_bytes() if wal.exists() else b""


@pytest.fixture
def store(tmp_path):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 2)
    created = simtune_cli("study", "create", "t", "--storage", path, "--config", config)
    assert created.returncode == 0, created.stderr
    return path


@pytest.mark.parametrize("timeout", ["0", "-1", "nan", "inf", "soon"])
def test_a_non_positive_timeout_is_refused_without_running_anything(store, tmp_path, timeout):
    marker = tmp_path / "ran"
    before = file_bytes(store)
    run = simtune_cli(
        "study", "run", "t", "--storage", store, f"--timeout={timeout}",
        "--real-cmd", f"touch {marker}; {stub_command()}",
    )  # fmt: skip
    assert run.returncode == 2
    assert "must be a positive number of seconds" in run.stderr
    assert not marker.exists()
    assert file_bytes(store) == before


def _processes_running(marker: str) -> list[int]:
    """PIDs whose command line contains `marker` (zombies, which have exited, excluded)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
            state = (entry / "stat").read_bytes().rsplit(b")", 1)[1].split()[0]
        except OSError:
            continue
        if marker in cmdline and state not in (b"Z", b"X"):
            found.append(int(entry.name))
    return found


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize(
    ("escape", "marker"),
    [
        ("setsid sleep 303.25 &", "sleep 303.25"),
        ("(setsid sh -c 'sleep 304.25' > /dev/null 2>&1 &) ;", "sleep 304.25"),
        ("(sleep 305.25 &) ;", "sleep 305.25"),
    ],
    ids=["setsid", "double-fork-setsid", "double-fork"],
)
def test_evaluators_that_leave_the_process_group_do_not_outlive_the_run(store, escape, marker):
    """Issue 29: the guard is a child subreaper, so a descendant that left the evaluator's
    process group (setsid, a double fork) is still found and killed when the rollout ends."""
    assert not _processes_running(marker)
    run = simtune_cli(
        "study", "run", "t", "--storage", store, "--real-cmd", f"{escape} {stub_command()}",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    deadline = time.monotonic() + 5
    while _processes_running(marker) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = _processes_running(marker)
    for pid in left:  # do not leave them behind if the test fails
        os.kill(pid, signal.SIGKILL)
    assert not left, f"still running after study run ended: {left}"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_an_evaluator_that_kills_its_guard_does_not_outlive_the_run(store):
    """Issue 29: the guard reports the evaluator's process group to the runner; if the guard
    dies without having killed the group (here the evaluator kills it at once), the runner
    kills the group itself, records the failure, and no retry starts beside the old rollout."""
    marker = "sleep 306.25"
    assert not _processes_running(marker)
    run = simtune_cli(
        "study", "run", "t", "--storage", store, "--retries", "1",
        "--real-cmd", f"{marker} & kill -9 $PPID; wait",
    )  # fmt: skip
    deadline = time.monotonic() + 5
    while _processes_running(marker) and time.monotonic() < deadline:
        time.sleep(0.05)
    left = _processes_running(marker)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    assert not left, f"still running after study run ended: {left}"
    assert run.returncode == 1
    assert "the evaluator's guard process" in run.stderr
    assert "simtune killed the evaluator's process group" in run.stderr


def test_query_files_are_removed_even_when_the_runner_is_killed(store, tmp_path):
    """Issue 29: SIGKILLs of `study run` left their query files behind. The guard removes the
    file when its runner dies, and a run removes those of runners that are gone on start."""
    spool = tmp_path / "tmp"
    spool.mkdir()
    gone = spool / f"simtune-query-{_dead_pid()}-left.json"  # a runner killed before its guard
    gone.write_text("{}")
    alive = spool / f"simtune-query-{os.getpid()}-mine.json"  # a live runner's: kept
    alive.write_text("{}")
    started = tmp_path / "started"
    env = {**cli_env(), "TMPDIR": str(spool)}
    runner = subprocess.Popen(
        [sys.executable, "-m", "simtune", "study", "run", "t", "--storage", str(store),
         "--real-cmd", f"touch {started}; sleep 60"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        wait_for(started.exists, what="the evaluator to start")
        assert not gone.exists() and alive.exists()
        prefix = f"simtune-query-{runner.pid}-"
        [query_file] = [path for path in spool.iterdir() if path.name.startswith(prefix)]
        runner.send_signal(signal.SIGKILL)
        runner.wait()
        wait_for(lambda: not query_file.exists(), timeout=5, what="the guard to remove it")
    finally:
        if runner.poll() is None:
            runner.kill()
            runner.wait()
    assert sorted(p.name for p in spool.iterdir()) == [alive.name]


def _dead_pid() -> int:
    process = subprocess.Popen(["true"])
    process.wait()
    return process.pid
