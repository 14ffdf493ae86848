"""EI-BO against a dense-grid closed-form EI and on a 1-d quadratic."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from simtune.optimizers import EIBO, make_optimizer

BOUNDS = ([0.0], [1.0])


def numpy_posterior(train_x, train_y, x, lengthscale, outputscale, noise):
    """Dense GP posterior mean and std (an oracle independent of simtune's Cholesky code)."""

    def k(a, b):
        return outputscale * np.exp(-0.5 * ((a[:, None, 0] - b[None, :, 0]) / lengthscale) ** 2)

    gram = k(train_x, train_x) + noise * np.eye(len(train_x))
    cross = k(x, train_x)
    mean = cross @ np.linalg.solve(gram, train_y)
    var = outputscale - np.einsum("ij,ji->i", cross, np.linalg.solve(gram, cross.T))
    return mean, np.sqrt(np.maximum(var, 0.0))


def test_query_maximizes_expected_improvement_on_a_grid() -> None:
    optimizer = EIBO([0.5], bounds=BOUNDS, lengthscale=0.15, noise=1e-3, seed=4)
    f = lambda x: float(np.sin(6.0 * x[0]))  # noqa: E731
    for _ in range(4):
        query = optimizer.ask()
        optimizer.tell(query, f(query.theta))
    query = optimizer.ask()
    train_x = optimizer.model.train_X.numpy()
    train_y = optimizer.model.train_Y.numpy()
    grid = np.linspace(0.0, 1.0, 20001)[:, None]
    mean, std = numpy_posterior(train_x, train_y, grid, 0.15, 1.0, 1e-3)
    z = (mean - train_y.max()) / std
    ei = std * (z * norm.cdf(z) + norm.pdf(z))
    assert abs(query.theta[0] - grid[np.argmax(ei), 0]) < 2e-3


def test_finds_the_maximum_of_a_quadratic() -> None:
    optimizer = EIBO([0.5], bounds=BOUNDS, lengthscale=0.3, noise=1e-4, seed=0)
    f = lambda x: float(-((x[0] - 0.23) ** 2))  # noqa: E731
    for _ in range(12):
        query = optimizer.ask()
        optimizer.tell(query, f(query.theta))
    assert optimizer.history[0][0].theta.tolist() == [0.5]
    assert abs(optimizer.theta[0] - 0.23) < 0.005
    last = np.array([q.theta[0] for q, _ in optimizer.history[-5:]])
    assert np.sum(np.abs(last - 0.23) < 0.01) >= 3  # the queries converge, not only theta


def test_theta_is_the_evaluated_point_with_the_highest_posterior_mean() -> None:
    optimizer = EIBO([0.5, 0.5], bounds=([0, 0], [1, 1]), lengthscale=0.2, seed=1)
    rng = np.random.default_rng(0)
    for _ in range(6):
        query = optimizer.ask()
        optimizer.tell(query, float(-np.sum(query.theta**2) + 0.3 * rng.standard_normal()))
    points = np.array([q.theta for q, _ in optimizer.history])
    means = optimizer.model.posterior(points).mean.numpy()
    np.testing.assert_array_equal(optimizer.theta, points[np.argmax(means)])


def test_needs_bounds() -> None:
    with pytest.raises(ValueError, match="bounds"):
        EIBO([0.5], bounds=None, lengthscale=0.2)


def test_closed_form_and_botorch_posteriors_ask_the_same_points() -> None:
    """The two evaluations of log EI agree to rounding; L-BFGS-B's stopping can move the
    maximizer by ~1e-8, not more."""
    settings = {"bounds": ([0, 0], [1, 1]), "lengthscale": 0.25, "seed": 3}
    fast = EIBO([0.5, 0.5], **settings)
    slow = EIBO([0.5, 0.5], posterior="botorch", **settings)
    assert fast.posterior == "closed-form"
    for _ in range(6):
        a, b = fast.ask(), slow.ask()
        np.testing.assert_allclose(a.theta, b.theta, atol=1e-6, rtol=0)
        value = float(np.sin(5.0 * a.theta[0]) * np.cos(3.0 * a.theta[1]))
        fast.tell(a, value)
        slow.tell(b, value, theta=a.theta)


def test_the_posterior_and_gradient_defaults_and_refused_values() -> None:
    optimizer = EIBO([0.5], bounds=BOUNDS, lengthscale=0.2)
    config = optimizer.config()
    keys = ("posterior", "gradient", "num_restarts", "raw_samples")
    assert tuple(config[k] for k in keys) == ("closed-form", "closed-form", 10, 512)
    botorch = EIBO([0.5], bounds=BOUNDS, lengthscale=0.2, posterior="botorch").config()
    assert make_optimizer("ei-bo", **botorch).posterior == "botorch"
    with pytest.raises(ValueError, match="posterior must be one of"):
        EIBO([0.5], bounds=BOUNDS, lengthscale=0.2, posterior="gpytorch")
    with pytest.raises(ValueError, match="gradient must be one of"):
        EIBO([0.5], bounds=BOUNDS, lengthscale=0.2, gradient="numeric")


def test_the_closed_form_gradient_asks_the_autograd_points_to_rounding() -> None:
    """Both gradients of the same log EI: the first queries agree to L-BFGS-B's tolerance;
    the autograd path is the code before the option (stored studies replay with it)."""
    settings = {"bounds": ([0, 0, 0], [1, 1, 1]), "lengthscale": [0.3, 0.25, 0.4], "seed": 5}
    fast = EIBO([0.3, 0.6, 0.45], **settings)
    slow = EIBO([0.3, 0.6, 0.45], gradient="autograd", **settings)
    called = []
    original = slow._closed_form_log_ei_point

    def spy(*args, **kwargs):
        called.append(kwargs["closed_form_gradient"])
        return original(*args, **kwargs)

    slow._closed_form_log_ei_point = spy
    for _ in range(5):
        a, b = fast.ask(), slow.ask()
        np.testing.assert_allclose(a.theta, b.theta, atol=1e-6, rtol=0)
        value = float(np.sin(4.0 * a.theta[0]) + np.cos(3.0 * a.theta[1]) - a.theta[2] ** 2)
        fast.tell(a, value)
        slow.tell(b, value, theta=a.theta)
    assert called and not any(called)
