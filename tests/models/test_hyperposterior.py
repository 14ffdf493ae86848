"""The hyperparameter posterior (issue 27) against independent numpy oracles.

Oracles: the log posterior written out with numpy (slogdet, solve), its minimum by
scipy's Nelder-Mead, the GLS estimate by normal equations, the mean's estimation variance as the
limit of a kernel with a huge constant term (a flat prior on the mean), and the offsets of a
multi-source model by brute-force conditioning.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.optimize import minimize

from simtune.hci import exact_improvement_probability
from simtune.models.gp import DerivativeGP, MultiSourceDerivativeGP
from simtune.models.hyperposterior import (
    Hyperprior,
    _Evidence,
    fit_hyperposterior,
    standard_normals,
)
from simtune.models.kernels import SEKernel


def _se(a: np.ndarray, b: np.ndarray, lengthscale: np.ndarray, scale: float) -> np.ndarray:
    diff = (a[:, None, :] - b[None, :, :]) / lengthscale
    return scale * np.exp(-0.5 * (diff**2).sum(-1))


def _data(seed: int, n: int = 25, d: int = 3, true_l: float = 0.3, noise: float = 0.01):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 1, (n, d))
    cov = _se(x, x, np.full(d, true_l), 1.0) + noise * np.eye(n)
    y = 0.7 + np.linalg.cholesky(cov) @ rng.standard_normal(n)
    return x, y


def _numpy_objective(x, y, l0, s0, n0, widths, z, gls: bool, mean: float = 0.0) -> float:
    """−log p(y | z) − log N(z; 0, w²) up to a constant, written independently."""
    zl, zf, zn = z
    cov = _se(x, x, l0 * np.exp(zl), s0 * np.exp(zf)) + n0 * np.exp(zn) * np.eye(len(y))
    cov += 1e-10 * s0 * np.eye(len(y))
    _, logdet = np.linalg.slogdet(cov)
    if gls:
        ones = np.ones(len(y))
        inv_ones = np.linalg.solve(cov, ones)
        beta = float(ones @ np.linalg.solve(cov, y)) / float(ones @ inv_ones)
        r = y - beta
        extra = float(np.log(ones @ inv_ones))
    else:
        r = y - mean
        extra = 0.0
    fit = float(r @ np.linalg.solve(cov, r))
    return 0.5 * (fit + logdet + extra + float(((np.asarray(z) / widths) ** 2).sum()))


@pytest.mark.parametrize("gls", [False, True])
def test_the_log_posterior_matches_a_numpy_oracle(gls: bool) -> None:
    x, y = _data(0)
    l0, s0, n0 = np.full(3, 0.4), 1.5, 0.02
    model = DerivativeGP(x, y, lengthscale=l0, outputscale=s0, noise=n0)
    prior = Hyperprior()
    names = ("lengthscale", "outputscale", "noise")
    widths = prior.widths[:3]
    evidence = _Evidence(model, names, widths, None, () if gls else None)
    rng = np.random.default_rng(1)
    for _ in range(5):
        z = rng.normal(0, 0.5, 3)
        ours = float(evidence(torch.as_tensor(z)))
        oracle = _numpy_objective(x, y, l0, s0, n0, widths, z, gls)
        assert ours == pytest.approx(oracle, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("told", [0.2, 0.45])
def test_the_mode_is_the_minimum_of_the_oracle_and_moves_toward_the_truth(told: float) -> None:
    x, y = _data(2, n=40, true_l=0.3)
    l0 = np.full(3, told)
    model = DerivativeGP(x, y, lengthscale=l0, outputscale=1.0, noise=0.01)
    prior = Hyperprior()
    hyper = fit_hyperposterior(model, prior, standard_normals(prior.samples, 0), sources=())
    widths = prior.widths[:3]
    oracle = minimize(
        lambda z: _numpy_objective(x, y, l0, 1.0, 0.01, widths, z, gls=True),
        np.zeros(3),
        method="Nelder-Mead",
        options={"xatol": 1e-8, "fatol": 1e-12, "maxiter": 4000},
    )
    np.testing.assert_allclose(hyper.mode, oracle.x, atol=2e-4)
    # A lengthscale told too short is lengthened, one told too long is shortened.
    factor = hyper.factor("lengthscale")
    assert (factor > 1.0) if told < 0.3 else (factor < 1.0)
    # The Laplace covariance is the inverse Hessian of the oracle at the mode (finite
    # differences of the numpy objective).
    step = 1e-4
    hessian = np.zeros((3, 3))
    f = lambda z: _numpy_objective(x, y, l0, 1.0, 0.01, widths, z, gls=True)  # noqa: E731
    for i in range(3):
        for j in range(3):
            e_i, e_j = np.eye(3)[i] * step, np.eye(3)[j] * step
            z = hyper.mode
            hessian[i, j] = (
                f(z + e_i + e_j) - f(z + e_i - e_j) - f(z - e_i + e_j) + f(z - e_i - e_j)
            ) / (4 * step * step)
    np.testing.assert_allclose(np.linalg.inv(hyper.covariance), hessian, rtol=1e-3, atol=1e-3)


def test_the_gls_mean_is_the_normal_equations_estimate() -> None:
    x, y = _data(3)
    model = DerivativeGP(x, y, lengthscale=0.3, outputscale=1.0, noise=0.01)
    cov = _se(x, x, np.full(3, 0.3), 1.0) + 0.01 * np.eye(len(y))
    ones = np.ones(len(y))
    beta = ones @ np.linalg.solve(cov, y) / (ones @ np.linalg.solve(cov, ones))
    mean, offsets = model.gls_mean()
    assert mean == pytest.approx(beta, rel=1e-9) and offsets == {}


def _two_source_model(offset: float = 0.0) -> tuple[MultiSourceDerivativeGP, np.ndarray]:
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 1, (30, 2))
    source = np.array([0] * 10 + [1] * 20)
    y = np.sin(3 * x[:, 0]) + np.cos(2 * x[:, 1]) + np.where(source == 1, 1.5, 0.0)
    y = y + 0.05 * rng.standard_normal(30)
    model = MultiSourceDerivativeGP(
        x,
        y,
        source,
        kernel=SEKernel.create(0.4, 1.0, 2),
        noise=[0.01, 0.005],
        gaps={1: SEKernel.create(0.4, 0.2, 2)},
        offsets={1: offset} if offset else None,
    )
    return model, source


def test_gls_estimates_the_simulator_offset_by_normal_equations() -> None:
    model, source = _two_source_model()
    x, y = model.train_X.numpy(), model.train_Y.numpy()
    cov = _se(x, x, np.full(2, 0.4), 1.0) + np.where(
        (source[:, None] == 1) & (source[None, :] == 1), _se(x, x, np.full(2, 0.4), 0.2), 0.0
    )
    cov += np.diag(np.where(source == 1, 0.005, 0.01))
    basis = np.stack([np.ones(30), (source == 1).astype(float)], axis=1)
    beta = np.linalg.solve(basis.T @ np.linalg.solve(cov, basis), basis.T @ np.linalg.solve(cov, y))
    mean, offsets = model.gls_mean([1])
    np.testing.assert_allclose([mean, offsets[1]], beta, rtol=1e-8)
    # Without robot data the offset is not identified and stays 0.
    sim_only = MultiSourceDerivativeGP(
        x[10:], y[10:], source[10:], kernel=model.kernel, noise=model.noise, gaps=model.gaps
    )
    assert sim_only.gls_mean([1])[1] == {}


def test_an_offset_shifts_the_source_prior_mean_as_brute_force_conditioning() -> None:
    model, source = _two_source_model(offset=1.5)
    x, y = model.train_X.numpy(), model.train_Y.numpy()
    cov_f = _se(x, x, np.full(2, 0.4), 1.0)
    gap = np.where(
        (source[:, None] == 1) & (source[None, :] == 1), _se(x, x, np.full(2, 0.4), 0.2), 0
    )
    cov = cov_f + gap + np.diag(np.where(source == 1, 0.005, 0.01))
    star = np.array([[0.3, 0.6]])
    k_star = _se(star, x, np.full(2, 0.4), 1.0)
    residual = y - np.where(source == 1, 1.5, 0.0)
    expected = float((k_star @ np.linalg.solve(cov, residual))[0])
    assert float(model.posterior(star).mean[0]) == pytest.approx(expected, rel=1e-9)
    k_sim = k_star + _se(star, x, np.full(2, 0.4), 0.2) * (source == 1)
    expected_sim = 1.5 + float((k_sim @ np.linalg.solve(cov, residual))[0])
    assert float(model.posterior(star, source=1).mean[0]) == pytest.approx(expected_sim, rel=1e-9)
    restored = MultiSourceDerivativeGP.from_state(model.to_state())
    assert restored.offsets == {1: 1.5}


def test_the_mean_estimation_variance_is_the_flat_prior_limit() -> None:
    """With the mean estimated, the difference variance is that of a GP whose kernel has a
    huge constant term c (a flat prior on the mean), as c → ∞."""
    from simtune.models.hyperposterior import _difference

    x, y = _data(5, n=12)
    model = DerivativeGP(x, y, lengthscale=0.5, outputscale=1.0, noise=0.01)
    model = model.with_mean(*model.gls_mean())
    start = x[0] + 0.01
    ends = start + np.array([[0.1, 0.0, 0.0], [0.0, -0.2, 0.1]])
    mean, variance = _difference(model, start, ends, ())
    c = 1e5
    points = np.vstack([x, start[None, :], ends])
    big = _se(points, points, np.full(3, 0.5), 1.0) + c
    n = len(y)
    a = big[:n, :n] + 0.01 * np.eye(n)
    for j in range(2):
        w = np.zeros(len(points))
        w[n + 1 + j], w[n] = 1.0, -1.0  # f(end_j) − f(start)
        cross = big[:n] @ w
        prior = w @ big @ w
        exact_var = prior - cross @ np.linalg.solve(a, cross)
        exact_mean = cross @ np.linalg.solve(a, y)
        assert variance[j] == pytest.approx(exact_var, rel=1e-3)
        assert mean[j] == pytest.approx(exact_mean, rel=1e-4, abs=1e-6)


def test_a_narrow_hyperprior_gives_the_point_estimate_probability() -> None:
    x, y = _data(6)
    model = DerivativeGP(x, y, lengthscale=0.3, outputscale=1.0, noise=0.01)
    prior = Hyperprior(lengthscale=1e-6, outputscale=1e-6, noise=1e-6, gap=1e-6)
    hyper = fit_hyperposterior(model, prior, standard_normals(prior.samples, 0))
    start, ends = x[1], x[1] + np.array([[0.05, 0.0, 0.0], [0.0, 0.1, -0.05]])
    point = model.difference_posterior(start, ends)
    expected = exact_improvement_probability(point.mean, point.variance)
    np.testing.assert_allclose(hyper.improvement_probabilities(start, ends), expected, atol=1e-5)


def test_the_draws_are_antithetic_and_the_average_is_over_them() -> None:
    normals = standard_normals(8, 3)
    np.testing.assert_array_equal(normals[:4], -normals[4:])
    x, y = _data(7)
    model = DerivativeGP(x, y, lengthscale=0.3, outputscale=1.0, noise=0.01)
    hyper = fit_hyperposterior(model, Hyperprior(samples=8), normals)
    start, ends = x[2], x[2] + np.array([[0.05, 0.05, 0.0]])
    each = [
        exact_improvement_probability(*m.difference_posterior(start, ends)) for m in hyper.models
    ]
    assert hyper.improvement_probabilities(start, ends)[0] == pytest.approx(np.mean(each))


def test_bad_hyperpriors_are_refused() -> None:
    with pytest.raises(ValueError, match="width noise"):
        Hyperprior(noise=0.0)
    with pytest.raises(ValueError, match="even integer"):
        Hyperprior(samples=3)
    with pytest.raises(ValueError, match="unknown hyperprior"):
        Hyperprior.create({"lenghtscale": 0.3})
    with pytest.raises(ValueError, match="width fitted_ard"):
        Hyperprior(fitted_ard=-0.1)
    with pytest.raises(ValueError, match="width ard"):
        Hyperprior(ard=float("nan"))
    assert Hyperprior.create(Hyperprior(fitted_ard=0.3).to_dict()) == Hyperprior(fitted_ard=0.3)


def test_the_ard_uncertainty_is_the_inverse_fisher_information_by_monte_carlo() -> None:
    """Oracle: the Fisher information as the Monte Carlo mean of the score's outer product
    over y ~ N(0, A), the score by autograd of an independently written log likelihood."""
    from simtune.models.hyperposterior import ard_uncertainty

    rng = np.random.default_rng(8)
    n, d = 14, 2
    x = rng.uniform(0, 1, (n, d))
    lengthscale, scale, noise = np.array([0.3, 0.6]), 1.3, 0.05
    cov = _se(x, x, lengthscale, scale) + (noise + 1e-10 * scale) * np.eye(n)
    xt = torch.as_tensor(x)

    def log_likelihood(z: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        l = torch.as_tensor(lengthscale) * torch.exp(z[:d])
        diff = (xt[:, None, :] - xt[None, :, :]) / l
        a = scale * torch.exp(z[d]) * torch.exp(-0.5 * (diff**2).sum(-1))
        a = a + (noise * torch.exp(z[d + 1]) + 1e-10 * scale) * torch.eye(n, dtype=torch.float64)
        return torch.distributions.MultivariateNormal(
            torch.zeros(n, dtype=torch.float64), a
        ).log_prob(y)

    chol = np.linalg.cholesky(cov)
    information = np.zeros((d + 2, d + 2))
    draws = 3000
    for _ in range(draws):
        y = torch.as_tensor(chol @ rng.standard_normal(n))
        z = torch.zeros(d + 2, dtype=torch.float64, requires_grad=True)
        (score,) = torch.autograd.grad(log_likelihood(z, y), z)
        information += np.outer(score.numpy(), score.numpy()) / draws
    width = 1.0
    expected = np.sqrt(np.diag(np.linalg.inv(information + np.eye(d + 2) / width**2))[:d])
    ours = ard_uncertainty(x, lengthscale, scale, noise, width=width)
    np.testing.assert_allclose(ours, np.minimum(expected, width), rtol=0.1)


def test_the_supported_factor_is_one_unless_the_interval_excludes_it() -> None:
    x, y = _data(9, n=40, true_l=0.3)
    normals = standard_normals(16, 0)
    near = fit_hyperposterior(
        DerivativeGP(x, y, lengthscale=0.3, outputscale=1.0, noise=0.01), Hyperprior(), normals
    )
    far = fit_hyperposterior(
        DerivativeGP(x, y, lengthscale=1.5, outputscale=1.0, noise=0.01), Hyperprior(), normals
    )
    for hyper in (near, far):
        entry = hyper.summary()["lengthscale"]
        expected = min(max(1.0, entry["low"]), entry["high"])
        assert hyper.supported_factor("lengthscale") == pytest.approx(expected, rel=1e-9)
    assert far.supported_factor("lengthscale") < 1.0  # a lengthscale told 5x too long
    assert near.supported_factor("gap") == 1.0  # not a factor of this model
