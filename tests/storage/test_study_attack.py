"""The repeated attack of issue 29 (`benchmarks/attack_study.py`) at a small size: real
`simtune study run` processes signalled between value and commit, paused and doubled by a
second runner, told from another terminal and stopped by an operator. Every count must be 0 and
each study must end equal to an uninterrupted run of the same seed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="the attack reads /proc")
def test_a_small_attack_finds_nothing(tmp_path: Path) -> None:
    figures = tmp_path / "figures.json"
    done = subprocess.run(
        [
            sys.executable, str(ROOT / "benchmarks" / "attack_study.py"), "--rounds", "6",
            "--seed", "7", "--kinds", "printed", "commit", "paused", "tell", "stop",
            "--workdir", str(tmp_path / "work"), "--json", str(figures),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    result = json.loads(figures.read_text())
    assert sum(result["rounds"].values()) == 6
    for key in (
        "lost_evaluations",
        "duplicated_evaluations",
        "rerun_after_value_printed",
        "concurrent_rollouts",
        "evaluators_alive_after_run",
        "second_runner_accepted",
        "concurrent_tell_accepted",
        "operator_stop_not_reaching_runner",
        "runners_hung",
    ):
        assert result[key] == 0, (key, result)
    assert all(result["equal_to_uninterrupted_run"].values()), result
    assert result["unexpected_exits"] == [], result["unexpected_exits"]
