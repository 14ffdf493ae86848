"""`simtune study`: the CLI gives the same studies as the API, and machine-readable output."""

from __future__ import annotations

import csv
import io
import json
import re

import numpy as np
import pytest
from study_helpers import (
    BOUNDS,
    SEED,
    assert_same_theta,
    drive,
    evaluate,
    make_hci,
    make_shci,
    simtune_cli,
    snapshot,
    without_timestamps,
    write_config,
)

import simtune
from simtune.cli.main import main
from simtune.storage import Study, StudyConfigError
from simtune.storage.config import load_study_config
from simtune.storage.export import stored_studies, to_json

FAIL_AT_STEP = 1


def test_ask_tell_through_the_cli_and_the_api_give_identical_studies(tmp_path, capsys):
    budget = 2
    api_path, cli_path = tmp_path / "api.sqlite3", tmp_path / "cli.sqlite3"
    with Study.create(api_path, "twin", make_hci(), budget=budget) as study:
        step = 0
        while study.budget_left:
            query = study.ask()
            if step == FAIL_AT_STEP:
                study.fail(query.id, "e-stop")
            else:
                study.tell(query.id, evaluate(query))
            step += 1
        api_theta = study.theta

    # Every CLI step is a separate `simtune` process that reloads and replays the study.
    config = write_config(tmp_path, budget)
    created = simtune_cli("study", "create", "twin", "--storage", cli_path, "--config", config)
    assert created.returncode == 0, created.stderr
    step = 0
    while True:
        asked = simtune_cli("study", "ask", "twin", "--storage", cli_path, "--json")
        if asked.returncode == 3:  # budget used up
            break
        assert asked.returncode == 0, asked.stderr
        query = json.loads(asked.stdout)
        if step == FAIL_AT_STEP:
            args = ["--failed", "e-stop"]
        else:
            value = evaluate(simtune.Query(query["id"], np.array(query["theta"]), query["source"]))
            args = [repr(value)]
        told = simtune_cli("study", "tell", "twin", str(query["id"]), *args, "--storage", cli_path)
        assert told.returncode == 0, told.stderr
        step += 1
    assert step == budget + 1

    [api_study] = stored_studies(api_path)
    [cli_study] = stored_studies(cli_path)
    assert without_timestamps(to_json(cli_study)) == without_timestamps(to_json(api_study))
    assert _main_json(capsys, "export", "twin", "--storage", cli_path) == to_json(cli_study)
    status = _main_json(capsys, "status", "twin", "--storage", cli_path)
    assert_same_theta(status["theta"], api_theta)
    assert status["budget_left"] == 0


def test_status_list_export_and_report(tmp_path, capsys):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "shci", make_shci(), budget=4) as study:
        drive(study, 3)
        failed = study.ask()
        study.fail(failed, "tracking lost")
        study.ask()
        first_theta = study.to_records()[0]["theta_0"]
    Study.create(path, "second", make_hci()).close()

    status = _main_json(capsys, "status", "shci", "--storage", path)
    assert status["evaluations"]["failed"] == {failed.source: 1}
    assert status["pending"]["id"] == failed.id + 1
    assert status["budget"] == 4 and status["policy_updates"] == 0  # all five asks in update 0
    assert "pending        query" in _main(capsys, "status", "shci", "--storage", path)[1]

    listed = _main_json(capsys, "list", "--storage", path)
    assert [row["name"] for row in listed] == ["shci", "second"]
    assert listed[0]["failed"] == 1 and listed[0]["pending"]

    _, text, _ = _main(capsys, "export", "shci", "--format", "csv", "--storage", path)
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [row["state"] for row in rows].count("failed") == 1
    assert float(rows[0]["theta_0"]) == first_theta and rows[-1]["state"] == "pending"

    out = tmp_path / "report"
    assert _main(capsys, "report", "shci", "--out", out, "--storage", path)[0] == 0
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted(
        ["progress.png", "queries_per_update.png", "updates.csv", "updates.md", "status.json"]
    )
    assert (out / "progress.png").read_bytes()[:4] == b"\x89PNG"
    assert "| update |" in (out / "updates.md").read_text()

    # Once the first policy update is complete, status counts it (the asks' update index).
    with Study.load(path, "shci") as study:
        while (query := study.ask()).update == 0:
            study.tell(query.id, evaluate(query))
    assert query.update == 1
    status = _main_json(capsys, "status", "shci", "--storage", path)
    assert status["policy_updates"] == status["updates"] == 1
    assert status["update_unit"] == "policy update"
    assert "  policy updates 1\n" in _main(capsys, "status", "shci", "--storage", path)[1]
    # The robot model (issue 27): the hyperparameter posterior's factors on the stated values,
    # the same in the JSON and the text, and recomputed from the stored data on every load.
    model = status["robot_model"]
    assert set(model["factors"]) >= {"lengthscale", "outputscale", "noise"}
    for entry in model["factors"].values():
        assert entry["low"] <= entry["factor"] <= entry["high"]
    with Study.load(path, "shci") as study:
        expected = study.optimizer.robot_model()
    for name, entry in expected["factors"].items():
        assert model["factors"][name] == pytest.approx(entry, rel=1e-9)
    text = _main(capsys, "status", "shci", "--storage", path)[1]
    assert "  robot model    lengthscale x" in text


def test_status_says_iterations_for_a_gp_baseline(tmp_path, capsys):
    """A GP baseline's update index grows with every query: status must not call that a policy
    update (a real EI-BO study, three told evaluations)."""
    path = tmp_path / "s.sqlite3"
    optimizer = simtune.make_optimizer(
        "ei-bo",
        x0=[0.5, 0.5],
        bounds=([0.0, 0.0], [1.0, 1.0]),
        lengthscale=0.3,
        num_restarts=2,
        raw_samples=16,
        seed=0,
    )
    with Study.create(path, "ei", optimizer) as study:
        for _ in range(3):
            query = study.ask()
            study.tell(query.id, -float(np.sum((query.theta - 0.3) ** 2)))
    status = _main_json(capsys, "status", "ei", "--storage", path)
    assert status["update_unit"] == "iteration" and status["updates"] == 3
    assert status["policy_updates"] is None
    text = _main(capsys, "status", "ei", "--storage", path)[1]
    assert "  iterations     3\n" in text and "policy updates" not in text


def test_cli_errors_are_one_line_with_a_specific_message(tmp_path, capsys):
    path = tmp_path / "s.sqlite3"
    with Study.create(path, "s", make_hci(), budget=1) as study:
        study.ask()
    before = snapshot(path)
    cases = [
        (["tell", "s", "0", "fast"], 1, "must be a real number, got 'fast'"),
        (["tell", "s", "0", "nan"], 1, "must be a finite real number, got 'nan'"),
        (["tell", "s", "5", "1.0"], 1, "query 5 was never issued"),
        (["tell", "s", "0", "1.0", "--theta", "[0.1]"], 1, "theta must be a vector of length 2"),
        (["tell", "s", "0", "1.0", "--theta", "0.1;0.2"], 1, "--theta must be a JSON list"),
        (["tell", "s", "0"], 1, "give either VALUE or --failed REASON"),
        (["tell", "s", "0", "1", "--value", "2"], 1, "give VALUE or --value, not both"),
        (["ask", "nope"], 1, "no study named 'nope'"),
        (["status", "s", "--storage", tmp_path / "absent.db"], 1, "no simtune store at"),
    ]
    for args, code, message in cases:
        args = args if "--storage" in args else [*args, "--storage", path]
        status, _, error = _main(capsys, *args)
        assert status == code, (args, error)
        assert message in error, (args, error)
    assert snapshot(path) == before
    assert not (tmp_path / "absent.db").exists()

    assert _main(capsys, "tell", "s", "0", "--value=-1.5e-05", "--storage", path)[0] == 0
    assert Study.load(path, "s").trial(0).value == -1.5e-05
    status, _, error = _main(capsys, "ask", "s", "--storage", path)
    assert status == 3 and "used its budget of 1 real evaluations" in error


def test_default_storage_comes_from_the_environment(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SIMTUNE_STORAGE", str(tmp_path / "env.sqlite3"))
    config = write_config(tmp_path, 2)
    assert _main(capsys, "create", "envy", "--config", config)[0] == 0
    assert (tmp_path / "env.sqlite3").exists()
    monkeypatch.delenv("SIMTUNE_STORAGE")
    monkeypatch.chdir(tmp_path)
    assert _main(capsys, "create", "here", "--config", config)[0] == 0
    assert (tmp_path / "simtune.sqlite3").exists()


def test_example_config_builds_the_documented_optimizer():
    config = load_study_config("examples/robot_study.toml")
    optimizer = config.build()
    assert (config.method, config.budget, optimizer.dim) == ("s-hci-gibo", 20, 2)
    assert optimizer.config()["beta"] == 0.5


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[study]\nmethod = 'hci-gibo'\nx0 = [0.5]\n[optimizer]\n", "needs budget"),
        ("[study]\nbudget = 3\nx0 = [0.5]\n[optimizer]\nlengthscale = 0.3\n", "no method"),
        ("[study]\nmethod = 'bo'\nbudget = 3\nx0 = [0.5]\n[optimizer]\n", "unknown method 'bo'"),
        ("[study]\nmethod = 'gibo'\nbudget = 3\n[optimizer]\n", "needs x0"),
        ("[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\ndimension=2\n[optimizer]\n", "x0 has 1"),
        ("[study]\nmethod='gibo'\nbudget=3\nx0=0.5\n[optimizer]\n", "set dimension too"),
        (
            "[study]\nmethod='gibo'\nbudget=-1\nx0=[0.5]\n[optimizer]\n",
            "budget must be an integer from 0",
        ),
        ("[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\nspeed=1\n[optimizer]\n", "unknown [study]"),
        ("[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\n[optimizer]\nseed=1\n", "in [study], not"),
        ("[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\nbounds=[1]\n[optimizer]\n", "bounds must"),
        (
            "[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\n[optimizer]\nlengthscal=1\n",
            "unknown [optimizer] keys ['lengthscal'] for method 'gibo'; allowed: ['lengthscale',",
        ),
        (
            "[study]\nmethod='hci-gibo'\nbudget=3\nx0=[0.5]\n[optimizer]\nlengthscale=0.3\n"
            "beta=1\n",
            "unknown [optimizer] keys ['beta'] for method 'hci-gibo'",
        ),
        (
            "[study]\nmethod='hci-gibo'\nbudget=3\nx0=[0.5]\n[optimizer]\nlengthscale=0.3\n"
            "alpha=2\n",
            "invalid settings for method 'hci-gibo': alpha must lie in (0, 1), got 2",
        ),
        (
            "[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\n[optimizer]\n",
            "invalid settings for method 'gibo': GIBO needs lengthscale",
        ),
        (
            "[study]\nmethod='gibo'\nbudget=3\nx0=[0.5, 0.5]\n[optimizer]\nlengthscale=[1, 2, 3]\n",
            "invalid settings for method 'gibo': lengthscale",
        ),
        (
            "[study]\nmethod='minucb'\nbudget=3\nx0=[0.5]\n[optimizer]\nlengthscale=0.3\neta=0.2\n",
            "unknown [optimizer] keys ['eta'] for method 'minucb' (eta: the step is to the best "
            "confidence bound nearby, not along the gradient); allowed: ['lengthscale',",
        ),
        (
            "[study]\nmethod='ars'\nbudget=3\nx0=[0.5]\n[optimizer]\nspeed=1\n",
            "unknown [optimizer] keys ['speed'] for method 'ars'; allowed: ['nu', 'step_size',",
        ),
        (
            "[study]\nmethod='ars'\nbudget=3\nx0=[0.5]\n[optimizer]\n",
            "invalid settings for method 'ars': the method missing 1 required keyword-only "
            "argument: 'nu' (set it in [optimizer])",
        ),
        (
            "[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\n[optimizer]\nlengthscale=0.3\neta=-1\n",
            "eta must be a positive",
        ),
        ("[study\n", "is not valid TOML"),
        ("[study]\nmethod='gibo'\nbudget=3\nx0=[0.5]\n", "missing [optimizer] table"),
    ],
)
def test_invalid_study_configuration_is_explained(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(StudyConfigError, match=f"{re.escape(str(path))}.*{re.escape(message)}"):
        load_study_config(path).build()


def test_the_file_is_read_into_the_methods_config(tmp_path):
    path = write_config(tmp_path, 4, "s-hci-gibo")
    config = load_study_config(path)
    assert config.config["seed"] == SEED and config.config["bounds"] == [BOUNDS[0], BOUNDS[1]]
    built = config.build()
    assert type(built) is simtune.SHCIGIBO
    assert built.config() == simtune.SHCIGIBO(**config.config).config()
    ars = tmp_path / "ars.toml"
    ars.write_text("[study]\nmethod='ars'\nbudget=3\nx0=[0.5]\n[optimizer]\nnu=0.1\n")
    assert load_study_config(ars).config == {"nu": 0.1, "x0": [0.5], "seed": 0}
    assert load_study_config(ars).build().config()["nu"] == 0.1


def test_create_refuses_a_method_that_contradicts_the_file(tmp_path, capsys):
    config = write_config(tmp_path, 2)
    status, _, error = _main(
        capsys,
        "create",
        "x",
        "--config",
        config,
        "--method",
        "gibo",
        "--storage",
        tmp_path / "s.db",
    )
    assert status == 1 and "method is 'hci-gibo' but --method 'gibo'" in error
    assert not (tmp_path / "s.db").exists()


def test_create_offers_the_registered_methods(tmp_path, capsys):
    # The choices are the registry's names (simtune.optimizers.REGISTRY), listed in --help.
    config = write_config(tmp_path, 2)
    with pytest.raises(SystemExit) as exited:
        main(["study", "create", "x", "--config", str(config), "--method", "bo"])
    error = capsys.readouterr().err
    assert exited.value.code == 2
    assert "invalid choice: 'bo'" in error and all(m in error for m in simtune.METHODS)
    with pytest.raises(SystemExit):
        main(["study", "create", "--help"])
    shown = "".join(capsys.readouterr().out.split())  # argparse wraps lines, even at "-"
    assert ",".join(simtune.optimizers.METHOD_NAMES) in shown


def _main(capsys, *args):
    """Run the CLI in-process; returns (status, stdout, stderr)."""
    status = main(["study", *map(str, args)])
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _main_json(capsys, *args):
    status, out, err = _main(capsys, *args, "--json")
    assert status == 0, err
    return json.loads(out)
