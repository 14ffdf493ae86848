"""Tests of the within-model objective generator against independent oracles.

Oracles: the spec's lengthscale table and gibo's stored lengthscales (spec §7.1), gpytorch's
kernel and default likelihood noise, dense ``numpy.linalg.solve`` conditioning, central finite
differences, scipy L-BFGS-B with numerical gradients, the closed-form expected mean square of a
GP posterior mean, and Monte Carlo.
"""

from __future__ import annotations

import math

import gpytorch
import numpy as np
import pytest
import scipy.optimize
import torch

from simtune.tasks.synthetic import (
    DIMENSIONS,
    GAP_OUTPUTSCALE,
    N_OPTIMIZER_STARTS,
    N_POINTS,
    NOISE_STD,
    PUBLISHED_SMOOTHING_NOISE,
    SyntheticObjective,
    check_generator,
    lengthscale_bounds,
    make_objective,
    make_objectives,
    mean_lengthscale,
    sample_lengthscales,
    sobol_points,
)

# Spec §7.1: l(D), the U-range of l_j and its mean 2·l(D), to the table's four decimals.
LENGTHSCALE_TABLE = {
    4: (0.1459, 0.2042, 0.3792, 0.2917),
    8: (0.2092, 0.2928, 0.5438, 0.4183),
    12: (0.2573, 0.3602, 0.6689, 0.5146),
    20: (0.3333, 0.4666, 0.8666, 0.6666),
    32: (0.4224, 0.5914, 1.0982, 0.8448),
    52: (0.5391, 0.7548, 1.4017, 1.0782),
}

ARRAY_FIELDS = (
    "points",
    "lengthscales",
    "prior_values",
    "weights",
    "theta_max",
    "gap_lengthscales",
    "gap_prior_values",
    "gap_weights",
)


@pytest.fixture(scope="module")
def published_4() -> list[SyntheticObjective]:
    return make_objectives(4, 10, seed=0, generator="published")


@pytest.fixture(scope="module")
def published_12() -> list[SyntheticObjective]:
    return make_objectives(12, 10, seed=0, generator="published")


@pytest.fixture(scope="module")
def exact_4() -> list[SyntheticObjective]:
    return make_objectives(4, 16, seed=0, generator="exact")


@pytest.fixture(scope="module")
def exact_12() -> list[SyntheticObjective]:
    return make_objectives(12, 10, seed=0, generator="exact")


@pytest.fixture(scope="module")
def objectives(
    published_4: list[SyntheticObjective],
    published_12: list[SyntheticObjective],
    exact_4: list[SyntheticObjective],
    exact_12: list[SyntheticObjective],
) -> dict[str, SyntheticObjective]:
    """One objective per (generator, dimension) for the per-function checks."""
    return {
        "published-4": published_4[1],
        "published-12": published_12[1],
        "exact-4": exact_4[1],
        "exact-12": exact_12[1],
    }


def uniform(n: int, d: int, seed: int = 7) -> np.ndarray:
    return np.random.default_rng(seed).uniform(size=(n, d))


def assert_identical(a: SyntheticObjective, b: SyntheticObjective) -> None:
    for name in ARRAY_FIELDS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    scalars = ("dim", "index", "seed", "generator", "f_max")
    assert [getattr(a, name) for name in scalars] == [getattr(b, name) for name in scalars]


def gpytorch_kernel(points: np.ndarray, lengthscales: np.ndarray, outputscale: float) -> np.ndarray:
    """``ScaleKernel(RBFKernel)`` with the given hyperparameters, as a dense float64 matrix."""
    kernel = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=points.shape[1]))
    kernel = kernel.to(torch.float64)
    kernel.base_kernel.lengthscale = torch.tensor(lengthscales)
    kernel.outputscale = torch.tensor(outputscale, dtype=torch.float64)
    with torch.no_grad():
        return kernel(torch.as_tensor(points)).to_dense().numpy()


# --- lengthscale distribution (spec §7.1) -------------------------------------------------------


@pytest.mark.parametrize("d", DIMENSIONS)
def test_lengthscale_table(d: int) -> None:
    l_d, low, high, mean = LENGTHSCALE_TABLE[d]
    assert mean_lengthscale(d) == pytest.approx(l_d, abs=5e-5)
    bounds = lengthscale_bounds(d)
    assert bounds == pytest.approx((low, high), abs=5e-5)
    assert 0.5 * (bounds[0] + bounds[1]) == pytest.approx(mean, abs=5e-5)


def test_mean_lengthscale_is_0_1_in_two_dimensions() -> None:
    assert mean_lengthscale(2) == pytest.approx(0.1, rel=1e-15)


def test_lengthscale_bounds_contain_gibos_stored_vectors() -> None:
    # Spec §7.1 cross-check: gibo's stored D=4 vector, and the D=36 range [0.63, 1.14].
    low, high = lengthscale_bounds(4)
    assert np.all((low <= np.array([0.3238, 0.3533, 0.3677, 0.2721])) & (high >= 0.3677))
    assert lengthscale_bounds(36) == pytest.approx((0.6275, 1.1653), abs=5e-5)


@pytest.mark.parametrize("d", DIMENSIONS)
def test_sampled_lengthscales_are_uniform_on_the_range(d: int) -> None:
    low, high = lengthscale_bounds(d)
    draws = np.stack([sample_lengthscales(d, np.random.default_rng(k)) for k in range(400)])
    assert draws.shape == (400, d) and draws.dtype == np.float64
    assert draws.min() >= low and draws.max() <= high
    # A uniform sample of 400·d values reaches within 2 % of both ends and centres on the mean.
    assert draws.min() < low + 0.02 * (high - low) and draws.max() > high - 0.02 * (high - low)
    assert draws.mean() == pytest.approx(0.5 * (low + high), abs=0.02 * (high - low))


@pytest.mark.parametrize("d", DIMENSIONS)
def test_objective_lengthscales_lie_in_the_range(d: int) -> None:
    low, high = lengthscale_bounds(d)
    objective = make_objective(d, 0, seed=3, generator="published")
    for lengthscales in (objective.lengthscales, objective.gap_lengthscales):
        assert lengthscales.shape == (d,)
        assert np.all((lengthscales >= low) & (lengthscales <= high))


# --- points and reproducibility (spec §7.2) ------------------------------------------------------


def test_points_are_unscrambled_sobol_starting_at_zero() -> None:
    points = sobol_points(3)
    assert points.shape == (N_POINTS, 3) and points.dtype == np.float64
    assert np.array_equal(points[0], np.zeros(3))
    # The unscrambled Sobol sequence starts 0, 1/2, then (3/4, 1/4), (1/4, 3/4) in 2-D.
    assert np.array_equal(points[1], np.full(3, 0.5))
    assert np.array_equal(sobol_points(2)[2:4], [[0.75, 0.25], [0.25, 0.75]])


def test_same_seed_gives_identical_objectives() -> None:
    for generator in ("published", "exact"):
        assert_identical(
            make_objective(4, 2, 11, generator=generator),
            make_objective(4, 2, 11, generator=generator),
        )


def test_objective_built_alone_equals_objective_built_in_a_batch(
    published_4: list[SyntheticObjective], exact_4: list[SyntheticObjective]
) -> None:
    assert_identical(make_objective(4, 3, 0, generator="published"), published_4[3])
    assert_identical(make_objective(4, 3, 0, generator="exact"), exact_4[3])


def test_different_index_or_seed_gives_different_objectives(
    published_4: list[SyntheticObjective],
) -> None:
    first, second = published_4[0], published_4[1]
    assert not np.allclose(first.prior_values, second.prior_values)
    assert not np.allclose(first.gap_prior_values, second.gap_prior_values)
    other_seed = make_objective(4, 0, 1, generator="published")
    assert not np.allclose(first.prior_values, other_seed.prior_values)
    assert not np.allclose(first.lengthscales, other_seed.lengthscales)


def test_f_does_not_depend_on_two_source() -> None:
    for generator in ("published", "exact"):
        with_gap = make_objective(4, 1, 5, generator=generator)
        without = make_objective(4, 1, 5, generator=generator, two_source=False)
        assert without.gap_weights is None and not without.two_source and with_gap.two_source
        assert np.array_equal(with_gap.weights, without.weights)
        assert with_gap.f_max == without.f_max


def test_published_generator_shares_lengthscales_and_draws_the_gaps_independently(
    published_4: list[SyntheticObjective],
) -> None:
    for objective in published_4[1:]:
        assert np.array_equal(objective.lengthscales, published_4[0].lengthscales)
        assert np.array_equal(objective.gap_lengthscales, published_4[0].gap_lengthscales)
        assert np.array_equal(objective.points, published_4[0].points)
    assert not np.allclose(published_4[0].lengthscales, published_4[0].gap_lengthscales)


def test_exact_generator_draws_lengthscales_per_objective_and_shares_them_with_the_gap(
    exact_4: list[SyntheticObjective],
) -> None:
    assert not np.allclose(exact_4[0].lengthscales, exact_4[1].lengthscales)
    for objective in exact_4:
        assert np.array_equal(objective.lengthscales, objective.gap_lengthscales)


# --- objective = posterior mean (spec §7.3) ------------------------------------------------------


def test_published_smoothing_noise_is_gpytorchs_default() -> None:
    default_noise = gpytorch.likelihoods.GaussianLikelihood().noise.item()
    assert PUBLISHED_SMOOTHING_NOISE == pytest.approx(default_noise, rel=1e-6)
    assert PUBLISHED_SMOOTHING_NOISE == pytest.approx(0.6932, abs=1e-4)


@pytest.mark.parametrize("key", ["published-4", "published-12", "exact-4", "exact-12"])
def test_posterior_mean_matches_dense_solve(
    key: str, objectives: dict[str, SyntheticObjective]
) -> None:
    objective = objectives[key]
    theta = uniform(50, objective.dim)
    components = (
        (objective.f, objective.lengthscales, 1.0, objective.smoothing_noise, "prior_values"),
        (
            objective.gap,
            objective.gap_lengthscales,
            GAP_OUTPUTSCALE,
            objective.gap_smoothing_noise,
            "gap_prior_values",
        ),
    )
    for function, lengthscales, outputscale, noise, values_name in components:
        stacked = np.vstack([objective.points, theta])
        kernel = gpytorch_kernel(stacked, lengthscales, outputscale)
        system = kernel[:N_POINTS, :N_POINTS] + noise * np.eye(N_POINTS)
        weights = np.linalg.solve(system, getattr(objective, values_name))
        expected = kernel[N_POINTS:, :N_POINTS] @ weights
        np.testing.assert_allclose(function(theta), expected, rtol=1e-7, atol=1e-7)


def test_smoothing_noise_per_generator(objectives: dict[str, SyntheticObjective]) -> None:
    for key, objective in objectives.items():
        if key.startswith("published"):
            assert objective.smoothing_noise == objective.gap_smoothing_noise
            assert objective.smoothing_noise == PUBLISHED_SMOOTHING_NOISE
        else:
            assert objective.smoothing_noise <= 1e-5
            assert objective.gap_smoothing_noise == pytest.approx(
                GAP_OUTPUTSCALE * objective.smoothing_noise
            )


def test_exact_objective_interpolates_the_prior_sample(
    exact_4: list[SyntheticObjective], exact_12: list[SyntheticObjective]
) -> None:
    for objective in (exact_4[0], exact_12[0]):
        np.testing.assert_allclose(objective.f(objective.points), objective.prior_values, atol=5e-3)
        np.testing.assert_allclose(
            objective.gap(objective.points), objective.gap_prior_values, atol=5e-3
        )


@pytest.mark.parametrize(
    ("fixture", "expected_std", "tolerance"),
    [
        # Spec §7.3 / §9.7: the published smoothing shrinks f to std 0.86 (4-D) and 0.54 (12-D).
        ("published_4", 0.86, 0.1),
        ("published_12", 0.54, 0.1),
        # Corrected: the GP sample itself, std 1 up to the variance of its cube average.
        ("exact_4", 1.0, 0.1),
    ],
)
def test_std_of_f_over_the_cube(
    fixture: str, expected_std: float, tolerance: float, request: pytest.FixtureRequest
) -> None:
    family = request.getfixturevalue(fixture)
    theta = uniform(3000, family[0].dim)
    stds = [objective.f(theta).std() for objective in family]
    assert np.mean(stds) == pytest.approx(expected_std, abs=tolerance)


@pytest.mark.parametrize(
    ("fixture", "expected_std"), [("published_4", 0.29), ("published_12", 0.16)]
)
def test_std_of_published_gap_over_the_cube(
    fixture: str, expected_std: float, request: pytest.FixtureRequest
) -> None:
    family = request.getfixturevalue(fixture)
    theta = uniform(3000, family[0].dim)
    assert np.mean([o.gap(theta).std() for o in family]) == pytest.approx(expected_std, abs=0.06)


def test_exact_12d_has_unit_std_at_the_support_points(
    exact_12: list[SyntheticObjective],
) -> None:
    # Between the points the interpolant reverts towards 0 (std ≈ 0.73 over the cube), but at X
    # it is the prior sample, whose std is 1.
    stds = [objective.f(objective.points).std() for objective in exact_12]
    assert np.mean(stds) == pytest.approx(1.0, abs=0.05)


@pytest.mark.parametrize("fixture", ["published_4", "published_12", "exact_4", "exact_12"])
def test_mean_square_matches_closed_form(fixture: str, request: pytest.FixtureRequest) -> None:
    # For y ~ N(0, K + jI), E[f(θ)²] = k_θᵀ A⁻¹ (K + jI) A⁻¹ k_θ with A = K + s²I.
    family: list[SyntheticObjective] = request.getfixturevalue(fixture)[:8]
    theta = uniform(800, family[0].dim)
    observed, expected = [], []
    cache: dict[bytes, float] = {}
    for objective in family:
        observed.append(np.mean(objective.f(theta) ** 2))
        key = objective.lengthscales.tobytes()
        if key not in cache:
            stacked = np.vstack([objective.points, theta])
            kernel = gpytorch_kernel(stacked, objective.lengthscales, 1.0)
            prior = kernel[:N_POINTS, :N_POINTS] + 1e-6 * np.eye(N_POINTS)
            system = kernel[:N_POINTS, :N_POINTS] + objective.smoothing_noise * np.eye(N_POINTS)
            solved = np.linalg.solve(system, kernel[:N_POINTS, N_POINTS:])
            cache[key] = float(np.mean(np.sum(solved * (prior @ solved), axis=0)))
        expected.append(cache[key])
    standard_error = np.std(observed, ddof=1) / math.sqrt(len(family))
    assert np.mean(observed) == pytest.approx(np.mean(expected), abs=4.0 * standard_error)


# --- gradient, simulator, noise ------------------------------------------------------------------


@pytest.mark.parametrize("key", ["published-4", "published-12", "exact-4", "exact-12"])
def test_gradient_matches_central_differences(
    key: str, objectives: dict[str, SyntheticObjective]
) -> None:
    objective = objectives[key]
    theta = uniform(20, objective.dim, seed=3)
    # Corrected weights reach ~1e3, so f carries ~1e-12 of roundoff: a fourth-order stencil with
    # a wide step keeps both truncation and roundoff near 1e-8.
    step = 1e-4
    finite = np.empty_like(theta)
    for j in range(objective.dim):
        e = np.zeros(objective.dim)
        e[j] = step
        f = objective.f
        finite[:, j] = (8 * (f(theta + e) - f(theta - e)) - f(theta + 2 * e) + f(theta - 2 * e)) / (
            12 * step
        )
    gradient = objective.gradient(theta)
    assert gradient.shape == theta.shape
    np.testing.assert_allclose(gradient, finite, rtol=1e-6, atol=1e-6)
    # Single and batched calls take different BLAS paths; exact-generator weights are large (≈1e3).
    np.testing.assert_allclose(objective.gradient(theta[0]), gradient[0], rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("key", ["published-4", "published-12", "exact-4", "exact-12"])
def test_sim_minus_f_is_gap(key: str, objectives: dict[str, SyntheticObjective]) -> None:
    objective = objectives[key]
    theta = uniform(200, objective.dim)
    np.testing.assert_allclose(
        objective.sim(theta) - objective.f(theta), objective.gap(theta), rtol=1e-10, atol=1e-12
    )
    assert objective.value(theta, "real") == pytest.approx(objective.f(theta), rel=0, abs=0)
    assert objective.value(theta, "sim") == pytest.approx(objective.sim(theta), rel=0, abs=0)


def test_batched_and_single_evaluations_agree(objectives: dict[str, SyntheticObjective]) -> None:
    objective = objectives["published-4"]
    theta = uniform(5000, 4)  # more rows than one kernel block
    batch = objective.f(theta)
    assert batch.shape == (5000,) and batch.dtype == np.float64
    single = np.array([objective.f(row) for row in theta[::500]])
    np.testing.assert_allclose(batch[::500], single, rtol=1e-13)
    assert isinstance(objective.f(theta[0]), float)
    assert objective.f(torch.as_tensor(theta[:3], dtype=torch.float32)) == pytest.approx(
        objective.f(theta[:3].astype(np.float32).astype(np.float64)), rel=1e-14
    )
    assert objective.f(theta[0].tolist()) == objective.f(theta[0])


@pytest.mark.parametrize("source", ["real", "sim"])
def test_observation_noise_has_std_0_1(
    source: str, objectives: dict[str, SyntheticObjective]
) -> None:
    objective = objectives["exact-4"]
    n = 40_000
    theta = np.tile(uniform(1, 4), (n, 1))
    observations = objective.observe(theta, source, np.random.default_rng(0))
    residuals = observations - objective.value(theta[0], source)
    assert np.std(residuals) == pytest.approx(NOISE_STD, rel=0.02)
    assert abs(np.mean(residuals)) < 4.0 * NOISE_STD / math.sqrt(n)
    single = objective.observe(theta[0], source, np.random.default_rng(0))
    assert isinstance(single, float) and single == pytest.approx(observations[0], rel=1e-12)


# --- optimum and solution accuracy (spec §7.5-7.6) -----------------------------------------------


def lbfgsb_numerical(objective: SyntheticObjective, start: np.ndarray) -> float:
    """Local maximum of f from ``start`` with scipy's finite-difference gradient."""
    bounds = [(0.0, 1.0)] * objective.dim
    result = scipy.optimize.minimize(
        lambda x: -objective.f(x), start, method="L-BFGS-B", bounds=bounds
    )
    return -float(result.fun)


@pytest.mark.parametrize("fixture", ["published_4", "published_12"])
def test_published_f_max_is_published_rule(fixture: str, request: pytest.FixtureRequest) -> None:
    for objective in request.getfixturevalue(fixture)[:3]:
        lowest = np.argsort(objective.prior_values)[:N_OPTIMIZER_STARTS]
        optimized = max(lbfgsb_numerical(objective, objective.points[i]) for i in lowest)
        # theta_max is the published optimizer's best end point: it must match the oracle run
        # from the same (lowest-y) starts; starts at the largest y reach other maxima in 4-D.
        assert objective.f(objective.theta_max) == pytest.approx(optimized, abs=1e-6)
        assert objective.f_max >= objective.prior_values.max()
        assert objective.f_max == pytest.approx(
            max(optimized, objective.prior_values.max()), abs=1e-6
        )


def test_published_f_max_often_exceeds_max_f_in_4d(published_4: list[SyntheticObjective]) -> None:
    # Spec §7.5: the raw prior maximum makes SA = 1 unreachable in the smoothed 4-D objectives.
    gaps = [objective.f_max - objective.f(objective.points).max() for objective in published_4]
    assert min(gaps) > 0.0


@pytest.mark.parametrize("fixture", ["exact_4", "exact_12"])
def test_exact_f_max_dominates_support_and_random_starts(
    fixture: str, request: pytest.FixtureRequest
) -> None:
    rng = np.random.default_rng(99)
    for objective in request.getfixturevalue(fixture)[:4]:
        assert objective.f_max >= objective.f(objective.points).max()
        assert objective.f(objective.theta_max) == pytest.approx(objective.f_max, rel=1e-12)
        assert np.all((objective.theta_max >= 0.0) & (objective.theta_max <= 1.0))
        for start in rng.uniform(size=(3, objective.dim)):
            assert objective.f_max >= lbfgsb_numerical(objective, start) - 1e-6


def test_solution_accuracy_per_generator(objectives: dict[str, SyntheticObjective]) -> None:
    published, exact = objectives["published-4"], objectives["exact-4"]
    values = np.array([-1.0, 0.5, 2.0, 10.0])
    np.testing.assert_allclose(published.solution_accuracy(values), values / published.f_max)
    accuracy = exact.solution_accuracy(values)
    assert accuracy.shape == values.shape and np.all(accuracy <= 1.0)
    assert accuracy[-1] == 1.0 and accuracy[0] == pytest.approx(-1.0 / exact.f_max)
    assert exact.solution_accuracy(exact.f_max) == 1.0
    assert isinstance(published.solution_accuracy(0.5), float)


# --- validation ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("theta", "match"),
    [
        (np.zeros(5), r"shape \(4,\) or \(P, 4\), got shape \(5,\)"),
        (np.zeros((2, 3)), r"got shape \(2, 3\)"),
        (np.zeros((2, 2, 4)), r"got shape \(2, 2, 4\)"),
        (np.float64(0.5), r"got shape \(\)"),
        (np.array([0.1, np.nan, 0.2, 0.3]), r"finite, got \[0.1 nan 0.2 0.3\]"),
        (
            torch.tensor([[0.1, 0.2, math.inf, 0.3]], dtype=torch.float64),
            r"finite, got \[\[0.1 0.2 inf 0.3\]\]",
        ),
    ],
)
def test_bad_theta_raises(
    theta: object, match: str, objectives: dict[str, SyntheticObjective]
) -> None:
    objective = objectives["published-4"]
    for method in (objective.f, objective.gap, objective.sim, objective.gradient):
        with pytest.raises(ValueError, match=match):
            method(theta)


def test_bad_arguments_raise(objectives: dict[str, SyntheticObjective]) -> None:
    objective = objectives["published-4"]
    theta = np.full(4, 0.5)
    with pytest.raises(ValueError, match="'robot'"):
        objective.observe(theta, "robot", np.random.default_rng(0))  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="Generator"):
        objective.observe(theta, "real", 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="nan"):
        objective.solution_accuracy(float("nan"))
    with pytest.raises(ValueError, match="two_source=False"):
        make_objective(4, 0, 0, two_source=False).observe(theta, "sim", np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"generator must be one of \('published', 'exact'\)"):
        make_objective(4, 0, 0, generator="gp")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="seed must be >= 0, got -1"):
        make_objective(4, 0, -1)
    with pytest.raises(ValueError, match="index must be >= 0, got -2"):
        make_objective(4, -2, 0)
    with pytest.raises(ValueError, match="n_functions must be >= 1, got 0"):
        make_objectives(4, 0, 0)
    with pytest.raises(TypeError, match=r"got 2\.5"):
        make_objective(2.5, 0, 0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="dimension must be >= 1, got 0"):
        mean_lengthscale(0)
    with pytest.raises(TypeError, match="Generator"):
        sample_lengthscales(4, 0)  # type: ignore[arg-type]


def test_arrays_are_read_only(objectives: dict[str, SyntheticObjective]) -> None:
    objective = objectives["exact-4"]
    with pytest.raises(ValueError, match="read-only"):
        objective.weights[0] = 0.0
    with pytest.raises(AttributeError):
        objective.f_max = 1.0  # type: ignore[misc]


# --- the values "reference"/"corrected" of result files written before the rename --------


@pytest.mark.parametrize(("old", "new"), [("reference", "published"), ("corrected", "exact")])
def test_earlier_generator_values_give_bit_identical_objectives(old: str, new: str) -> None:
    assert check_generator(old) == new and check_generator(new) == new
    built = make_objective(4, 2, 3, generator=new)  # type: ignore[arg-type]
    by_old_value = make_objective(4, 2, 3, generator=old)  # type: ignore[arg-type]
    batch = make_objectives(4, 3, 3, generator=old)  # type: ignore[arg-type]
    theta = uniform(20, 4)
    for objective in (by_old_value, batch[2]):
        assert objective.generator == new
        assert_identical(objective, built)
        np.testing.assert_array_equal(objective.f(theta), built.f(theta))
        np.testing.assert_array_equal(objective.sim(theta), built.sim(theta))


def test_the_pre_release_keyword_mode_is_gone() -> None:
    with pytest.raises(TypeError, match="mode"):
        make_objective(4, 0, 0, mode="corrected")  # type: ignore[call-arg]
    with pytest.raises(ValueError, match=r"\('published', 'exact'\).*'reference' for 'published'"):
        check_generator("paper")


def test_synthetic_task_factory_accepts_the_earlier_values() -> None:
    from simtune.tasks.registry import make_task

    new = make_task("synthetic", dim=4, index=1, seed=2, generator="exact")
    old = make_task("synthetic", dim=4, index=1, seed=2, generator="corrected")
    assert old.objective.generator == new.objective.generator == "exact"
    theta = np.full(4, 0.4)
    assert [old.real(theta), old.sim(theta), old.score(theta)] == [
        new.real(theta),
        new.sim(theta),
        new.score(theta),
    ]
    default = make_task("synthetic", dim=4, index=1, seed=2)
    assert default.objective.generator == "published"
    with pytest.raises(ValueError, match="generator must be one of"):
        make_task("synthetic", dim=4, index=1, seed=2, generator="smooth")


@pytest.mark.parametrize("fixture", ["published_4", "exact_12"])
def test_the_mean_square_method_agrees_with_uniform_monte_carlo(
    fixture: str, request: pytest.FixtureRequest
) -> None:
    # Oracle: an independent uniform sample (a different point set from the method's Sobol set).
    objective: SyntheticObjective = request.getfixturevalue(fixture)[0]
    theta = uniform(20000, objective.dim)
    for which, values in (("f", objective.f(theta)), ("gap", objective.gap(theta))):
        squares = np.square(values)
        error = 4.0 * squares.std() / math.sqrt(squares.size)
        assert objective.mean_square(which) == pytest.approx(squares.mean(), abs=error)
    assert objective.mean_square("f") == objective.mean_square("f")  # the same points each time
    with pytest.raises(ValueError, match="which must be 'f' or 'gap'"):
        objective.mean_square("sim")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n must be >= 1"):
        objective.mean_square("f", n=0)
