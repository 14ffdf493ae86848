"""Single-source derivative GP against autograd of an independently written GP posterior."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from simtune.errors import ShapeError
from simtune.models import DerivativeGP

NOISE = 0.02
OUTPUTSCALE = 1.4


def _k(a: torch.Tensor, b: torch.Tensor, lengthscale: torch.Tensor) -> torch.Tensor:
    diff = (a[:, None, :] - b[None, :, :]) / lengthscale
    return OUTPUTSCALE * torch.exp(-0.5 * (diff**2).sum(-1))


def _data(dim: int, n: int = 7, seed: int = 0):
    rng = np.random.default_rng(seed)
    x = torch.as_tensor(rng.uniform(size=(n, dim)))
    y = torch.as_tensor(np.sin(3 * x.numpy()).sum(1) + 0.1 * rng.normal(size=n))
    lengthscale = torch.as_tensor(rng.uniform(0.25, 0.6, dim))
    theta = torch.as_tensor(rng.uniform(0.2, 0.8, dim))
    return x, y, lengthscale, theta


def _oracle_mean(x, y, lengthscale, mean=0.0):
    a = _k(x, x, lengthscale) + NOISE * torch.eye(x.shape[0], dtype=torch.float64)
    alpha = torch.linalg.solve(a, (y - mean).reshape(-1, 1))
    return lambda t: mean + (_k(t.reshape(1, -1), x, lengthscale) @ alpha)[0, 0]


def _oracle_cov(x, lengthscale):
    a = _k(x, x, lengthscale) + NOISE * torch.eye(x.shape[0], dtype=torch.float64)

    def cov(t1, t2):
        k1 = _k(t1.reshape(1, -1), x, lengthscale)
        k2 = _k(x, t2.reshape(1, -1), lengthscale)
        prior = _k(t1.reshape(1, -1), t2.reshape(1, -1), lengthscale)
        return (prior - k1 @ torch.linalg.solve(a, k2))[0, 0]

    return cov


def _gp(x, y, lengthscale, mean=0.0) -> DerivativeGP:
    return DerivativeGP(
        x, y, lengthscale=lengthscale, outputscale=OUTPUTSCALE, noise=NOISE, mean=mean
    )


@pytest.mark.parametrize("dim", [1, 2, 5])
def test_gradient_mean_is_autograd_of_posterior_mean(dim: int) -> None:
    x, y, lengthscale, theta = _data(dim, seed=dim)
    expected = torch.func.grad(_oracle_mean(x, y, lengthscale))(theta)
    torch.testing.assert_close(_gp(x, y, lengthscale).gradient_posterior(theta).mean, expected)


@pytest.mark.parametrize("dim", [1, 2, 5])
def test_gradient_covariance_is_mixed_derivative_of_posterior_covariance(dim: int) -> None:
    x, y, lengthscale, theta = _data(dim, seed=10 + dim)
    cov = _oracle_cov(x, lengthscale)
    expected = torch.func.jacrev(torch.func.jacrev(cov, argnums=0), argnums=1)(theta, theta.clone())
    got = _gp(x, y, lengthscale).gradient_posterior(theta).covariance
    torch.testing.assert_close(got, expected, rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("dim", [1, 2, 5])
def test_gradient_covariance_is_symmetric_psd(dim: int) -> None:
    x, y, lengthscale, theta = _data(dim, n=15, seed=20 + dim)
    cov = _gp(x, y, lengthscale).gradient_posterior(theta).covariance
    torch.testing.assert_close(cov, cov.T, rtol=0, atol=0)
    assert float(torch.linalg.eigvalsh(cov).min()) >= -1e-10


@pytest.mark.parametrize("dim", [1, 2, 5])
def test_no_data_gives_the_prior(dim: int) -> None:
    lengthscale = torch.linspace(0.2, 0.7, dim, dtype=torch.float64)
    gp = DerivativeGP(
        torch.zeros(0, dim), torch.zeros(0), lengthscale=lengthscale, outputscale=2.0, noise=0.1
    )
    mean, cov = gp.gradient_posterior(torch.full((dim,), 0.3))
    torch.testing.assert_close(mean, torch.zeros(dim, dtype=torch.float64))
    torch.testing.assert_close(cov, torch.diag(2.0 / lengthscale**2))


def test_far_away_data_leaves_the_prior() -> None:
    x, y, lengthscale, theta = _data(2, seed=5)
    gp = _gp(x + 100.0, y, lengthscale)
    mean, cov = gp.gradient_posterior(theta)
    torch.testing.assert_close(mean, torch.zeros(2, dtype=torch.float64), atol=1e-12, rtol=0)
    torch.testing.assert_close(cov, torch.diag(OUTPUTSCALE / lengthscale**2))


@pytest.mark.parametrize("dim", [1, 2, 5])
def test_nonzero_prior_mean_is_subtracted(dim: int) -> None:
    x, y, lengthscale, theta = _data(dim, seed=30 + dim)
    prior_mean = 2.5
    expected = torch.func.grad(_oracle_mean(x, y, lengthscale, prior_mean))(theta)
    got = _gp(x, y, lengthscale, mean=prior_mean).gradient_posterior(theta).mean
    torch.testing.assert_close(got, expected)
    # Equivalent to a zero-mean model on shifted targets, and not the mean-ignoring result.
    torch.testing.assert_close(
        got, _gp(x, y - prior_mean, lengthscale).gradient_posterior(theta).mean
    )
    ignored = _gp(x, y, lengthscale).gradient_posterior(theta).mean
    assert float((got - ignored).abs().max()) > 1e-3


def test_function_posterior_matches_closed_form() -> None:
    x, y, lengthscale, _ = _data(3, seed=40)
    test = torch.as_tensor(np.random.default_rng(1).uniform(size=(4, 3)))
    gp = _gp(x, y, lengthscale, mean=0.7)
    a = _k(x, x, lengthscale) + NOISE * torch.eye(x.shape[0], dtype=torch.float64)
    cross = _k(test, x, lengthscale)
    mean = 0.7 + cross @ torch.linalg.solve(a, y - 0.7)
    var = OUTPUTSCALE - torch.einsum("ij,ji->i", cross, torch.linalg.solve(a, cross.T))
    post = gp.posterior(test)
    torch.testing.assert_close(post.mean, mean)
    torch.testing.assert_close(post.variance, var)
    far = gp.posterior(test + 50.0)
    torch.testing.assert_close(far.mean, torch.full((4,), 0.7, dtype=torch.float64))


def test_condition_equals_fresh_model() -> None:
    x, y, lengthscale, theta = _data(3, n=9, seed=50)
    extended = _gp(x[:5], y[:5], lengthscale).condition(x[5:], y[5:])
    fresh = _gp(x, y, lengthscale)
    torch.testing.assert_close(extended.cholesky_factor, fresh.cholesky_factor)
    for got, want in zip(
        extended.gradient_posterior(theta), fresh.gradient_posterior(theta), strict=True
    ):
        torch.testing.assert_close(got, want)


def test_condition_one_point_at_a_time_equals_fresh_model() -> None:
    x, y, lengthscale, theta = _data(2, n=6, seed=51)
    gp = DerivativeGP(
        torch.zeros(0, 2), [], lengthscale=lengthscale, outputscale=OUTPUTSCALE, noise=NOISE
    )
    for i in range(6):
        gp = gp.condition(x[i], y[i : i + 1])
    fresh = _gp(x, y, lengthscale)
    torch.testing.assert_close(gp.cholesky_factor, fresh.cholesky_factor)
    torch.testing.assert_close(
        gp.gradient_posterior(theta).mean, fresh.gradient_posterior(theta).mean
    )


@pytest.mark.parametrize("index", [0, 4, 8])
def test_remove_equals_fresh_model(index: int) -> None:
    x, y, lengthscale, theta = _data(3, n=9, seed=52)
    keep = [i for i in range(9) if i != index]
    removed = _gp(x, y, lengthscale, mean=0.3).remove(index)
    fresh = _gp(x[keep], y[keep], lengthscale, mean=0.3)
    torch.testing.assert_close(removed.cholesky_factor, fresh.cholesky_factor)
    torch.testing.assert_close(removed.train_X, fresh.train_X)
    for got, want in zip(
        removed.gradient_posterior(theta), fresh.gradient_posterior(theta), strict=True
    ):
        torch.testing.assert_close(got, want)


def test_condition_does_not_modify_the_original() -> None:
    x, y, lengthscale, theta = _data(2, seed=53)
    gp = _gp(x, y, lengthscale)
    before = gp.gradient_posterior(theta)
    gp.condition(theta, [1.0])
    gp.remove(0)
    assert gp.n == x.shape[0]
    torch.testing.assert_close(gp.gradient_posterior(theta).mean, before.mean)


def test_near_duplicate_points_condition_without_failure() -> None:
    x, y, lengthscale, theta = _data(2, n=4, seed=54)
    gp = DerivativeGP(x, y, lengthscale=lengthscale, outputscale=1.0, noise=1e-12)
    twin = gp.condition(x[:1] + 1e-13, y[:1])
    mean, cov = twin.gradient_posterior(theta)
    assert bool(torch.all(torch.isfinite(mean))) and bool(torch.all(torch.isfinite(cov)))


def test_non_finite_targets_are_rejected() -> None:
    x, y, lengthscale, _ = _data(2, seed=55)
    y[1] = float("nan")
    with pytest.raises(ValueError, match="train_Y contains non-finite values"):
        _gp(x, y, lengthscale)
    gp = _gp(x[:3], torch.zeros(3), lengthscale)
    with pytest.raises(ValueError, match="new_Y contains non-finite values"):
        gp.condition(x[3:4], [float("inf")])


def test_shape_errors_name_the_argument() -> None:
    x, y, lengthscale, _ = _data(2, seed=56)
    with pytest.raises(ShapeError, match="train_Y has 3 values for 7 inputs"):
        _gp(x, y[:3], lengthscale)
    gp = _gp(x, y, lengthscale)
    with pytest.raises(ShapeError, match="theta must have 2 entries"):
        gp.gradient_posterior(torch.zeros(3))
    with pytest.raises(ShapeError, match="new_X must have shape n x 2"):
        gp.condition(torch.zeros(1, 3), [0.0])
    with pytest.raises(IndexError, match="out of range"):
        gp.remove(7)
    with pytest.raises(ShapeError, match="cannot infer the dimension"):
        DerivativeGP(torch.zeros(0), [], lengthscale=0.3, outputscale=1.0, noise=0.1)


def test_with_mean_matches_a_model_built_with_that_mean() -> None:
    """Oracle: the same data conditioned from scratch under the new constant mean."""
    from simtune.models.gp import MultiSourceDerivativeGP
    from simtune.models.kernels import SEKernel

    rng = np.random.default_rng(0)
    x = torch.from_numpy(rng.uniform(size=(7, 3)))
    y = torch.from_numpy(rng.normal(size=7)) - 3.0
    kernel = SEKernel.create([0.4, 0.5, 0.6], 1.5, 3)
    before = MultiSourceDerivativeGP(x, y, kernel=kernel, noise=0.01, mean=0.0, n_sources=1)
    fresh = MultiSourceDerivativeGP(x, y, kernel=kernel, noise=0.01, mean=-3.0, n_sources=1)
    moved = before.with_mean(-3.0)
    test = torch.from_numpy(rng.uniform(size=(5, 3)))
    torch.testing.assert_close(moved.posterior(test).mean, fresh.posterior(test).mean)
    torch.testing.assert_close(moved.posterior(test).variance, fresh.posterior(test).variance)
    g_moved, g_fresh = moved.gradient_posterior(test[0]), fresh.gradient_posterior(test[0])
    torch.testing.assert_close(g_moved.mean, g_fresh.mean)
    assert before.mean == 0.0  # the original is unchanged
    with pytest.raises(ValueError, match="finite"):
        before.with_mean(float("inf"))
