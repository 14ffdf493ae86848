"""Smoke tests of `simtune experiment pendulum` and `simtune demo` on tiny budgets."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simtune.experiments.metrics import running_best
from simtune.experiments.pendulum import (
    CONFIGS,
    LEVELS,
    SETTINGS,
    commitment_table,
    committed_steps,
    reward_table,
)
from simtune.storage.export import stored_studies


def _run(*arguments: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "simtune", *arguments, "--no-progress", "--workers", "1"],
        capture_output=True,
        text=True,
        check=True,
        timeout=900,
    )


def test_experiment_writes_table_figures_and_one_study_per_trial(tmp_path: Path) -> None:
    out = tmp_path / "pendulum"
    done = _run("experiment", "pendulum", "--trials", "1", "--budget", "4", "--out", str(out))
    assert "hci-real (paper)" in done.stdout and "shci-real (simtune)" in done.stdout
    assert "la-minucb-real (simtune)" in done.stdout
    for name in (
        "table.csv",
        "table.md",
        "progress.png",
        "progress.pdf",
        "trade_off.png",
        "trajectory.png",
    ):
        assert (out / name).stat().st_size > 0, name
    records = [json.loads(p.read_text()) for p in sorted((out / "trials").glob("*.json"))]
    assert {r["job"]["setting"] for r in records} == set(SETTINGS)
    for record in records:
        assert record["n_real"] == 4
        if record["job"]["setting"] != "hci-sim":
            assert len(record["levels"]) == 5  # θ₀ plus one value per robot evaluation
        assert all(isinstance(u["level"], float) for u in record["updates"])
    shci = next(r for r in records if r["job"]["setting"] == "shci-real")
    assert shci["n_sim"] > 0
    studies = stored_studies(out / "studies.sqlite3")
    assert len(studies) == len(SETTINGS)
    # A second run resumes: every trial file exists, so nothing is recomputed.
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "trials").glob("*.json")}
    _run("experiment", "pendulum", "--trials", "1", "--budget", "4", "--out", str(out))
    assert {p: p.stat().st_mtime_ns for p in (out / "trials").glob("*.json")} == mtimes


def test_demo_runs_the_short_experiment(tmp_path: Path) -> None:
    done = _run("demo", "--budget", "3", "--out", str(tmp_path), "--no-storage")
    assert "Mean robot evaluations to reach each reward level" in done.stdout
    assert (tmp_path / "progress.png").exists()


def test_reward_table_counts_never_reached_levels_as_the_budget() -> None:
    records = [
        {"job": {"setting": "hci-real"}, "levels": [0.0, 0.15, 0.35, 0.35]},
        {"job": {"setting": "hci-real"}, "levels": [0.0, 0.05, 0.05, 0.25]},
        {"job": {"setting": "hci-sim"}, "levels": [0.3], "final_level": 0.3},
    ]
    rows = reward_table(records)
    hci = rows[0]
    assert hci["0.1"] == pytest.approx((1 + 3) / 2)
    assert hci["0.3"] == pytest.approx((2 + 3) / 2)
    assert hci["reached 0.3"] == "1/2"
    assert rows[-1]["final level on reality"] == pytest.approx(0.3)
    assert len(LEVELS) == 9
    assert running_best(records[1]["levels"]).tolist() == [0.0, 0.05, 0.05, 0.25]


def test_paper_configuration_translates_the_papers_kernel_parametrization() -> None:
    paper = CONFIGS["paper"]
    # ν² exp(−‖Δ‖²/(2λ)) with ν = 2, λ = 0.3: outputscale ν², lengthscale √λ.
    assert paper.outputscale == pytest.approx(4.0)
    assert paper.lengthscale**2 == pytest.approx(0.3)
    assert paper.sim_outputscale == pytest.approx(0.25)
    assert paper.sim_lengthscale**2 == pytest.approx(0.35)
    assert (paper.alpha, paper.eta, paper.beta) == (0.95, 0.2, 1.0)


def test_tuned_configuration_uses_the_published_dmp_and_its_box() -> None:
    from simtune.tasks.pendulum import PUBLISHED_SEARCH_BOX

    tuned = CONFIGS["tuned"]
    assert tuned.dmp == "published"
    assert tuned.lengthscale == pytest.approx(0.3)
    lower, upper = tuned.box
    assert (lower == PUBLISHED_SEARCH_BOX[0]).all() and (upper == PUBLISHED_SEARCH_BOX[1]).all()
    kwargs = tuned.optimizer_kwargs("shci-real", "corrected", seed=3)
    assert kwargs["sim_outputscale"] == 0.25 and "direction" not in kwargs  # the task's


def test_configurations_store_the_dmp_under_its_new_name() -> None:
    from dataclasses import asdict, replace

    assert {name: config.dmp for name, config in CONFIGS.items()} == {
        "paper": "normalized",
        "tuned": "published",
        "tuned-mean": "published",
        "simulator": "published",
        "paper-simulator": "normalized",
    }
    for earlier, name in (("reference", "tuned"), ("paper", "paper")):
        config = replace(CONFIGS[name], dmp=earlier)
        assert config.dmp == CONFIGS[name].dmp and config == CONFIGS[name]
        assert asdict(config)["dmp"] == CONFIGS[name].dmp
        for a, b in zip(config.box, CONFIGS[name].box, strict=True):
            np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match=r"dmp must be one of \('normalized', 'published'\)"):
        replace(CONFIGS["tuned"], dmp="exact")


def test_the_configurations_without_hand_tuning_have_no_switches() -> None:
    """One robot model for every method (issue 27): the fitted configurations pass no
    per-method switch (the earlier narrow_on_gap / robot_noise_floor)."""
    for name, config in CONFIGS.items():
        for setting in ("shci-real", "hci-real", "hci-sim"):
            kwargs = config.optimizer_kwargs(setting, "corrected", seed=0)
            assert not {"narrow_on_gap", "robot_noise_floor"} & set(kwargs), (name, setting)
            config.optimizer_config(setting, "corrected", seed=0)  # valid


def test_the_trajectory_plot_reads_a_record_with_the_earlier_dmp_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import simtune.tasks.pendulum as pendulum
    from simtune.plots.pendulum import plot_trajectories

    simulated = []

    def spy(*args: object, **kwargs: object) -> object:
        simulated.append(real(*args, **kwargs))  # type: ignore[arg-type]
        return simulated[-1]

    real = pendulum.rollout
    monkeypatch.setattr(pendulum, "rollout", spy)
    thetas = [np.full(24, 0.02 * k).tolist() for k in range(4)]
    record = {
        "job": {"setting": "hci-real", "trial": 0},
        "updates": [{"theta": theta} for theta in thetas[:-1]],
        "final_theta": thetas[-1],
    }
    for dmp in ("reference", "published", "normalized"):
        plot_trajectories({**record, "config": {"dmp": dmp}}, tmp_path / dmp)
        assert (tmp_path / f"{dmp}.png").stat().st_size > 0
    earlier, published, normalized = simulated
    np.testing.assert_array_equal(earlier.tip, published.tip)
    assert not np.allclose(earlier.tip, normalized.tip)


@pytest.mark.parametrize("setting", SETTINGS)
def test_every_setting_runs_from_its_methods_config(setting: str) -> None:
    from simtune.experiments.pendulum import setting_method
    from simtune.optimizers import METHODS

    tuned = CONFIGS["tuned"]
    config = tuned.optimizer_config(setting, "corrected", seed=7)
    assert type(config) is METHODS[setting_method(setting)].Config
    assert config.direction == "minimize" and config.seed == 7
    assert all(np.array_equal(a, b) for a, b in zip(config.bounds, tuned.box, strict=True))
    keywords = tuned.optimizer_kwargs(setting, "corrected", seed=7)
    assert {name: getattr(config, name) for name in keywords} == keywords


def test_the_papers_settings_keep_their_seeds_and_the_peers_run_on_the_robot() -> None:
    # The trial seed is 1000·SETTINGS.index(setting) + trial: new settings only go at the end.
    assert SETTINGS[:3] == ("hci-real", "shci-real", "hci-sim")
    kwargs = CONFIGS["tuned"].optimizer_kwargs("mpd-real", "corrected", seed=4)
    assert "alpha" not in kwargs and "direction" not in kwargs  # the task minimizes
    from simtune.experiments.pendulum import plan_trials, setting_method

    assert setting_method("mpd-real") == "mpd" and setting_method("shci-real") == "s-hci-gibo"

    with pytest.raises(ValueError, match="unknown settings"):
        plan_trials(Path("unused"), 1, 4, settings=["gibo-real"])
    # Held-out trials: --first-trial 5 plans trials 5.. with the same files and seeds as a
    # run of 7 trials would.
    held_out = plan_trials(Path("out"), 2, 4, settings=["hci-real"], first_trial=5)
    assert [job["trial"] for job, _ in held_out] == [5, 6]
    assert held_out == plan_trials(Path("out"), 7, 4, settings=["hci-real"])[5:]
    with pytest.raises(ValueError, match="first_trial"):
        plan_trials(Path("out"), 1, 4, first_trial=-1)


@pytest.mark.parametrize("setting", ["hci-real", "shci-real", "la-minucb-real"])
def test_a_resumed_trial_equals_an_uninterrupted_one(tmp_path: Path, setting: str) -> None:
    from dataclasses import asdict

    from simtune.experiments.pendulum import TrialJob, run_trial

    def trial(store: Path, budget: int) -> dict:
        return run_trial(asdict(TrialJob(setting, 0, budget, storage=str(store))))

    full = trial(tmp_path / "full.sqlite3", 24)
    trial(tmp_path / "interrupted.sqlite3", 11)
    resumed = trial(tmp_path / "interrupted.sqlite3", 24)
    assert len(resumed["levels"]) == resumed["n_real"] + 1 == 25
    assert resumed["levels"] == full["levels"]
    assert resumed["final_theta"] == full["final_theta"]
    assert resumed["n_sim"] == full["n_sim"]
    assert resumed["falls"] == full["falls"]


def test_the_simulator_configuration_fits_everything_before_the_first_robot_rollout() -> None:
    from dataclasses import asdict

    from simtune.experiments.pendulum import TrialJob, run_trial
    from simtune.tasks.pendulum import N_WEIGHTS

    config = CONFIGS["simulator"]
    kwargs = config.optimizer_kwargs("shci-real", "corrected", seed=0)
    assert kwargs["hyperparameters"] == "simulator"
    assert not {"lengthscale", "noise", "delta", "sim_lengthscale", "beta"} & set(kwargs)
    record = run_trial(asdict(TrialJob("hci-real", 0, 3, config="simulator")))
    assert record["n_real"] == 3 and len(record["levels"]) == 4
    # 10·d prior rollouts on the simulator, then one pair per robot rollout (the last pending).
    assert record["n_sim"] >= 10 * N_WEIGHTS + 2
    assert record["optimizer"]["hyperparameters"] == "simulator"
    assert record["prior"]["n"] == 10 * N_WEIGHTS and record["robot_noise"] > 0


def test_the_tuned_mean_configuration_starts_the_prior_mean_at_the_first_robot_cost() -> None:
    """`tuned-mean` is `tuned` plus mean="first"; the trial's first robot rollout is θ₀, so the
    optimizer's prior mean must end up at the cost told for it (a real rollout on the model)."""
    from dataclasses import asdict

    from simtune.experiments.pendulum import TrialJob, run_trial

    tuned, shifted = CONFIGS["tuned"], CONFIGS["tuned-mean"]
    assert asdict(tuned) | {"name": "tuned-mean", "mean": "first"} == asdict(shifted)
    assert "mean" not in tuned.optimizer_kwargs("la-minucb-real", "corrected", seed=0)
    assert shifted.optimizer_kwargs("la-minucb-real", "corrected", seed=0)["mean"] == "first"
    assert shifted.optimizer_kwargs("hci-real", "corrected", seed=0)["mean"] == "first"
    record = run_trial(asdict(TrialJob("la-minucb-real", 0, 3, config="tuned-mean")))
    assert record["optimizer"]["mean"] == "first"
    assert record["n_real"] == 3


def test_the_trade_off_counts_the_incumbent_only_where_an_update_evaluated_it() -> None:
    """Issue 27: corrected S-HCI-GIBO evaluates θ* only after max_free_updates updates without
    a robot rollout, so the figure counts it from each update's stored flag (records written
    before the flag existed evaluated it at every update)."""
    from simtune.plots.pendulum import trade_off_counts

    updates = [
        {"index": 0, "queries": {"sim": 4, "real": 1}, "incumbent": True},
        {"index": 1, "queries": {"sim": 2}, "incumbent": False},
        {"index": 2, "queries": {"sim": 0, "real": 2}, "incumbent": False},
    ]
    old = [{"index": 0, "queries": {"sim": 1, "real": 0}}]
    records = [
        {"job": {"setting": "shci-real"}, "updates": updates},
        {"job": {"setting": "shci-real"}, "updates": old},
        {"job": {"setting": "hci-real"}, "updates": updates},
    ]
    sims, reals, total = trade_off_counts(records)
    assert total == 3 and sims.shape == reals.shape == (2, 3)
    np.testing.assert_array_equal(reals[0], [2, 0, 2])
    np.testing.assert_array_equal(sims[0], [4, 2, 0])
    assert reals[1, 0] == 1 and np.isnan(reals[1, 1])


def _update(theta: list[float], committed: bool, probability: float | None, level: float) -> dict:
    return {"theta": theta, "committed": committed, "probability": probability, "level": level}


def test_the_commitment_table_counts_committed_steps_that_raise_the_level() -> None:
    """Hand-built record: update 0 commits (0.2 → 0.3, improves), 1 does not commit, 2 commits
    but does not move θ* (not a step), 3 commits at 0.96 and loses (0.3 → 0.25), 4 commits and
    its step ends at the final θ (0.25 → 0.4); a record without stored levels looks them up
    among the per-evaluation θ*."""
    record = {
        "job": {"setting": "hci-real"},
        "updates": [
            _update([0.0], True, 0.97, 0.2),
            _update([1.0], False, None, 0.3),
            _update([1.0], True, 0.99, 0.3),
            _update([1.0], True, 0.96, 0.3),
            _update([2.0], True, 0.95, 0.25),
        ],
        "final_theta": [3.0],
        "final_level": 0.4,
        "thetas": [[0.0], [1.0], [2.0], [3.0]],
        "levels": [0.2, 0.3, 0.25, 0.4],
    }
    assert committed_steps(record) == [(0.97, 0.2, 0.3), (0.96, 0.3, 0.25), (0.95, 0.25, 0.4)]
    old = json.loads(json.dumps(record))
    for update in old["updates"]:
        del update["level"]
    assert committed_steps(old) == committed_steps(record)
    (row,) = commitment_table([record, {**record, "job": {"setting": "hci-sim"}}])
    assert row["setting"] == "hci-real" and row["committed steps"] == 3
    assert row["improve f"] == pytest.approx(2 / 3)
    assert row["mean stated"] == pytest.approx((0.97 + 0.96 + 0.95) / 3)
