"""Test session setup.

The suite runs many small dense linear-algebra problems; on shared 2-core CI machines the default
multi-threaded BLAS/OpenMP pools make it several times slower. Limit them before numpy or torch
is imported (the Makefile sets the same variables).
"""

from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")


# ----------------------------------------------------------------------------- test tiers
# `make test` runs the default tier (every maths oracle, the optimizer contracts, storage in
# process, one real subprocess round trip per CLI command family); `make test-integration`
# the tests marked `integration` here: experiment smoke tests, signals, leases, crash loops,
# concurrency, subprocess evaluators, Dask, MuJoCo, calibration rates, long optimizer runs.
# `slow` (marked in the files) are full experiments, run by `make test-slow`. A path maps to
# None (the whole file) or to the test functions (names without parameters) of that file.
INTEGRATION: dict[str, tuple[str, ...] | None] = {
    "tests/experiments/test_pendulum_experiment.py": (
        "test_a_resumed_trial_equals_an_uninterrupted_one",
        "test_experiment_writes_table_figures_and_one_study_per_trial",
        "test_demo_runs_the_short_experiment",
        "test_the_simulator_configuration_fits_everything_before_the_first_robot_rollout",
    ),
    "tests/experiments/test_synthetic_bench.py": None,
    "tests/experiments/test_fancy_gym_experiment.py": None,
    "tests/experiments/test_tuning_scripts.py": None,
    "tests/experiments/test_misspecified.py": (
        "test_cli_runs_the_grid_writes_the_report_and_resumes",
    ),
    "tests/experiments/test_toy.py": ("test_cli_writes_png_and_pdf",),
    "tests/optimizers/test_shci_within_model.py": None,
    "tests/optimizers/test_snapshots.py": (
        "test_restoring_at_every_stop_point_continues_bit_identically",
    ),
    "tests/optimizers/test_simulator_prior.py": (
        "test_a_run_repeats_exactly_and_estimates_the_robot_noise_from_pairs",
        "test_the_simulator_noise_floor_is_a_setting",
        "test_a_few_pairs_cannot_collapse_the_robot_noise",
        "test_an_offset_or_white_noise_leaves_the_lengthscales_and_delta_alone",
        "test_s_hci_gibo_narrows_on_a_robot_rougher_than_its_simulator",
    ),
    "tests/optimizers/test_shci_gibo.py": (
        "test_an_explicit_acquisition_box_keeps_queries_inside_but_does_not_clip_theta",
    ),
    "tests/optimizers/test_turbo.py": (
        "test_pathwise_and_exact_thompson_picks_follow_the_same_distribution",
    ),
    "tests/test_commitment.py": (
        "test_committed_steps_improve_f_at_the_promised_rate",
        "test_step_control_converges_on_a_quadratic_with_a_too_large_step",
    ),
    "tests/models/test_prior.py": ("test_the_design_is_reproducible_from_its_seed",),
    "tests/storage/test_study_lease.py": None,
    "tests/storage/test_study_signals.py": None,
    "tests/storage/test_study_concurrency.py": None,
    "tests/storage/test_study_crash_safety.py": None,
    "tests/storage/test_study_run_safety.py": None,
    "tests/storage/test_study_attack.py": None,
    "tests/storage/test_study_measurements.py": (
        "test_a_value_that_cannot_be_stored_is_in_the_error_with_the_command_to_tell_it",
        "test_status_and_ask_show_a_measured_value",
        "test_a_runner_killed_between_the_value_and_its_commit_loses_no_rollout",
        "test_a_stop_signal_while_telling_keeps_the_value",
        "test_a_runner_killed_before_it_stored_the_value_takes_it_from_the_spool",
    ),
    "tests/storage/test_study_control.py": (
        "test_an_operator_stop_reaches_the_runner_which_ends_the_rollout_and_records_it",
        "test_stop_and_unlock_without_a_runner_say_so",
        "test_unlock_names_the_holder_asks_first_and_refuses_a_live_one",
    ),
    "tests/storage/test_study_value_range.py": None,
    "tests/storage/test_study_input_checks.py": None,
    "tests/storage/test_study_edit_commands.py": None,
    "tests/storage/test_study_simulator_prior.py": None,
    "tests/storage/test_study_snapshots.py": (
        "test_the_study_commands_and_verify",
        "test_every_command_after_the_first_restores_the_snapshot_it_wrote",
        "test_undo_drops_the_snapshot_and_writes_a_new_one",
        "test_a_deeply_nested_snapshot_falls_back_to_replay_and_verify_says_it_compared_nothing",
    ),
    "tests/storage/test_study_errors.py": (
        "test_permission_denied_is_reported_and_reading_still_works",
    ),
    "tests/storage/test_study_run.py": ("test_example_evaluator_and_config_run_end_to_end",),
    "tests/storage/test_study_report_figures.py": None,
    "tests/tasks/test_pendulum.py": ("test_hci_gibo_in_the_search_box_never_drops_the_pole",),
}


# Tests of the paper's reproduction (tasks, experiments, plots and their commands) or that run
# it: they need `simtune[reproduction]`. The rest is the library's part, which `make
# test-lowest` runs on the lowest dependency versions the library claims (`-m "not
# reproduction"`); tests/test_tiers.py checks that every test importing the reproduction is here.
REPRODUCTION: tuple[str, ...] = (
    "tests/experiments/",
    "tests/tasks/",
    "tests/optimizers/test_shci_within_model.py",
    "tests/test_cli_common.py",
    "tests/test_commitment.py",
)
#: The LES tests: they need BoTorch's LocalEntropySearch (`simtune[les]`); without it they are
#: skipped with the reason (the lowest-version environment has an older BoTorch).
LES_TESTS: tuple[str, ...] = (
    "tests/optimizers/test_les.py",
    "tests/optimizers/test_les_paths.py",
    "tests/acquisition/test_local_entropy.py",
)


def in_reproduction(path: str) -> bool:
    """Whether the test file at `path` (relative to the repository) belongs to the
    reproduction's tests."""
    return any(path == entry or path.startswith(entry) for entry in REPRODUCTION)


def _runs_les(item, path: str) -> bool:
    # LES files, and tests parametrized by the method (ids such as "les", "les-continuous").
    callspec = getattr(item, "callspec", None)
    tokens = callspec.id.lower().replace("[", "-").split("-") if callspec is not None else []
    return path in LES_TESTS or "les" in tokens


def pytest_ignore_collect(collection_path, config):
    path = collection_path.relative_to(config.rootpath).as_posix()
    # With the reproduction deselected (`-m "... not reproduction"`), its test modules are not
    # even imported: they import numba, matplotlib or MuJoCo, which the library alone lacks.
    if "not reproduction" in (config.getoption("markexpr") or "") and in_reproduction(
        path + "/" if collection_path.is_dir() else path
    ):
        return True
    # An LES test module imports botorch_community at the top: without it, the module is not
    # collected (the summary says why) instead of failing to import.
    if path in LES_TESTS and _les_missing() is not None:
        return True
    return None


def pytest_terminal_summary(terminalreporter, exitstatus, config) -> None:
    reason = _les_missing()
    if reason is not None:
        files = ", ".join(LES_TESTS)
        terminalreporter.write_line(f"not collected: {files}; LES tests skipped: {reason}")


def _les_missing() -> str | None:
    from simtune.optimizers.les import missing_library

    return missing_library()


def pytest_collection_modifyitems(config, items) -> None:
    import pytest

    root = config.rootpath
    les_missing = _les_missing()
    for item in items:
        path = item.path.relative_to(root).as_posix()
        if in_reproduction(path):
            item.add_marker(pytest.mark.reproduction)
        if les_missing is not None and _runs_les(item, path):
            item.add_marker(pytest.mark.skip(reason=les_missing))
        if path not in INTEGRATION:
            continue
        names = INTEGRATION[path]
        if names is None or getattr(item, "originalname", item.name) in names:
            item.add_marker(pytest.mark.integration)
