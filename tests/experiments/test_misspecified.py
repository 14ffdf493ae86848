"""The misspecification benchmark: exact lazy GP draws, the two-source problem, the CLI."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from simtune.experiments import misspecified
from simtune.experiments.misspecified import (
    LazyGP,
    MisspecifiedProblem,
    job_label,
    misspecified_config,
    normalize_job,
    plan_misspecified,
)

# Monte Carlo tolerances: this many standard errors (the tests compare ~10 statistics each).
Z = 4.5
LENGTHSCALE = np.array([0.3, 0.5])
OUTPUTSCALE = 1.7
POINTS = np.array([[0.1, 0.2], [0.25, 0.3], [0.8, 0.7], [0.5, 0.5]])


def _second_moments(samples: np.ndarray) -> np.ndarray:
    return samples.T @ samples / samples.shape[0]


def _check_covariance(samples: np.ndarray, K: np.ndarray) -> None:
    """E[y yᵀ] (the mean is known to be 0) against K, entry by entry, within Z MC errors."""
    n = samples.shape[0]
    diagonal = np.diag(K)
    error = np.sqrt((np.outer(diagonal, diagonal) + K**2) / n)
    np.testing.assert_array_less(np.abs(_second_moments(samples) - K), Z * error)
    np.testing.assert_array_less(np.abs(samples.mean(0)), Z * np.sqrt(diagonal / n))


def test_joint_and_one_at_a_time_draws_have_the_kernel_covariance() -> None:
    n = 3000
    gp = LazyGP(2, LENGTHSCALE, OUTPUTSCALE, 0)
    K = gp.kernel(POINTS, POINTS)
    # the kernel is SE-ARD with these hyperparameters
    r2 = (((POINTS[1] - POINTS[2]) / LENGTHSCALE) ** 2).sum()
    assert K[1, 2] == pytest.approx(OUTPUTSCALE * np.exp(-0.5 * r2), rel=1e-12)
    joint = np.array(
        [LazyGP(2, LENGTHSCALE, OUTPUTSCALE, seed).values(POINTS) for seed in range(n)]
    )
    _check_covariance(joint, K)
    # One point at a time (each conditioned on the ones before), with an unrelated point drawn
    # in between: the same joint distribution.
    sequential = []
    for seed in range(n, 2 * n):
        gp = LazyGP(2, LENGTHSCALE, OUTPUTSCALE, seed)
        row = [gp(POINTS[0]), gp(POINTS[1])]
        gp([0.9, 0.1])
        row += [gp(POINTS[2]), gp(POINTS[3])]
        sequential.append(row)
    _check_covariance(np.array(sequential), K)


def test_repeats_are_cached_and_near_repeats_do_not_break_the_factor() -> None:
    gp = LazyGP(2, LENGTHSCALE, OUTPUTSCALE, 3)
    first = gp.values(POINTS)
    assert len(gp) == 4
    again = gp.values(POINTS[::-1])
    assert np.array_equal(again, first[::-1]) and len(gp) == 4
    # duplicates inside one call, and -0.0 == 0.0
    values = gp.values(np.array([[0.0, 0.4], [-0.0, 0.4], [0.0, 0.4]]))
    assert len(gp) == 5 and values[0] == values[1] == values[2]
    x = POINTS[2]
    near = x + np.array([[1e-9, 0.0], [0.0, 1e-12], [1e-15, 0.0], [3e-13, -2e-13]])
    near_values = gp.values(near)
    assert len(gp) == 9 and np.all(np.isfinite(near_values))
    # conditional sd at a near repeat is about sqrt(jitter·σ²) ≈ 1.3e-5 (a few σ allowed)
    assert np.max(np.abs(near_values - first[2])) < 1e-3
    assert np.all(np.isfinite(gp.cholesky)) and np.all(np.diag(gp.cholesky) > 0)


def test_incremental_cholesky_equals_the_full_factor(monkeypatch: pytest.MonkeyPatch) -> None:
    # Small solve blocks so that the blocked forward substitution crosses block boundaries.
    monkeypatch.setattr(misspecified, "SOLVE_BLOCK", 8)
    rng = np.random.default_rng(1)
    gp = LazyGP(3, [0.15, 0.2, 0.25], 0.8, 5)
    for size in (1, 7, 1, 12, 9, 1, 30):
        gp.values(rng.uniform(size=(size, 3)))
    X = gp.points
    assert X.shape == (61, 3)
    K = gp.kernel(X, X) + gp.jitter * np.eye(len(X))
    L = gp.cholesky
    np.testing.assert_allclose(L @ L.T, K, rtol=0, atol=1e-12)
    np.testing.assert_allclose(L, np.linalg.cholesky(K), rtol=0, atol=1e-10)


def test_conditional_equals_brute_force_gp_conditioning_and_draws_follow_it() -> None:
    rng = np.random.default_rng(2)
    gp = LazyGP(2, LENGTHSCALE, OUTPUTSCALE, 7)
    X1 = rng.uniform(size=(15, 2))
    y1 = gp.values(X1)
    X2 = np.array([[0.41, 0.52], [0.43, 0.55], [0.95, 0.05]])
    mean, cov = gp.conditional(X2)
    K11 = gp.kernel(X1, X1) + gp.jitter * np.eye(15)
    K21 = gp.kernel(X2, X1)
    expected_mean = K21 @ np.linalg.solve(K11, y1)
    expected_cov = gp.kernel(X2, X2) + gp.jitter * np.eye(3) - K21 @ np.linalg.solve(K11, K21.T)
    np.testing.assert_allclose(mean, expected_mean, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(cov, expected_cov, rtol=1e-8, atol=1e-9)
    assert len(gp) == 15  # conditional() draws nothing
    # The next draw at X2[0] given the 15 values: mean and variance of many redraws.
    n = 3000
    draws = []
    for seed in range(n):
        copy_ = copy.deepcopy(gp)
        copy_.rng = np.random.default_rng(seed)
        draws.append(copy_(X2[0]))
    draws = np.array(draws)
    sd = np.sqrt(cov[0, 0])
    assert abs(draws.mean() - mean[0]) < Z * sd / np.sqrt(n)
    assert abs(draws.var() / cov[0, 0] - 1.0) < Z * np.sqrt(2.0 / n)


@pytest.mark.parametrize(("noise_sd", "gap_variance"), [(0.1, 0.2), (0.3, 0.5)])
def test_simulator_minus_robot_has_the_gap_plus_noise_variance(
    noise_sd: float, gap_variance: float
) -> None:
    n = 3000
    x = np.array([0.3, 0.6])
    gaps, repeats = [], []
    for seed in range(n):
        problem = MisspecifiedProblem(2, seed, noise_sd, gap_variance)
        real = problem.real(x)
        gaps.append(problem.sim(x) - real)
        repeats.append(problem.real(x) - real)  # the same f: only the noise differs
    expected = gap_variance + 2 * noise_sd**2
    assert np.var(gaps) == pytest.approx(expected, rel=Z * np.sqrt(2.0 / n))
    assert np.var(repeats) == pytest.approx(2 * noise_sd**2, rel=Z * np.sqrt(2.0 / n))


def test_problem_seeds_and_lengthscales() -> None:
    from simtune.tasks.synthetic.lengthscales import lengthscale_bounds

    for d in (2, 8, 20):
        problem = MisspecifiedProblem(d, 4)
        low, high = lengthscale_bounds(d)
        assert np.all((problem.lengthscales >= low) & (problem.lengthscales <= high))
        assert np.array_equal(problem.x0, np.full(d, 0.5))
    # the run seed changes the path, not the lengthscales
    a, b = MisspecifiedProblem(8, 4, run=0), MisspecifiedProblem(8, 4, run=1)
    assert np.array_equal(a.lengthscales, b.lengthscales)
    assert a.score(a.x0) != b.score(b.x0)
    assert a.score(a.x0) == MisspecifiedProblem(8, 4, run=0).score(a.x0)


def test_jobs_tell_the_scaled_hyperparameters_and_pass_the_commitment_through() -> None:
    job = normalize_job(
        {
            "method": "s-hci-gibo",
            "dim": 3,
            "lengthscale_factor": 1.25,
            "outputscale_factor": 2.0,
            "noise_factor": 10,
            "commitment": "exact",
        }
    )
    assert job_label(job) == "s-hci-gibo l×1.25 σ_f²×2 noise×10 {exact}"
    problem = MisspecifiedProblem(3, job["index"], run=job["seed"])
    config = misspecified_config(job, problem)
    np.testing.assert_allclose(config.lengthscale, 1.25 * problem.lengthscales)
    np.testing.assert_allclose(config.sim_lengthscale, 1.25 * problem.lengthscales)
    assert config.outputscale == pytest.approx(2.0)
    assert config.sim_outputscale == pytest.approx(0.4)
    assert config.noise == pytest.approx(0.1) and config.sim_noise == pytest.approx(0.1)
    assert (config.eta, config.delta, config.alpha, config.commitment) == (0.25, 0.2, 0.95, "exact")
    simulator = misspecified_config(
        normalize_job({"method": "hci-gibo", "dim": 3, "path": "simulator"}), problem
    )
    assert simulator.hyperparameters == "simulator" and simulator.lengthscale is None
    assert simulator.commitment is None  # the optimizer's default
    with pytest.raises(ValueError, match="factors must be 1"):
        normalize_job({"method": "hci-gibo", "dim": 3, "path": "simulator", "noise_factor": 2})
    names = {job_label(j) for j in plan_misspecified(["hci-gibo"], [8], 1, 10)}
    assert names == {
        "hci-gibo l×0.67", "hci-gibo l×1", "hci-gibo l×1.1", "hci-gibo l×1.25", "hci-gibo l×1.5",
        "hci-gibo σ_f²×0.5", "hci-gibo σ_f²×2", "hci-gibo noise×0.1", "hci-gibo noise×10",
        "hci-gibo simulator",
    }  # fmt: skip


def test_the_experiments_module_does_not_import_matplotlib() -> None:
    code = "import sys, simtune.experiments.misspecified; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_cli_runs_the_grid_writes_the_report_and_resumes(tmp_path: Path) -> None:
    command = [
        sys.executable, "-m", "simtune", "bench", "calibration", "--misspecified",
        "--out", str(tmp_path), "--dims", "2", "--functions", "1", "--budget", "6",
        "--rows", "l1.25", "simulator", "--commitment", "exact", "--no-progress",
    ]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    summary = json.loads(next(line for line in done.stderr.splitlines() if '"total"' in line))
    assert (summary["total"], summary["done"], summary["failed"]) == (4, 4, 0)
    report = (tmp_path / "calibration.md").read_text()
    for label in (
        "hci-gibo l×1.25 {exact}",
        "hci-gibo simulator {exact}",
        "s-hci-gibo l×1.25 {exact}",
        "s-hci-gibo simulator {exact}",
    ):
        assert f"| {label} | 2 |" in report and f"| {label} | 2 |" in done.stdout
    assert "improve − stated" in report and "Reliability bins" in report
    assert (tmp_path / "reliability.png").stat().st_size > 0
    files = sorted(p for p in tmp_path.rglob("f000-s0.json"))
    assert len(files) == 4
    record = json.loads(files[0].read_text())
    assert len(record["values"]) == 7 and record["f_max"] >= max(record["values"])
    assert record["steps"] and set(record["steps"][0]) == {
        "committed", "probability", "change", "norm", "scale",
    }  # fmt: skip
    stamps = [p.stat().st_mtime_ns for p in files]
    resumed = subprocess.run(command, capture_output=True, text=True, check=True)
    summary = json.loads(next(line for line in resumed.stderr.splitlines() if '"total"' in line))
    assert (summary["skipped"], summary["done"]) == (4, 0)
    assert [p.stat().st_mtime_ns for p in files] == stamps
    assert "| hci-gibo l×1.25 {exact} | 2 |" in resumed.stdout
