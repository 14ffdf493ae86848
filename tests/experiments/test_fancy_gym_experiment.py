"""Smoke tests of `simtune pretrain|experiment|plot fancy-gym` on tiny budgets (real episodes).

Oracles: the job plan (one record per method with `budget` real values and `budget + 1`
scores), the resumed sweep (nothing recomputed) and the files the commands promise.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from simtune.cli.main import main
from simtune.experiments.fancy_gym import ENVS, METHODS, job_label, plan
from simtune.tasks import fancy_gym


def test_env_names_agree_with_the_tasks() -> None:
    assert tuple(fancy_gym.ENVS) == ENVS


def test_every_method_runs_on_the_reacher_and_resumes(tmp_path: Path, capsys) -> None:
    out = tmp_path / "fancy"
    arguments = ["experiment", "fancy-gym", "--envs", "reacher5d-25", "--budget", "3"]
    arguments += ["--contexts", "1", "--out", str(out), "--no-progress"]
    assert main(arguments) == 0
    paths = sorted((out / "trials" / "reacher5d-25").glob("*.json"))
    records = [json.loads(p.read_text()) for p in paths]
    assert sorted(r["job"]["method"] for r in records) == sorted(METHODS)
    for record in records:
        assert record["n_real"] == 3 and len(record["scores"]) == 4, record["job"]
        assert len(record["returns"]) == 4 and record["task"]["context"] == 1000
    shci = next(r for r in records if r["job"]["method"] == "s-hci-gibo")
    assert shci["n_sim"] >= 1
    assert {r["scores"][0] for r in records} == {records[0]["scores"][0]}  # one start
    mtimes = {p: p.stat().st_mtime_ns for p in paths}
    assert main(arguments) == 0
    assert {p: p.stat().st_mtime_ns for p in paths} == mtimes
    assert main(["plot", "fancy-gym", str(out)]) == 0
    assert "| reacher5d-25 | s-hci-gibo | 1 |" in capsys.readouterr().out
    for name in ("fine_tuning.png", "fine_tuning.pdf", "table.csv", "table.md"):
        assert (out / name).stat().st_size > 0, name


def test_pretrain_command_writes_and_reuses_its_checkpoint(tmp_path: Path, capsys) -> None:
    arguments = ["pretrain", "fancy-gym", "--env", "reacher5d-25", "--episodes", "64"]
    arguments += ["--out", str(tmp_path), "--no-progress"]
    assert main(arguments) == 0
    assert "64 episodes, " in capsys.readouterr().out
    checkpoint = tmp_path / "reacher5d-25.zip"
    written = checkpoint.stat().st_mtime_ns
    assert json.loads(checkpoint.with_suffix(".json").read_text())["episodes"] == 64
    # A rerun with the same target finds the checkpoint complete and only reports it.
    assert main(arguments) == 0
    assert "64 episodes (continued from 64)" in capsys.readouterr().out
    assert json.loads(checkpoint.with_suffix(".json").read_text())["episodes"] == 64
    assert checkpoint.stat().st_mtime_ns >= written


def test_plan_names_one_file_per_trial(tmp_path: Path) -> None:
    jobs = plan(tmp_path, ["hopper-jump-15"], profile="paper", budget=300)
    assert len(jobs) == 5 * 4 * len(METHODS)
    assert len({path for _, path in jobs}) == len(jobs)


def test_fitted_hyperparameters_run_beside_the_hand_tuned_ones(tmp_path: Path, capsys) -> None:
    out = tmp_path / "fancy"
    arguments = ["experiment", "fancy-gym", "--envs", "reacher5d-25", "--budget", "2"]
    arguments += ["--contexts", "1", "--out", str(out), "--no-progress"]
    assert main([*arguments, "--methods", "s-hci-gibo", "--hyperparameters", "simulator"]) == 0
    fitted = out / "trials" / "reacher5d-25" / "s-hci-gibo+simulator-c1000-r0.json"
    record = json.loads(fitted.read_text())
    assert record["job"]["hyperparameters"] == "simulator"
    assert record["config"]["hyperparameters"] == "simulator"
    assert record["config"]["lengthscale"] is None  # nothing hand-tuned reached the optimizer
    assert record["n_real"] == 2 and record["n_sim"] > 2 * 25  # the prior design ran first
    assert "narrow_on_gap" not in record["config"]
    # The robot model's factors on the fitted values, as the hyperparameter posterior has them.
    assert set(record["robot_model"]) >= {"lengthscale", "outputscale", "noise"}
    assert main([*arguments, "--methods", "s-hci-gibo"]) == 0  # the hand-tuned one, beside it
    assert main(["plot", "fancy-gym", str(out)]) == 0
    table = capsys.readouterr().out
    assert "| reacher5d-25 | s-hci-gibo | 1 |" in table
    assert "| reacher5d-25 | s-hci-gibo+simulator | 1 |" in table


def test_fitting_is_refused_for_methods_that_cannot_and_old_records_keep_their_label(
    tmp_path: Path, capsys
) -> None:
    with pytest.raises(ValueError, match=r"GIBO family only .*\['crbo'\]"):
        plan(tmp_path, ["reacher5d-25"], ["hci-gibo", "crbo"], hyperparameters="simulator")
    with pytest.raises(ValueError, match="unknown hyperparameters 'guess'"):
        plan(tmp_path, ["reacher5d-25"], ["hci-gibo"], hyperparameters="guess")
    arguments = ["experiment", "fancy-gym", "--envs", "reacher5d-25", "--methods", "crbo"]
    arguments += ["--hyperparameters", "simulator", "--out", str(tmp_path), "--no-progress"]
    assert main(arguments) == 2
    assert "GIBO family only" in capsys.readouterr().err
    # A record written before the option existed has no "hyperparameters" field.
    old = {"env": "reacher5d-25", "method": "hci-gibo", "context": 1000, "run": 0, "budget": 3}
    assert job_label(old) == "hci-gibo"
    assert job_label({**old, "hyperparameters": "simulator"}) == "hci-gibo+simulator"
