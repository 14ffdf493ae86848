"""Closed-form log EI against BoTorch's `LogExpectedImprovement` on the same GP, and its
closed-form gradient against torch autograd and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from botorch.acquisition import LogExpectedImprovement
from botorch.acquisition.analytic import _log_ei_helper

from simtune.acquisition import maximize
from simtune.acquisition.improvement import (
    ClosedFormLogEI,
    _log_h_and_slope,
    log_expected_improvement,
)
from simtune.models.gp import DerivativeGP, MultiSourceDerivativeGP
from simtune.models.kernels import DTYPE, SEKernel


def test_equals_botorch_log_ei_inside_the_box() -> None:
    generator = torch.Generator().manual_seed(0)
    d, n = 6, 30
    x = torch.rand(n, d, dtype=DTYPE, generator=generator)
    y = torch.sin(3.0 * x.sum(-1))
    gp = DerivativeGP(x, y, lengthscale=0.3, outputscale=1.0, noise=0.01, mean=0.1, dim=d)
    best_f = float(y.max())
    candidates = torch.cat([torch.rand(200, d, dtype=DTYPE, generator=generator), x])
    # A float64 y*: BoTorch keeps a Python float `best_f` as a float32 buffer (rounded by
    # ~1e-8 relative), which is not what is compared here.
    reference = LogExpectedImprovement(gp.to_botorch(), best_f=torch.tensor(best_f, dtype=DTYPE))
    with torch.no_grad():
        expected = reference(candidates.unsqueeze(-2))
    actual = log_expected_improvement(gp, candidates, best_f).detach()
    assert float(expected.min()) < -20.0  # far into the underflow region of plain EI
    torch.testing.assert_close(actual, expected, atol=1e-10, rtol=1e-12)
    rounded = LogExpectedImprovement(gp.to_botorch(), best_f=best_f)
    assert rounded.best_f.dtype == torch.float32


def test_gradients_are_finite_where_ei_underflows() -> None:
    x = torch.tensor([[0.5, 0.5]], dtype=DTYPE)
    gp = DerivativeGP(x, [1.0], lengthscale=0.05, outputscale=1.0, noise=1e-4)
    far = torch.tensor([[0.0, 1.0], [1.0, 0.0]], dtype=DTYPE, requires_grad=True)
    values = log_expected_improvement(gp, far, best_f=5.0)
    values.sum().backward()
    assert bool(torch.all(torch.isfinite(values)))
    assert bool(torch.all(torch.isfinite(far.grad)))


def _ard_gp(n: int = 30, d: int = 6, seed: int = 0) -> DerivativeGP:
    generator = torch.Generator().manual_seed(seed)
    x = torch.rand(n, d, dtype=DTYPE, generator=generator)
    y = torch.sin(3.0 * x.sum(-1))
    lengthscale = torch.linspace(0.2, 0.5, d, dtype=DTYPE)
    return DerivativeGP(x, y, lengthscale=lengthscale, outputscale=1.3, noise=0.01, mean=0.1, dim=d)


def _gap_gp() -> MultiSourceDerivativeGP:
    """Two sources, a gap kernel on the target (source 1) and none on source 0."""
    generator = torch.Generator().manual_seed(1)
    d = 4
    x = torch.rand(24, d, dtype=DTYPE, generator=generator)
    s = torch.tensor([0, 1] * 12)
    y = torch.cos(2.0 * x.sum(-1)) + 0.3 * s
    return MultiSourceDerivativeGP(
        x,
        y,
        s,
        kernel=SEKernel(torch.tensor([0.3, 0.4, 0.5, 0.35], dtype=DTYPE), 1.1),
        noise=[0.01, 0.02],
        gaps={1: SEKernel(torch.tensor([0.6, 0.5, 0.4, 0.7], dtype=DTYPE), 0.2)},
        mean=0.2,
        target=1,
    )


def _candidates(model: MultiSourceDerivativeGP, seed: int = 2) -> torch.Tensor:
    """Random points, points next to the data (small σ) and points far outside (u ≪ 0)."""
    generator = torch.Generator().manual_seed(seed)
    d = model.dim
    inside = torch.rand(200, d, dtype=DTYPE, generator=generator)
    near = model.train_X[:5] + 1e-3 * torch.rand(5, d, dtype=DTYPE, generator=generator)
    far = 2.0 + torch.rand(5, d, dtype=DTYPE, generator=generator)
    return torch.cat([inside, near, far])


def _autograd(model: MultiSourceDerivativeGP, x: torch.Tensor, best_f: float):
    x = x.clone().requires_grad_(True)
    values = log_expected_improvement(model, x, best_f)
    (grad,) = torch.autograd.grad(values.sum(), x)
    return values.detach().numpy(), grad.numpy()


@pytest.mark.parametrize(
    ("model", "shift"),
    [(_ard_gp(), 0.0), (_ard_gp(), 0.8), (_gap_gp(), 0.0)],
    ids=["ard", "ard-high-incumbent", "target-gap"],
)
def test_closed_form_gradient_equals_autograd(model: MultiSourceDerivativeGP, shift: float) -> None:
    best_f = float(model.train_Y.max()) + shift
    candidates = _candidates(model)
    expected_values, expected_grad = _autograd(model, candidates, best_f)
    values, grad = ClosedFormLogEI(model, best_f).value_and_grad(candidates.numpy())
    assert expected_values.min() < -20.0  # the lower branches of log h are exercised
    np.testing.assert_allclose(values, expected_values, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(grad, expected_grad, rtol=1e-9, atol=1e-12 * np.abs(grad).max())


def test_closed_form_gradient_equals_finite_differences() -> None:
    model = _ard_gp(n=12, d=3, seed=3)
    acquisition = ClosedFormLogEI(model, float(model.train_Y.max()))
    x = _candidates(model, seed=4).numpy()[::7]
    _, grad = acquisition.value_and_grad(x)
    step = 1e-6
    for j in range(x.shape[1]):
        up, down = x.copy(), x.copy()
        up[:, j] += step
        down[:, j] -= step
        central = (acquisition.value_and_grad(up)[0] - acquisition.value_and_grad(down)[0]) / (
            2 * step
        )
        np.testing.assert_allclose(grad[:, j], central, rtol=1e-5, atol=1e-7)


def test_closed_form_log_ei_without_data_is_the_prior_constant() -> None:
    model = DerivativeGP(
        torch.zeros(0, 2, dtype=DTYPE), [], lengthscale=0.3, outputscale=2.0, noise=0.01, dim=2
    )
    x = np.array([[0.1, 0.2], [0.7, 0.4]])
    values, grad = ClosedFormLogEI(model, 0.5).value_and_grad(x)
    expected = log_expected_improvement(model, torch.from_numpy(x), 0.5).numpy()
    np.testing.assert_allclose(values, expected, rtol=1e-14)
    assert np.array_equal(grad, np.zeros_like(x))


def test_log_h_and_its_slope_on_every_branch() -> None:
    """BoTorch's log h and its autograd slope, on u > −1, −10⁶ < u ≤ −1 and u ≤ −10⁶."""
    u = np.concatenate([np.linspace(-100.0, 10.0, 1101), [-1.0, -3e6, -1e9]])
    tensor = torch.from_numpy(u).requires_grad_(True)
    expected = _log_ei_helper(tensor)
    (slope_expected,) = torch.autograd.grad(expected.sum(), tensor)
    log_h, slope = _log_h_and_slope(u)
    np.testing.assert_allclose(log_h, expected.detach().numpy(), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(slope, slope_expected.numpy(), rtol=1e-9)


def test_maximize_uses_the_closed_form_gradient_and_finds_the_autograd_maximum() -> None:
    model = _ard_gp(n=20, d=4, seed=5)
    best_f = float(model.train_Y.max())
    lower, upper = torch.zeros(4, dtype=DTYPE), torch.ones(4, dtype=DTYPE)

    class Counting(ClosedFormLogEI):
        calls = 0

        def value_and_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            Counting.calls += 1
            return super().value_and_grad(x)

    fast = maximize(Counting(model, best_f), lower, upper, rng=np.random.default_rng(7))
    slow = maximize(
        lambda x: log_expected_improvement(model, x, best_f),
        lower,
        upper,
        rng=np.random.default_rng(7),
    )
    assert Counting.calls > 1
    torch.testing.assert_close(fast.x, slow.x, atol=1e-7, rtol=0)
    assert fast.value == pytest.approx(slow.value, abs=1e-10)
