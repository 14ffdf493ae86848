"""The within-model benchmark: jobs, result files, resume, Dask, plot (tiny budgets)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

from simtune.experiments.metrics import evaluations_to_reach, load_records, running_best
from simtune.experiments.sweep import run_sweep, write_json_atomic
from simtune.experiments.synthetic import (
    ALL_METHODS,
    Job,
    canonical_job,
    common_objectives,
    jobs_with_paths,
    plan,
    run_job,
    solution_accuracy_curves,
    summary_table,
    timing_table,
)


def test_plan_runs_the_gibo_family_once_per_convention_and_baselines_once() -> None:
    jobs = plan(["gibo", "ars"], [4, 8], 3, [0, 1], 50)
    labels = {job.label for job in jobs}
    assert labels == {"gibo[reference]", "gibo[corrected]", "ars"}
    assert len(jobs) == 3 * 2 * 3 * 2
    # Objective-major order: all jobs of one objective are adjacent (workers cache it).
    keys = [(job.dim, job.index) for job in jobs]
    assert keys == sorted(keys)


def test_plan_rejects_unknown_methods_and_conventions() -> None:
    with pytest.raises(ValueError, match=r"unknown methods \['cmaes'\]"):
        plan(["cmaes"], [4], 1, [0], 10)
    with pytest.raises(ValueError, match=r"unknown conventions \['faithful'\]"):
        plan(["gibo"], [4], 1, [0], 10, conventions=["faithful"])


@pytest.mark.parametrize("method", ALL_METHODS)
def test_every_method_runs_a_job_and_records_what_the_spec_asks(method: str) -> None:
    convention = "corrected" if method in ("gibo", "hci-gibo", "s-hci-gibo") else None
    job = Job(method, convention, dim=4, index=0, seed=0, budget=6)
    record = run_job(asdict(job))
    assert record["n_real"] == 6
    assert len(record["values"]) == 7  # f(x0) and one value per real evaluation
    assert np.all(np.isfinite(record["values"]))
    assert set(record["versions"]) >= {"simtune", "torch", "botorch"}
    assert record["config"]["seed"] == 0
    assert record["job"]["method"] == method
    if method == "s-hci-gibo":
        assert record["n_sim"][-1] == record["n_sim_total"]


@pytest.mark.parametrize("method", ALL_METHODS)
def test_the_method_settings_are_the_methods_config(method: str) -> None:
    from simtune.experiments.synthetic import method_config
    from simtune.optimizers import METHODS
    from simtune.tasks.synthetic import make_objective

    convention = "reference" if method in ("gibo", "hci-gibo", "s-hci-gibo") else None
    job = Job(method, convention, dim=2, index=0, seed=5, budget=6)
    config = method_config(job, make_objective(2, 0, 0, two_source=True))
    assert type(config) is METHODS[method].Config and config.seed == 5
    # ARS and the GIBO family in the reference convention run unbounded, the rest in [0, 1]^d.
    bounds = config.bounds
    assert (bounds is None) == (convention == "reference" or method == "ars")
    if bounds is not None:
        assert np.array_equal(bounds[0], np.zeros(2)) and np.array_equal(bounds[1], np.ones(2))


def test_a_job_repeats_exactly_with_the_same_seed() -> None:
    job = asdict(Job("hci-gibo", "reference", dim=4, index=1, seed=3, budget=10))
    assert run_job(job)["values"] == run_job(job)["values"]


def test_solution_accuracy_is_the_running_best_over_f_max() -> None:
    record = run_job(asdict(Job("gibo", "corrected", dim=4, index=0, seed=0, budget=10)))
    curves = solution_accuracy_curves([record])
    (curve,) = curves[("gibo[corrected]", 4)]
    expected = running_best(record["values"]) / record["f_max"]
    np.testing.assert_allclose(curve, expected)
    assert np.all(np.diff(curve) >= 0)


def test_summary_counts_runs_that_never_reach_a_level_as_the_budget() -> None:
    curves = {("m", 4): np.array([[0.1, 0.6, 0.8], [0.0, 0.2, 0.4]])}
    (row,) = summary_table(curves, at=(1, 2), levels=(0.5, 0.9))
    assert row["SA@1"] == pytest.approx(0.4)
    assert row["evals to SA 0.5"] == pytest.approx((1 + 2) / 2)
    assert row["reached 0.5"] == "1/2"
    assert row["evals to SA 0.9"] == pytest.approx(2.0)
    assert evaluations_to_reach([0.0, 0.3], 0.2) == 1


def test_a_failing_job_records_its_error_and_the_sweep_goes_on(tmp_path: Path) -> None:
    good = Job("ars", None, dim=4, index=0, seed=0, budget=4)
    bad = Job("ars", None, dim=0, index=0, seed=0, budget=4)  # no 0-dimensional objectives
    summary = run_sweep(run_job, jobs_with_paths([bad, good], tmp_path), progress=False)
    assert (summary.done, summary.failed) == (1, 1)
    error = json.loads(bad.path(tmp_path).with_name("f000-s0.error.json").read_text())
    assert "dimension" in error["error"]
    assert good.path(tmp_path).exists()
    # Rerunning skips the finished job and retries the failed one.
    again = run_sweep(run_job, jobs_with_paths([bad, good], tmp_path), progress=False)
    assert (again.skipped, again.failed) == (1, 1)


def test_atomic_write_leaves_no_partial_file(tmp_path: Path) -> None:
    target = tmp_path / "a" / "r.json"
    with pytest.raises(TypeError):
        write_json_atomic(target, {"x": object()})
    assert not target.exists()
    assert list(target.parent.iterdir()) == []


def simtune_main(capsys, *args: str | Path) -> tuple[int, str, str]:
    """`simtune ARGS` in this process: (exit status, stdout, stderr)."""
    from simtune.cli.main import main

    capsys.readouterr()
    try:
        status = main([str(arg) for arg in args])
    except SystemExit as exit:  # argparse's usage errors
        status = exit.code if isinstance(exit.code, int) else 1
    captured = capsys.readouterr()
    return status, captured.out, captured.err


def _bench_command(out: Path, workers: int) -> list[str]:
    return [
        sys.executable,
        "-m",
        "simtune",
        "bench",
        "synthetic",
        "--out",
        str(out),
        "--dims",
        "4",
        "--functions",
        "3",
        "--methods",
        "ars",
        "gibo",
        "--conventions",
        "corrected",
        "--budget",
        "25",
        "--workers",
        str(workers),
        "--no-progress",
    ]


def test_sweep_resumes_after_the_runner_is_killed(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    process = subprocess.Popen(
        _bench_command(out, 1),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(load_records(out)) < 2:
        time.sleep(0.05)
    os.killpg(process.pid, signal.SIGKILL)
    process.wait()
    finished = {p: p.stat().st_mtime_ns for p in out.rglob("*.json")}
    assert 2 <= len(finished) < 6, "kill the runner while jobs remain"
    assert not list(out.rglob("*.tmp")) or all(p.name.startswith(".") for p in out.rglob("*.tmp"))
    resumed = subprocess.run(_bench_command(out, 1), capture_output=True, text=True, check=True)
    summary = json.loads(resumed.stdout.strip().splitlines()[-1])
    assert summary["skipped"] == len(finished)
    assert summary["done"] == 6 - len(finished)
    assert summary["failed"] == 0
    for path, mtime in finished.items():
        assert path.stat().st_mtime_ns == mtime, f"{path} was recomputed"
    assert len(load_records(out)) == 6


def test_a_sweep_job_does_not_depend_on_the_blas_thread_setting(tmp_path: Path) -> None:
    # A multi-threaded BLAS sums in another order (~1e-13 in the objective's values here), and
    # a GP method's runs then part at a near-tie; each job runs with one BLAS thread.
    values = {}
    for threads in ("1", "2"):
        env = {**os.environ, "OMP_NUM_THREADS": threads, "OPENBLAS_NUM_THREADS": threads}
        out = tmp_path / f"threads-{threads}"
        subprocess.run(_bench_command(out, 1), capture_output=True, text=True, check=True, env=env)
        values[threads] = {
            str(p.relative_to(out)): json.loads(p.read_text())["values"]
            for p in sorted(out.rglob("*.json"))
        }
    assert len(values["1"]) == 6
    assert values["1"] == values["2"]


def test_dask_local_cluster_gives_the_same_results_as_the_local_pool(tmp_path: Path) -> None:
    import distributed

    jobs = plan(["hci-gibo", "ars"], [4], 1, [0], 8, conventions=["reference"])
    run_sweep(run_job, jobs_with_paths(jobs, tmp_path / "pool"), workers=2, progress=False)
    with distributed.LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        host="127.0.0.1",
        dashboard_address=None,
        processes=True,
    ) as cluster:
        summary = run_sweep(
            run_job,
            jobs_with_paths(jobs, tmp_path / "dask"),
            dask_scheduler=cluster.scheduler_address,
            progress=False,
        )
    assert summary.done == len(jobs)
    for job in jobs:
        pool = json.loads(job.path(tmp_path / "pool").read_text())
        dask = json.loads(job.path(tmp_path / "dask").read_text())
        assert pool["values"] == dask["values"]
        assert pool["config"] == dask["config"]


def test_plot_synthetic_writes_the_figure_and_tables(tmp_path: Path) -> None:
    jobs = plan(["ars", "gibo"], [4], 2, [0], 6, conventions=["corrected"])
    run_sweep(run_job, jobs_with_paths(jobs, tmp_path), progress=False)
    done = subprocess.run(
        [sys.executable, "-m", "simtune", "plot", "synthetic", str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "| method | d |" in done.stdout
    for name in ("within_model.png", "within_model.pdf", "table.csv", "table.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert "gibo[corrected]" in (tmp_path / "table.md").read_text()


def test_a_result_of_another_configuration_is_refused_not_reused(tmp_path: Path) -> None:
    job = Job("ars", None, dim=4, index=0, seed=0, budget=4)
    run_sweep(run_job, jobs_with_paths([job], tmp_path), progress=False)
    other = Job("ars", None, dim=4, index=0, seed=0, budget=9, generator="exact")
    with pytest.raises(ValueError, match=r"another configuration .*'budget': \(4, 9\)"):
        run_sweep(run_job, jobs_with_paths([other], tmp_path), progress=False)
    # Also with the earlier names mapped: a different generator is a different job.
    exact = Job("ars", None, dim=4, index=0, seed=0, budget=4, generator="exact")
    with pytest.raises(ValueError, match=r"'generator': \('published', 'exact'\)"):
        run_sweep(
            run_job, jobs_with_paths([exact], tmp_path), progress=False, canonical=canonical_job
        )


def test_a_job_stores_the_canonical_generator_and_reads_the_earlier_values() -> None:
    new = Job("ars", None, dim=4, index=0, seed=0, budget=4, generator="exact")
    assert Job("ars", None, 4, 0, 0, 4, "corrected") == new  # the earlier value, positionally
    assert "mode" not in asdict(new)
    planned = plan(["ars"], [4], 1, [0], 4, generator="corrected")
    assert planned == plan(["ars"], [4], 1, [0], 4, generator="exact")
    assert [replace(job, scale=1.0) for job in planned] == [new]  # plan sets the tuned scale
    assert plan(["ars"], [4], 1, [0], 4)[0].generator == "published"
    with pytest.raises(ValueError, match=r"generator must be one of \('published', 'exact'\)"):
        Job("ars", None, dim=4, index=0, seed=0, budget=4, generator="smooth")
    with pytest.raises(ValueError, match="generator must be one of"):
        canonical_job({"method": "ars", "mode": "paper"})
    assert canonical_job({"method": "ars", "mode": "reference"}) == {
        "method": "ars",
        "generator": "published",
        "scale": 1.0,  # written before the tuning: the published sizes
    }


def _as_written_before_the_rename(path: Path) -> None:
    """Rewrite a result file's job as the version before the rename wrote it: a field "mode"
    ("reference"/"corrected") in place of "generator", in the same position."""
    record = json.loads(path.read_text())
    earlier = {"published": "reference", "exact": "corrected"}
    record["job"] = {
        ("mode" if key == "generator" else key): (earlier[value] if key == "generator" else value)
        for key, value in record["job"].items()
    }
    path.write_text(json.dumps(record))


def test_a_results_directory_written_with_the_mode_field_resumes_and_aggregates(
    tmp_path: Path, capsys
) -> None:
    from simtune.experiments.calibration import calibration_table
    from simtune.experiments.synthetic import measured_times

    jobs = plan(["ars", "gibo"], [4], 2, [0], 5, conventions=["corrected"], generator="exact")
    old, new = tmp_path / "old", tmp_path / "new"
    for out in (old, new):
        run_sweep(run_job, jobs_with_paths(jobs, out), progress=False)
    for path in old.rglob("*.json"):
        _as_written_before_the_rename(path)
    old_records, new_records = load_records(old), load_records(new)
    assert len(old_records) == 4 and all(r["job"]["mode"] == "corrected" for r in old_records)
    assert all("generator" not in r["job"] for r in old_records)
    # The same paths: a resumed sweep finds the earlier files and reruns nothing.
    stamps = {p: p.stat().st_mtime_ns for p in old.rglob("*.json")}
    summary = run_sweep(
        run_job, jobs_with_paths(jobs, old), progress=False, canonical=canonical_job
    )
    assert (summary.skipped, summary.done, summary.failed) == (4, 0, 0)
    assert {p: p.stat().st_mtime_ns for p in old.rglob("*.json")} == stamps
    # Without the mapping the earlier field reads as another configuration.
    with pytest.raises(ValueError, match=r"'generator': \(None, 'exact'\)"):
        run_sweep(run_job, jobs_with_paths(jobs, old), progress=False)
    # The CLI resumes it (the earlier flag --mode is gone).
    base = [
        sys.executable, "-m", "simtune", "bench", "synthetic", "--out", str(old), "--dims", "4",
        "--functions", "2", "--methods", "ars", "gibo", "--conventions", "corrected",
        "--budget", "5", "--no-progress",
    ]  # fmt: skip
    done = subprocess.run([*base, "--generator", "exact"], capture_output=True, text=True)
    assert json.loads(done.stdout.strip().splitlines()[-1])["skipped"] == 4, done.stderr
    status, _, stderr = simtune_main(capsys, *base[3:], "--mode", "corrected")
    assert status == 2 and "unrecognized arguments: --mode" in stderr
    assert {p: p.stat().st_mtime_ns for p in old.rglob("*.json")} == stamps
    # Aggregation reads the earlier records exactly as the new ones (exact generator: f_max is
    # raised to the best value any method reached on that objective).
    old_curves, new_curves = (
        solution_accuracy_curves(old_records),
        solution_accuracy_curves(new_records),
    )
    assert old_curves.keys() == new_curves.keys() == {("ars", 4), ("gibo[corrected]", 4)}
    for key in new_curves:
        np.testing.assert_array_equal(old_curves[key], new_curves[key])
    for record in new_records:
        same = [r for r in new_records if r["job"]["index"] == record["job"]["index"]]
        f_max = max(record["f_max"], *(max(r["values"]) for r in same))
        curve = running_best(record["values"]) / f_max
        row = sorted(
            (r for r in new_records if r["label"] == record["label"]),
            key=lambda r: r["job"]["index"],
        ).index(record)
        np.testing.assert_array_equal(new_curves[(record["label"], 4)][row], curve)
    assert len(common_objectives(old_records)) == 4
    assert summary_table(old_curves, at=(1, 5)) == summary_table(new_curves, at=(1, 5))
    assert measured_times([old]).keys() == measured_times([new]).keys()
    # (as JSON text: the tables hold NaN for the empty fractions)
    assert json.dumps(calibration_table(old_records)) == json.dumps(calibration_table(new_records))


def test_plot_merges_directories_and_compares_common_objectives(tmp_path: Path, capsys) -> None:
    """A partial sweep of one method in another directory: merged, then cut to the shared
    objectives; the timing table counts the jobs it used."""
    run_sweep(
        run_job, jobs_with_paths(plan(["ars"], [4], 3, [0], 5), tmp_path / "a"), progress=False
    )
    partial = plan(["gibo"], [4], 1, [0], 5, conventions=["corrected"])
    run_sweep(run_job, jobs_with_paths(partial, tmp_path / "b"), progress=False)
    records = load_records(tmp_path / "a") + load_records(tmp_path / "b")
    kept = common_objectives(records)
    assert sorted((r["label"], r["job"]["index"]) for r in kept) == [
        ("ars", 0),
        ("gibo[corrected]", 0),
    ]
    timing = {row["method"]: row for row in timing_table(records)}
    assert timing["ars"]["jobs"] == 3 and timing["gibo[corrected]"]["jobs"] == 1
    assert timing["ars"]["max s/job"] >= timing["ars"]["mean s/job"] > 0
    # CPU seconds of the worker process: positive, and no more than the wall time (one thread).
    for record in records:
        assert 0 < record["cpu_seconds"] <= record["wall_time"] + 0.05
    cpu = np.mean([r["cpu_seconds"] for r in records if r["label"] == "ars"])
    assert timing["ars"]["mean CPU s/job"] == pytest.approx(cpu)
    out = tmp_path / "merged"
    status, stdout, stderr = simtune_main(
        capsys, "plot", "synthetic", tmp_path / "a", tmp_path / "b", "--common-objectives",
        "--out", out,
    )  # fmt: skip
    assert status == 0, stderr
    rows = [line for line in stdout.splitlines() if line.startswith("| ars |")]
    assert rows and rows[0].startswith("| ars | 4 | 1 |"), stdout  # one objective, not 3
    assert "gibo[corrected]" in (out / "time.md").read_text()
    for name in ("within_model.png", "table.csv", "time.csv"):
        assert (out / name).stat().st_size > 0


def test_plot_reports_a_missing_directory(tmp_path: Path, capsys) -> None:
    status, _, stderr = simtune_main(capsys, "plot", "synthetic", tmp_path / "nope")
    assert status == 1
    assert "no such result directory" in stderr


def test_bench_calibration_smoke_compares_variants_and_writes_the_report(
    tmp_path: Path, capsys
) -> None:
    command = [
        "bench",
        "calibration",
        "--out",
        str(tmp_path),
        "--dims",
        "4",
        "--functions",
        "1",
        "--budget",
        "12",
        "--variant",
        "default",
        "heuristic",
        "--no-progress",
    ]
    status, stdout, stderr = simtune_main(capsys, *command)
    assert status == 0, stderr
    assert "| hci-gibo[corrected] | 4 |" in stdout
    assert "| s-hci-gibo[corrected]{heuristic} | 4 |" in stdout
    report = (tmp_path / "calibration.md").read_text()
    assert "Reliability bins" in report and "heuristic" in report
    assert (tmp_path / "reliability.png").stat().st_size > 0
    records = load_records(tmp_path)
    assert len(records) == 4 and all("steps" in r and "two_point_returns" in r for r in records)
    # the recorded true change of each step is f(θ + s) − f(θ) of the objective
    step = next(s for r in records for s in r["steps"] if s["norm"] > 0)
    assert set(step) >= {"committed", "probability", "change", "norm", "scale"}
    status, _, stderr = simtune_main(capsys, *command[:-4], "--variant", "bogus")
    assert status == 2 and "unknown variant 'bogus'" in stderr


def test_estimate_projects_cpu_hours_from_measured_jobs_and_runs_nothing(
    tmp_path: Path, capsys
) -> None:
    measured = tmp_path / "measured"
    jobs = plan(["ars", "gibo"], [4], 2, [0], 10, conventions=["corrected"])
    run_sweep(run_job, jobs_with_paths(jobs, measured), workers=1, progress=False)
    records = load_records(measured)
    seconds = {  # the estimate uses CPU seconds where the records have them
        label: np.mean([r["cpu_seconds"] for r in records if r["label"] == label])
        for label in ("ars", "gibo[corrected]")
    }
    before = sorted(p.name for p in measured.rglob("*"))
    # Twice the budget and 5 objectives, at d = 4 (measured) and d = 8 (not measured).
    command = [
        "bench", "synthetic", "--out", str(tmp_path / "new"),
        "--dims", "4", "8", "--functions", "5", "--methods", "ars", "gibo", "--conventions",
        "corrected", "--budget", "20", "--estimate", "--times", str(measured), "--workers", "2",
    ]  # fmt: skip
    status, stdout, stderr = simtune_main(capsys, *command)
    assert status == 0, stderr
    assert not (tmp_path / "new").exists(), "--estimate must not run anything"
    assert sorted(p.name for p in measured.rglob("*")) == before
    rows = {
        (cells[0], cells[1]): cells
        for line in stdout.splitlines()
        if line.startswith("| ") and not line.startswith("| method")
        for cells in [[c.strip() for c in line.strip("|").split("|")]]
    }
    expected = {label: 2 * value for label, value in seconds.items()}  # linear in the budget
    for label, per_job in expected.items():
        _, _, count, shown, source, hours = rows[(label, "4")]
        assert (count, source) == ("5", "2 jobs, budget 10")
        assert rows[(label, "8")][3:] == ["?", "?", "?"]
        assert float(shown) == pytest.approx(per_job, abs=0.006)
        assert float(hours) == pytest.approx(per_job * 5 / 3600, abs=0.006)
    total = sum(expected.values()) * 5 / 3600
    assert f"total {total:.1f} CPU-hours for 10 jobs with a measurement" in stdout
    assert "no measurement for 10 jobs: ars d=8, gibo[corrected] d=8" in stdout


def test_estimate_reads_the_timing_tables_of_the_docs() -> None:
    from simtune.experiments.synthetic import estimate, measured_times

    tables = Path(__file__).parents[2] / "docs" / "figures" / "synthetic"
    measured = measured_times([tables / "bo-baselines" / "time.csv", tables / "quick-time.md"])
    # The later table overrides: the quick profile measured 10 jobs of gibo[corrected] at d=52.
    assert measured[("gibo[corrected]", 52)][1:] == (10, 200)
    assert measured[("turbo", 52)][1:] == (5, 200)
    jobs = plan(["turbo"], [52], 100, [0], 200)
    [row] = estimate(jobs, measured)
    assert row["jobs"] == 100
    assert row["CPU h"] == pytest.approx(measured[("turbo", 52)][0] * 100 / 3600)


def test_a_real_dask_scheduler_and_two_workers_give_the_local_pools_results(
    tmp_path: Path,
) -> None:
    """`dask scheduler` and two `dask worker` processes on loopback, driven through the CLI."""
    dask = Path(sys.executable).with_name("dask")
    if not dask.exists():
        pytest.skip("the dask command line (dask[distributed]) is not installed")
    scheduler_file = tmp_path / "scheduler.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    processes = [
        subprocess.Popen(
            [str(dask), "scheduler", "--host", "127.0.0.1", "--port", "0",
             "--dashboard-address", ":0", "--scheduler-file", str(scheduler_file)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
        )
    ]  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while not scheduler_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        for _ in range(2):
            processes.append(
                subprocess.Popen(
                    [str(dask), "worker", address, "--nthreads", "1", "--host", "127.0.0.1",
                     "--no-dashboard", "--memory-limit", "0"],
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                )
            )  # fmt: skip
        import distributed

        with distributed.Client(address, timeout=120) as client:
            client.wait_for_workers(2, timeout=120)
            assert len(client.scheduler_info()["workers"]) == 2
        common = [
            "--dims", "4", "--functions", "2", "--methods", "hci-gibo", "ars", "--conventions",
            "reference", "--budget", "8", "--no-progress",
        ]  # fmt: skip
        bench = [sys.executable, "-m", "simtune", "bench", "synthetic"]
        pool = subprocess.run(
            [*bench, "--out", str(tmp_path / "pool"), "--workers", "2", *common],
            capture_output=True, text=True, check=True, env=env,
        )  # fmt: skip
        remote = subprocess.run(
            [*bench, "--out", str(tmp_path / "dask"), "--dask-scheduler", address, *common],
            capture_output=True, text=True, check=True, env=env,
        )  # fmt: skip
    finally:
        for process in reversed(processes):
            process.terminate()
        for process in processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    assert json.loads(pool.stdout.strip().splitlines()[-1])["done"] == 4
    assert json.loads(remote.stdout.strip().splitlines()[-1])["done"] == 4
    for job in plan(["hci-gibo", "ars"], [4], 2, [0], 8, conventions=["reference"]):
        local = json.loads(job.path(tmp_path / "pool").read_text())
        distributed_result = json.loads(job.path(tmp_path / "dask").read_text())
        for key in ("values", "config", "n_sim", "queries_per_update", "steps"):
            assert local[key] == distributed_result[key], key


@pytest.mark.parametrize("method", ["hci-gibo", "s-hci-gibo", "ei-bo", "minucb"])
def test_every_method_is_told_the_objectives_own_scale_with_the_exact_generator(
    method: str,
) -> None:
    from simtune.experiments.synthetic import method_config
    from simtune.tasks.synthetic import GAP_OUTPUTSCALE, make_objective

    convention = "corrected" if method in ("hci-gibo", "s-hci-gibo") else None
    for generator in ("published", "exact"):
        objective = make_objective(4, 0, 0, generator=generator, two_source=True)
        job = Job(method, convention, dim=4, index=0, seed=0, budget=6, generator=generator)
        config = method_config(job, objective)
        if generator == "published":  # the published σ_f² = 1 and gap 0.2
            assert config.outputscale == 1.0
            expected_gap = GAP_OUTPUTSCALE
        else:
            assert config.outputscale == objective.mean_square("f") < 1.0
            expected_gap = objective.mean_square("gap")
        if method == "s-hci-gibo":
            assert config.sim_outputscale == expected_gap


TUNABLE = ("ars", "gibo", "hci-gibo", "s-hci-gibo", "crbo", "turbo", "mpd", "minucb", "la-minucb")


def test_every_tunable_method_has_a_tuned_scale_at_the_tuned_dimensions() -> None:
    from simtune.experiments.synthetic import TUNED, TUNING_SCALES, tuned_scale

    assert set(TUNED) == set(TUNABLE)
    for method, per_dim in TUNED.items():
        assert set(per_dim) == {8, 20, 52}
        assert set(per_dim.values()) <= set(TUNING_SCALES)
        # The nearest tuned dimension in log distance (12 is nearer 8 than 20; 32 nearer 20).
        for d, nearest in ((2, 8), (4, 8), (12, 8), (13, 20), (32, 20), (33, 52), (100, 52)):
            assert tuned_scale(method, d) == per_dim[nearest], (method, d)
    assert tuned_scale("ei-bo", 20) == tuned_scale("les", 52) == 1.0


@pytest.mark.parametrize("method", (*TUNABLE, "ei-bo", "les"))
def test_scale_one_is_the_published_configuration(method: str) -> None:
    """The "published" variant runs what the benchmark ran before tuning: the config classes'
    own defaults (an independent record of the published values) where they have them."""
    from simtune.experiments.synthetic import method_config
    from simtune.optimizers import METHODS
    from simtune.tasks.synthetic import make_objective, mean_lengthscale

    convention = "corrected" if method in ("gibo", "hci-gibo", "s-hci-gibo") else None
    objective = make_objective(20, 0, 0, two_source=True)
    job = Job(method, convention, dim=20, index=0, seed=0, budget=4, variant="published")
    config = method_config(job, objective)
    defaults = METHODS[method].Config.__dataclass_fields__
    if method == "ars":
        assert config.nu == pytest.approx(0.2 * mean_lengthscale(20))
        assert config.step_size == 0.02
    elif method in ("gibo", "hci-gibo", "s-hci-gibo", "minucb", "la-minucb"):
        assert (config.eta, config.delta) == (defaults["eta"].default, 0.2)
    elif method == "mpd":
        assert (config.delta, config.walk_step) == (0.2, defaults["walk_step"].default)
    elif method == "turbo":
        assert config.length_init == defaults["length_init"].default
        assert config.length_max == defaults["length_max"].default
    elif method == "crbo":
        assert config.gamma == defaults["gamma"].default
    # EI-BO and LES have nothing the scale moves: tuned and published configs are equal.
    tuned = method_config(Job(method, convention, dim=20, index=0, seed=0, budget=4), objective)
    if method in ("ei-bo", "les"):
        for name in defaults:
            mine, theirs = getattr(tuned, name), getattr(config, name)
            if isinstance(mine, tuple):  # the bounds
                assert all(np.array_equal(a, b) for a, b in zip(mine, theirs, strict=True))
            else:
                assert np.array_equal(mine, theirs), name


@pytest.mark.parametrize("method", TUNABLE)
def test_a_benchmark_job_runs_the_tuned_scale_and_the_reference_convention_does_not(
    method: str,
) -> None:
    from simtune.experiments.synthetic import TUNED, method_config, tuned_keywords
    from simtune.tasks.synthetic import make_objective

    objective = make_objective(52, 0, 0, two_source=True)
    family = method in ("gibo", "hci-gibo", "s-hci-gibo")
    jobs = {job.convention: job for job in plan([method], [52], 1, [0], 4)}
    job = jobs["corrected" if family else None]
    assert job.scale == TUNED[method][52]
    config = method_config(job, objective)
    for key, value in tuned_keywords(method, 52, TUNED[method][52]).items():
        assert getattr(config, key) == pytest.approx(value), key
    if family:
        assert jobs["reference"].scale == 1.0
        reference = method_config(jobs["reference"], objective)
        assert (reference.eta, reference.delta) == (0.25, 0.2)


def test_tuned_keywords_scale_the_published_sizes_and_reject_other_scales() -> None:
    from simtune.experiments.synthetic import CRBO_GAMMAS, TUNING_SCALES, tuned_keywords
    from simtune.tasks.synthetic import mean_lengthscale

    for scale in TUNING_SCALES:
        ars = tuned_keywords("ars", 8, scale)
        assert ars["step_size"] == pytest.approx(0.02 * scale)
        assert ars["nu"] == pytest.approx(0.2 * scale * mean_lengthscale(8))
        assert tuned_keywords("gibo", 8, scale) == {"eta": 0.25 * scale, "delta": 0.2 * scale}
        assert tuned_keywords("turbo", 8, scale)["length_init"] == 0.8 * scale
        assert tuned_keywords("turbo", 8, scale)["length_max"] >= 0.8 * scale
        assert tuned_keywords("crbo", 8, scale) == {"gamma": CRBO_GAMMAS[scale]}
    assert sorted(CRBO_GAMMAS.values()) == [CRBO_GAMMAS[s] for s in sorted(TUNING_SCALES)]
    with pytest.raises(ValueError, match="scale must be one of"):
        tuned_keywords("gibo", 8, 3.0)
    with pytest.raises(ValueError, match="unknown method"):
        tuned_keywords("nelder-mead", 8, 1.0)


def test_the_published_variant_reaches_every_method_but_the_reference_convention() -> None:
    jobs = plan(["gibo", "hci-gibo", "ars", "ei-bo"], [4], 1, [0], 5, variant="published+stay")
    labels = sorted(job.label for job in jobs)
    assert labels == [
        "ars{published}",
        "ei-bo{published}",
        "gibo[corrected]{published}",
        "gibo[reference]",
        "hci-gibo[corrected]{published+stay}",
        "hci-gibo[reference]",
    ]
    assert [j.label for j in plan(["ars"], [4], 1, [0], 5, variant="stay")] == ["ars"]
