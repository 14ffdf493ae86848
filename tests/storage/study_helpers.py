"""Shared pieces of the storage tests: one optimizer setup, its TOML twin, CLI and DB helpers."""

from __future__ import annotations

import os
import shlex
import sqlite3
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from robot_stub import objective, simulator

import simtune
from simtune.storage import Study

STUB = Path(__file__).with_name("robot_stub.py")
SEED = 3
X0 = [0.5, 0.5]
BOUNDS = ([0.0, 0.0], [1.0, 1.0])
HCI = {"lengthscale": 0.3, "outputscale": 1.0, "noise": 1e-4, "eta": 0.2, "alpha": 0.95}
SIM = {"sim_lengthscale": 0.3, "sim_outputscale": 0.05, "beta": 0.5}


def wait_for(predicate, timeout: float = 60.0, what: str = "condition") -> None:
    """Poll `predicate` until it holds; fail the test after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


def make_hci(seed: int = SEED, **overrides: Any) -> simtune.HCIGIBO:
    """The 2-d HCI-GIBO every storage test uses."""
    return simtune.HCIGIBO(X0, bounds=BOUNDS, seed=seed, **{**HCI, **overrides})


def make_shci(seed: int = SEED) -> simtune.SHCIGIBO:
    """The S-HCI-GIBO variant, with one simulator named "sim"."""
    return simtune.SHCIGIBO(X0, bounds=BOUNDS, seed=seed, **HCI, **SIM)


def write_config(directory: Path, budget: int, method: str = "hci-gibo") -> Path:
    """A study TOML equivalent to `make_hci()` (or `make_shci()`) with `budget`."""
    options = {**HCI, **(SIM if method == "s-hci-gibo" else {})}
    lines = [
        "[study]",
        f'method = "{method}"',
        f"seed = {SEED}",
        f"budget = {budget}",
        "dimension = 2",
        f"x0 = {X0}",
        f"bounds = [{BOUNDS[0]}, {BOUNDS[1]}]",
        "",
        "[optimizer]",
        *(f"{key} = {value!r}" for key, value in options.items()),
    ]
    path = directory / f"{method}-{budget}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def evaluate(query: simtune.Query) -> float:
    """The stub's value for a query (the same numbers the stub command prints)."""
    theta = query.theta.tolist()
    return objective(theta) if query.source == "real" else simulator(theta)


def drive(study: Study, steps: int) -> None:
    """Ask, evaluate and tell `steps` times."""
    for _ in range(steps):
        query = study.ask()
        study.tell(query.id, evaluate(query))


def reference(make: Any, budget: int) -> simtune.Result:
    """The uninterrupted, in-memory run (no storage) with the same seed and budget."""
    optimizer = make()
    sims = {"sim": lambda t: simulator(t.tolist())} if optimizer.simulator_names else {}
    return simtune.optimize(optimizer, lambda t: objective(t.tolist()), budget=budget, **sims)


def told(study_or_trials: Any) -> list[tuple[str, tuple[float, ...], float]]:
    """(source, theta run, value) of every told evaluation, in order."""
    trials = study_or_trials.trials if isinstance(study_or_trials, Study) else study_or_trials
    return [(t.source, tuple(t.theta_run.tolist()), t.value) for t in trials if t.state == "told"]


def history(result: simtune.Result) -> list[tuple[str, tuple[float, ...], float]]:
    """The same triples from an in-memory result."""
    return [(e.source, tuple(e.theta.tolist()), e.value) for e in result.history]


def stub_command(*options: str) -> str:
    """Shell command running the stub evaluator with `options`."""
    return shlex.join([sys.executable, str(STUB), *options])


def cli_env() -> dict[str, str]:
    """The environment for CLI subprocesses (no inherited $SIMTUNE_STORAGE)."""
    env = {k: v for k, v in os.environ.items() if k != "SIMTUNE_STORAGE"}
    env["PYTHONUNBUFFERED"] = "1"
    return env


def simtune_cli(*args: str | Path, timeout: float = 180, **kwargs: Any) -> Any:
    """Run `python -m simtune ARGS` and return the completed process (never raises on status)."""
    return subprocess.run(
        [sys.executable, "-m", "simtune", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=cli_env(),
        **kwargs,
    )


def snapshot(path: Path) -> dict[str, list[tuple[Any, ...]]]:
    """Every row of the store's tables, read with plain sqlite3 (to check it is unchanged)."""
    connection = sqlite3.connect(path)
    try:
        return {
            table: connection.execute(f"SELECT * FROM {table} ORDER BY 1, 2").fetchall()
            for table in ("meta", "studies", "events")
        }
    finally:
        connection.close()


def without_timestamps(document: Any) -> Any:
    """An export document with the (necessarily different) timestamps removed."""
    if isinstance(document, dict):
        return {
            key: without_timestamps(value)
            for key, value in document.items()
            if key not in ("created_at", "asked_at", "finished_at")
        }
    if isinstance(document, list):
        return [without_timestamps(value) for value in document]
    return document


def assert_same_theta(actual: Any, expected: Any) -> None:
    """Bit-identical parameter vectors."""
    assert np.array_equal(np.asarray(actual), np.asarray(expected)), (actual, expected)


class Ran:
    """What `simtune_main` returns: the fields of a completed process that the tests read."""

    def __init__(self, returncode: int, stdout: str, stderr: str) -> None:
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def simtune_main(capsys: Any, *args: str | Path) -> Ran:
    """Run `simtune ARGS` in this process (`simtune.cli.main.main`), like `simtune_cli`.

    For tests of parsing, refusals and messages; `simtune_cli` stays for what needs a process
    of its own (one round trip per command family, signals, pipes, concurrent runners).
    """
    from simtune.cli.main import main

    capsys.readouterr()  # start from empty output
    try:
        status = main([str(arg) for arg in args])
    except SystemExit as exit:  # argparse: usage errors and --help
        status = exit.code if isinstance(exit.code, int) else 1
    captured = capsys.readouterr()
    return Ran(status, captured.out, captured.err)


def sleeping_evaluator(tmp_path: Path, seconds: float = 60, suffix: str = "") -> tuple[str, Path]:
    """A command whose python grandchild writes its PID to a file (atomically), then sleeps for
    `seconds` and prints 1.0; `suffix` is appended to the shell command (e.g. "; true")."""
    import sys

    pid_file = tmp_path / "evaluator.pid"
    script = tmp_path / "evaluator.py"
    script.write_text(
        "import os, sys, time\n"
        "sys.stdin.read()\n"
        f"open({str(pid_file)!r} + '.tmp', 'w').write(str(os.getpid()))\n"
        f"os.replace({str(pid_file)!r} + '.tmp', {str(pid_file)!r})\n"
        f"time.sleep({seconds!r})\n"
        "print(1.0)\n"
    )
    return f"{sys.executable} {script}{suffix}", pid_file
