"""MinUCB's bounds against independent oracles.

The look-ahead variance is checked against explicit conditioning on the query (its value does
not matter for the variance), computed with numpy from the kernel's definition. The closed-form
values and gradients (`value_and_grad`) are checked against the torch forward and autograd, and
against central finite differences.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from simtune.acquisition import maximize
from simtune.acquisition.confidence import LookAheadBound, LowerBound, lower_bound
from simtune.errors import ShapeError
from simtune.models import DerivativeGP
from simtune.models.gp import MultiSourceDerivativeGP
from simtune.models.kernels import SEKernel

LENGTHSCALE = np.array([0.3, 0.5])
OUTPUTSCALE, NOISE, MEAN = 1.7, 0.03, -0.4


def _se(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    diff = (a[:, None, :] - b[None, :, :]) / LENGTHSCALE
    return OUTPUTSCALE * np.exp(-0.5 * np.sum(diff**2, -1))


def _posterior(x_data: np.ndarray, y: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of f at the rows of x by numpy.linalg.solve (numpy oracle)."""
    if len(x_data) == 0:
        return np.full(len(x), MEAN), np.full(len(x), OUTPUTSCALE)
    gram = _se(x_data, x_data) + NOISE * np.eye(len(x_data))
    cross = _se(x_data, x)
    mean = MEAN + cross.T @ np.linalg.solve(gram, y - MEAN)
    variance = OUTPUTSCALE - np.sum(cross * np.linalg.solve(gram, cross), 0)
    return mean, variance


@pytest.mark.parametrize("n", [0, 1, 6])
def test_lower_bound_and_look_ahead_match_explicit_conditioning(n: int) -> None:
    rng = np.random.default_rng(n)
    x_data = rng.random((n, 2))
    y = np.cos(4 * x_data).sum(1) if n else np.zeros(0)
    model = DerivativeGP(
        x_data, y, lengthscale=LENGTHSCALE, outputscale=OUTPUTSCALE, noise=NOISE, mean=MEAN
    )
    beta = 1.5
    z = rng.random((5, 2))
    x = rng.random((5, 2))
    mean, variance = _posterior(x_data, y, x)
    np.testing.assert_allclose(
        lower_bound(model, torch.as_tensor(x), beta).numpy(),
        mean - beta * np.sqrt(variance),
        rtol=1e-9,
        atol=1e-9,
    )
    look = LookAheadBound(model, beta)(torch.as_tensor(np.concatenate([z, x], 1))).numpy()
    for i in range(5):
        # Any value works at z: the variance does not depend on it; the mean is today's.
        augmented = np.concatenate([x_data, z[i : i + 1]])
        _, after = _posterior(augmented, np.append(y, 123.0), x[i : i + 1])
        assert look[i] == pytest.approx(mean[i] - beta * np.sqrt(after[0]), rel=1e-8, abs=1e-9)


def test_look_ahead_never_lowers_the_bound_and_checks_shapes() -> None:
    model = DerivativeGP(
        np.array([[0.2, 0.2]]), [0.5], lengthscale=LENGTHSCALE, outputscale=OUTPUTSCALE, noise=NOISE
    )
    x = torch.rand(40, 2, dtype=torch.float64)
    z = torch.rand(40, 2, dtype=torch.float64)
    look = LookAheadBound(model, 2.0)(torch.cat([z, x], 1))
    assert bool(torch.all(look >= lower_bound(model, x, 2.0) - 1e-12))
    with pytest.raises(ShapeError):
        LookAheadBound(model, 2.0)(x)


# ---------------------------------------------------------------- closed-form value and gradient
def _model(case: str) -> MultiSourceDerivativeGP:
    """Models covering the paths of `value_and_grad`: no data (with a noise so small that the
    look-ahead variance at z = x falls below its floor), one source, a small noise, and a gap
    on the target (and on another source) with data from both."""
    rng = np.random.default_rng(sum(map(ord, case)))
    d = 3
    kernel = SEKernel(torch.tensor([0.3, 0.5, 0.4]), 1.7)
    if case == "prior":
        return MultiSourceDerivativeGP(np.zeros((0, d)), [], kernel=kernel, noise=0.03, mean=0.2)
    if case == "prior-tiny-noise":
        return MultiSourceDerivativeGP(np.zeros((0, d)), [], kernel=kernel, noise=1e-13)
    x = rng.random((9, d))
    y = np.cos(3 * x).sum(1)
    if case == "one-source":
        return MultiSourceDerivativeGP(x, y, kernel=kernel, noise=0.03, mean=-0.4)
    if case == "small-noise":  # variances near 0 at the data (the condition limits the noise)
        return MultiSourceDerivativeGP(x[:3], y[:3], kernel=kernel, noise=1e-6)
    gaps = {
        0: SEKernel(torch.tensor([0.6, 0.2, 0.8]), 0.3),
        1: SEKernel(torch.tensor([0.4] * 3), 0.5),
    }
    sources = np.array([0, 1, 0, 1, 1, 0, 0, 1, 0])
    return MultiSourceDerivativeGP(x, y, sources, kernel=kernel, noise=[0.02, 0.05], gaps=gaps)


CASES = ["prior", "prior-tiny-noise", "one-source", "small-noise", "gaps"]


def _points(model: MultiSourceDerivativeGP, width: int, rng: np.random.Generator) -> np.ndarray:
    """Random rows, plus rows on the data and with z = x (where the clamps may act)."""
    d = model.dim
    points = rng.random((8, width))
    if model.n:
        points[0, -d:] = model.train_X[0].numpy()
        points[1, :d] = model.train_X[1].numpy()
    if width == 2 * d:
        points[2, :d] = points[2, d:]
        points[3, :d] = points[3, d:] = model.train_X[0].numpy() if model.n else 0.5
    return points


def _torch_value_and_grad(acquisition, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = torch.as_tensor(points).clone().requires_grad_(True)
    values = acquisition(x)
    if not values.requires_grad:  # the prior's lower bound is constant
        return values.detach().numpy(), np.zeros_like(points)
    (grad,) = torch.autograd.grad(values.sum(), x)
    return values.detach().numpy(), grad.numpy()


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("kind", ["lower", "look-ahead"])
def test_closed_form_value_and_gradient_equal_torch_and_autograd(case: str, kind: str) -> None:
    model = _model(case)
    bound = LowerBound(model, 1.3) if kind == "lower" else LookAheadBound(model, 1.3)
    width = model.dim if kind == "lower" else 2 * model.dim
    points = _points(model, width, np.random.default_rng(7))
    expected_values, expected_grads = _torch_value_and_grad(bound, points)
    values, grads = bound.value_and_grad(points)
    assert values.shape == (8,) and grads.shape == (8, width)
    np.testing.assert_allclose(values, expected_values, rtol=0, atol=1e-12)
    np.testing.assert_allclose(grads, expected_grads, rtol=0, atol=1e-9)


@pytest.mark.parametrize("case", ["one-source", "gaps"])
@pytest.mark.parametrize("kind", ["lower", "look-ahead"])
def test_closed_form_gradient_matches_finite_differences(case: str, kind: str) -> None:
    model = _model(case)
    bound = LowerBound(model, 0.8) if kind == "lower" else LookAheadBound(model, 0.8)
    width = model.dim if kind == "lower" else 2 * model.dim
    points = np.random.default_rng(3).random((6, width))  # away from the data and the clamps
    _, grads = bound.value_and_grad(points)
    step = 1e-6
    for j in range(width):
        shift = np.zeros(width)
        shift[j] = step
        central = (
            bound.value_and_grad(points + shift)[0] - bound.value_and_grad(points - shift)[0]
        ) / (2 * step)
        np.testing.assert_allclose(grads[:, j], central, rtol=1e-6, atol=1e-7)


def test_the_floor_of_the_look_ahead_variance_passes_no_gradient() -> None:
    """z = x with a tiny noise: the look-ahead variance falls below the floor, so only the
    mean moves the bound (and the prior mean is constant)."""
    bound = LookAheadBound(_model("prior-tiny-noise"), 1.0)
    points = np.array([[0.2, 0.4, 0.6, 0.2, 0.4, 0.6]])
    values, grads = bound.value_and_grad(points)
    assert values[0] == pytest.approx(-1e-6, abs=1e-15)  # 0 − β √1e-12
    np.testing.assert_array_equal(grads, np.zeros_like(points))


def test_value_and_grad_checks_shapes() -> None:
    bound = LookAheadBound(_model("one-source"), 1.0)
    with pytest.raises(ShapeError, match="m x 6"):
        bound.value_and_grad(np.zeros((2, 3)))


@pytest.mark.parametrize("kind", ["lower", "look-ahead"])
def test_maximize_finds_the_same_maximum_through_either_gradient(kind: str) -> None:
    model = _model("one-source")
    bound = LowerBound(model, 1.0) if kind == "lower" else LookAheadBound(model, 1.0)
    width = model.dim if kind == "lower" else 2 * model.dim
    lower = torch.full((width,), 0.1, dtype=torch.float64)
    upper = torch.full((width,), 0.6, dtype=torch.float64)
    calls = {"closed-form": 0, "torch": 0}

    class Counted:
        def __call__(self, x: torch.Tensor) -> torch.Tensor:
            calls["torch"] += 1
            return bound(x)

        def value_and_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            calls["closed-form"] += 1
            return bound.value_and_grad(x)

    fast = maximize(Counted(), lower, upper, rng=np.random.default_rng(4))
    # The raw samples and the final candidates are scored by the torch call, L-BFGS-B uses
    # the closed form only.
    assert calls["torch"] == 2 and calls["closed-form"] > 2
    slow = maximize(bound.__call__, lower, upper, rng=np.random.default_rng(4))
    assert fast.value == pytest.approx(slow.value, abs=1e-10)
    torch.testing.assert_close(fast.x, slow.x, atol=1e-6, rtol=0)
