"""Values and thetas a model cannot digest are refused before anything is written (issue 12).

A finite but huge value (1e308) or theta entry (1e155) used to be stored, after which every
replay failed: the study was bricked. Now the accepted range is checked first, and the
optimizer is told inside the write transaction, so whatever it still cannot use is rolled back.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
from study_helpers import (
    drive,
    evaluate,
    make_hci,
    make_shci,
    simtune_cli,
    simtune_main,
    stub_command,
    write_config,
)

from simtune.errors import InvalidValueError, OutOfBoundsError
from simtune.storage import RejectedTellError, Study
from simtune.storage.checks import MAX_ABS_THETA, MAX_ABS_VALUE
from simtune.storage.export import stored_studies, to_json

_SPEC = importlib.util.spec_from_file_location(
    "optimizer_contract", Path(__file__).parents[1] / "optimizers" / "test_contract.py"
)
contract = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(contract)


def file_bytes(path: Path) -> tuple[bytes, bytes]:
    """The store file and its write-ahead log, byte for byte (a change to either shows)."""
    wal = Path(f"{path}-wal")
    return path.read_bytes(), wal.read_bytes() if wal.exists() else b""


def test_the_1e308_sequence_is_rejected_without_touching_the_file(tmp_path, capsys):
    def cli(*args):  # in this process: the test checks refusals and messages
        return simtune_main(capsys, *args)

    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 5)
    assert cli("study", "create", "t", "--storage", path, "--config", config).returncode == 0
    assert cli("study", "ask", "t", "--storage", path).returncode == 0
    for args in (
        ["0", "1e308"],
        ["0", "--value=-1e308"],
        ["0", "1e101"],
        ["0", "0.5", "--theta", "[1e155, 0.5]"],
        ["0", "0.5", "--theta", "[-1e101, 0.5]"],
    ):
        before = file_bytes(path)
        rejected = cli("study", "tell", "t", *args, "--storage", path)
        assert rejected.returncode == 1, (args, rejected.stdout)
        assert "Nothing was written" in rejected.stderr, rejected.stderr
        assert "accepted range" in rejected.stderr or "overflow" in rejected.stderr
        assert file_bytes(path) == before, args
    # The study still works: every later command succeeds.
    assert cli("study", "tell", "t", "0", "0.5", "--storage", path).returncode == 0
    for action in ("status", "ask", "export"):
        done = cli("study", action, "t", "--storage", path)
        assert done.returncode == 0, (action, done.stderr)


@pytest.mark.parametrize("make", [make_hci, make_shci])
def test_the_limits_themselves_are_safe(tmp_path, make):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "edge", make(), budget=8) as study:
        for step in range(6):
            query = study.ask()
            value = evaluate(query)
            if step in (1, 3):
                value = MAX_ABS_VALUE if step == 1 else -MAX_ABS_VALUE
            theta = [MAX_ABS_THETA, -MAX_ABS_THETA] if step == 2 else None
            study.tell(query.id, value, theta=theta)
        expected = study.theta
    with Study.load(path, "edge") as loaded:
        assert loaded.theta.tolist() == expected.tolist()
        drive(loaded, 1)


def test_api_rejections_name_the_value_and_leave_file_and_object_unchanged(tmp_path):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "s", make_hci(), budget=5) as study:
        drive(study, 2)
        query = study.ask()
        before = file_bytes(path)
        with pytest.raises(InvalidValueError, match=r"1e\+308, beyond the accepted range"):
            study.tell(query.id, 1e308)
        with pytest.raises(OutOfBoundsError, match=r"indices \[1\]"):
            study.tell(query.id, 0.1, theta=[0.5, 1e200])
        assert file_bytes(path) == before
        study.tell(query.id, evaluate(query))


def test_a_value_the_optimizer_itself_chokes_on_is_rolled_back(tmp_path):
    # LES with its continuous maximization (BoTorch's acquisition and L-BFGS-B) fails on theta
    # entries of 1e10, far inside the generic limit: only telling the optimizer before the
    # commit catches that. (The default support-point rule copes with such a point.)
    path = tmp_path / "les.sqlite3"
    optimizer = contract.make("les", query="continuous")
    with Study.create(path, "les", optimizer, budget=6) as study:
        query = study.ask()
        study.tell(query.id, contract.objective(query.theta))
        query = study.ask()
        before = file_bytes(path)
        exported = to_json(stored_studies(path, "les")[0])
        with pytest.raises(RejectedTellError, match="nothing was written"):
            study.tell(query.id, 0.1, theta=[1e10, -1e10])
        assert file_bytes(path) == before
        assert to_json(stored_studies(path, "les")[0]) == exported
        # The object was rebuilt from the file: the same query is pending and can be told.
        assert study.ask().id == query.id
        study.tell(query.id, contract.objective(query.theta))
        theta = study.theta
    with Study.load(path, "les") as loaded:
        assert loaded.theta.tolist() == theta.tolist()


def test_an_evaluator_printing_1e308_is_a_stored_failure_not_a_bricked_study(tmp_path):
    path, config = tmp_path / "s.sqlite3", write_config(tmp_path, 2)
    assert (
        simtune_cli("study", "create", "t", "--storage", path, "--config", config).returncode == 0
    )
    script = tmp_path / "huge.py"
    script.write_text("print(1e308)\n")
    run = simtune_cli(
        "study", "run", "t", "--storage", path, "--real-cmd", f"{sys.executable} {script}", "--json"
    )
    assert run.returncode == 1
    assert "accepted range" in run.stderr
    [view] = stored_studies(path, "t")
    assert [t.state for t in view.trials] == ["failed"]
    # and a good evaluator continues the same study
    good = simtune_cli("study", "run", "t", "--storage", path, "--real-cmd", stub_command())
    assert good.returncode == 0, good.stderr
    status = json.loads(simtune_cli("study", "status", "t", "--storage", path, "--json").stdout)
    assert status["budget_left"] == 0
