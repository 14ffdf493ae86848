"""Hyperparameters from the simulator: design, MAP fit, gap refit (simtune.models.prior).

Oracles: exact GP samples drawn with numpy at the design points from known hyperparameters
(the fit must recover them), the Latin-hypercube property counted directly, numpy variances.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from simtune.models.prior import (
    GAP_FRACTION,
    Prior,
    PriorWarning,
    default_design_size,
    design_levels,
    design_region,
    fit_hyperparameters,
    fit_prior,
    space_filling_design,
)


def _se(a: np.ndarray, b: np.ndarray, lengthscale: np.ndarray, outputscale: float) -> np.ndarray:
    diff = (a[:, None, :] - b[None, :, :]) / lengthscale
    return outputscale * np.exp(-0.5 * np.sum(diff**2, axis=-1))


def _gp_sample(X, lengthscale, outputscale, noise, mean, seed):
    rng = np.random.default_rng(seed)
    K = _se(X, X, lengthscale, outputscale) + (noise + 1e-10) * np.eye(len(X))
    return mean + np.linalg.cholesky(K) @ rng.standard_normal(len(X))


def _log_marginal(X, y, lengthscale, outputscale, noise, mean) -> float:
    K = _se(X, X, lengthscale, outputscale) + noise * np.eye(len(X))
    L = np.linalg.cholesky(K)
    a = np.linalg.solve(L, y - mean)
    return float(-0.5 * a @ a - np.log(np.diag(L)).sum())


def test_the_design_starts_at_x0_stays_in_the_region_and_is_latin_per_level() -> None:
    d, n = 5, 41
    x0 = np.array([0.2, 0.5, 0.5, 0.9, 0.5])
    lower, upper = np.zeros(d), np.ones(d)
    design = space_filling_design(x0, lower, upper, n, seed=3)
    assert design.shape == (n, d)
    assert np.array_equal(design[0], x0)
    assert np.all(design >= lower) and np.all(design <= upper)
    sizes = design_levels(n)
    assert sum(sizes) == n - 1 and len(sizes) == 4
    half = np.maximum(x0 - lower, upper - x0)
    start = 1
    for k, size in enumerate(sizes):
        level = design[start : start + size]
        start += size
        box_lower = np.maximum(lower, x0 - half * 0.5**k)
        box_upper = np.minimum(upper, x0 + half * 0.5**k)
        assert np.all(level >= box_lower - 1e-12) and np.all(level <= box_upper + 1e-12)
        # Latin: every one of `size` equal slices of every dimension holds exactly one point.
        slices = np.floor((level - box_lower) / (box_upper - box_lower) * size).astype(int)
        for j in range(d):
            assert sorted(slices[:, j].tolist()) == list(range(size))


def test_the_design_is_reproducible_from_its_seed() -> None:
    args = (np.full(3, 0.5), np.zeros(3), np.ones(3), 20)
    assert np.array_equal(space_filling_design(*args, seed=1), space_filling_design(*args, seed=1))
    assert not np.array_equal(space_filling_design(*args, seed=1), space_filling_design(*args, 2))


def test_design_region_and_size_defaults_and_errors() -> None:
    assert default_design_size(3) == 30 and default_design_size(1) == 10
    lower, upper = design_region([0.5, 0.5], ([0, 0], [1, 1]), radius=0.1)
    assert np.allclose(lower, 0.4) and np.allclose(upper, 0.6)
    with pytest.raises(ValueError, match="needs a design region"):
        design_region([0.5], None, None)
    with pytest.raises(ValueError, match="outside the bounds"):
        design_region([2.0], ([0], [1]))
    with pytest.raises(ValueError, match="radius must be positive"):
        design_region([0.5], None, radius=0.0)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_map_fit_recovers_known_hyperparameters_of_a_gp_sample(seed: int) -> None:
    d = 3
    lengthscale = np.array([0.1, 0.2, 0.3])
    outputscale, noise, mean = 2.0, 0.01, 1.5
    lower, upper = np.zeros(d), np.ones(d)
    X = space_filling_design(np.full(d, 0.5), lower, upper, 200, seed=seed)
    y = _gp_sample(X, lengthscale, outputscale, noise, mean, seed=10 + seed)
    prior = fit_hyperparameters(X, y, lower, upper)
    ratio = prior.lengthscale / lengthscale
    # The target of issue 14: the median over dimensions within a factor 1.5; each within 2.
    assert 1 / 1.5 < np.median(ratio) < 1.5, ratio
    assert np.all((ratio > 0.5) & (ratio < 2.0)), ratio
    # σ_f² of one sample on a bounded domain is poorly identified (the sample's own variance
    # scatters): require a factor 3, and that the fit explains the data at least as well as the
    # truth (numpy log marginal likelihood; the hyperpriors are weak).
    assert 1 / 3 < prior.outputscale / outputscale < 3.0
    assert 0.5 < prior.noise / noise < 2.0
    fitted = _log_marginal(X, y, prior.lengthscale, prior.outputscale, prior.noise, prior.mean)
    assert fitted >= _log_marginal(X, y, lengthscale, outputscale, noise, mean) - 1.0
    assert abs(prior.mean - mean) < 1.5  # one prior standard deviation √2
    assert prior.n == 200 and prior.warnings == ()


def test_fit_prior_calls_the_simulator_once_per_design_point() -> None:
    calls = []

    def sim(theta: np.ndarray) -> float:
        calls.append(theta.copy())
        return float(np.sin(5 * theta[0]) + np.cos(3 * theta[1]))

    prior = fit_prior(sim, [0.5, 0.5], ([0, 0], [1, 1]), seed=4)
    assert len(calls) == prior.n == default_design_size(2)
    assert np.array_equal(np.stack(calls), space_filling_design([0.5, 0.5], [0, 0], [1, 1], 20, 4))
    kwargs = prior.optimizer_kwargs("s-hci-gibo")
    assert kwargs["sim_outputscale"] == pytest.approx(GAP_FRACTION * prior.outputscale)
    assert kwargs["delta"] == pytest.approx(0.5 * np.mean(prior.lengthscale))
    from simtune import SHCIGIBO

    SHCIGIBO([0.5, 0.5], bounds=([0, 0], [1, 1]), **kwargs).ask()
    with pytest.raises(ValueError, match="method must be"):
        prior.optimizer_kwargs("ars")


def test_a_dimension_the_simulator_ignores_is_flagged_at_the_edge() -> None:
    def sim(theta: np.ndarray) -> float:
        return float(np.sin(6 * theta[0]))  # constant along dimension 1

    with pytest.warns(PriorWarning, match=r"dimensions \[1\] exceed"):
        prior = fit_prior(sim, [0.5, 0.5], ([0, 0], [1, 1]))
    assert prior.lengthscale[1] > 2.0 and 0.05 < prior.lengthscale[0] < 0.5


def test_noise_only_data_and_constant_data_are_reported() -> None:
    rng = np.random.default_rng(0)
    with pytest.warns(PriorWarning, match="mostly like noise"):
        fit_prior(lambda t: float(rng.standard_normal()), [0.5], ([0], [1]), n=40)
    with pytest.raises(ValueError, match="same value"):
        fit_prior(lambda t: 3.0, [0.5], ([0], [1]))
    with pytest.raises(ValueError, match="returned nan"):
        fit_prior(lambda t: float("nan"), [0.5], ([0], [1]))


def test_prior_to_dict_round_trips_the_numbers() -> None:
    prior = Prior(np.array([0.2, 0.4]), 1.0, 1e-6, 0.5, 20, np.zeros(2), np.ones(2))
    data = prior.to_dict()
    assert data["lengthscale"] == [0.2, 0.4] and data["n"] == 20
    assert prior.robot_noise == pytest.approx(1e-3) and prior.sim_noise == pytest.approx(1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert prior.delta == pytest.approx(0.15)
