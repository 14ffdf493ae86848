"""`study run` refuses settings and situations that would mis-drive a robot (issue 12)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from study_helpers import simtune_cli, stub_command, write_config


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
