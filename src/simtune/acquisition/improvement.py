"""Closed-form log expected improvement on a simtune GP (BoTorch's `LogExpectedImprovement`).

    EI(x) = E[max(f(x) − y*, 0) | D] = σ(x) h(u),   u = (μ(x) − y*) / σ(x),   h(u) = φ(u) + u Φ(u)

evaluated as log h(u) + log σ with BoTorch's numerically stable log h (usable gradients where EI
underflows far from the data), σ = √max(σ²(x), 10⁻¹²) as BoTorch clamps it. Evaluated on the
closed-form posterior of a :class:`~simtune.models.gp.MultiSourceDerivativeGP` (its incremental
Cholesky factor), so a decision builds no GPyTorch model and each evaluation costs two small
matrix products and a triangular solve.

:class:`ClosedFormLogEI` is the same acquisition with its gradient in closed form (numpy, no
autograd) for the L-BFGS-B iterations of :func:`~simtune.acquisition.optimize.maximize`:

    ∇ log EI = (d log h/du) (∇μ − u ∇σ) / σ + ∇σ / σ,   d log h/du = Φ(u) / h(u)
    ∇μ = Σ_i α_i ∇k(x, x_i),   ∇σ² = −2 Σ_i v_i ∇k(x, x_i),   v = L⁻ᵀ L⁻¹ k(X, x)

with ∇k(x, x_i) = −Λ⁻¹ (x − x_i) k(x, x_i) and Φ/h evaluated without cancellation
(:func:`_log_h_and_slope`).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.special import erfc, erfcx
from torch import Tensor

from simtune.acquisition.cross import TargetCross
from simtune.models.gp import MultiSourceDerivativeGP

# BoTorch's constants and branch points of log h (`botorch.acquisition.analytic._log_ei_helper`).
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_LOG_SQRT_2PI = math.log(2.0 * math.pi) / 2.0
_NEG_INV_SQRT_2 = -(2.0**-0.5)
_LOG_SQRT_PI_DIV_2 = math.log(math.pi / 2.0) / 2.0
_UPPER_BRANCH = -1.0
_NEG_INV_SQRT_EPS = -1e6
# BoTorch's floor of the posterior variance.
_MIN_VARIANCE = 1e-12


def log_expected_improvement(model: MultiSourceDerivativeGP, x: Tensor, best_f: float) -> Tensor:
    """log EI(x; y* = `best_f`) at the rows of `x` (`m x d` → `m`), differentiable in `x`."""
    from botorch.acquisition.analytic import _log_ei_helper

    # `model.posterior(x)` written out (the same operations, so the same numbers) without its
    # argument checks: this runs a few hundred times per decision inside L-BFGS-B.
    if model.n == 0:
        mean = torch.full((x.shape[0],), model.mean, dtype=x.dtype)
        variance = torch.full_like(mean, model.prior_variance(model.target))
    else:
        target = torch.full((x.shape[0],), model.target, dtype=torch.long)
        cross = model.covariance(model.train_X, model.train_source, x, target)
        whitened = torch.linalg.solve_triangular(model.cholesky_factor, cross, upper=False)
        mean = model.mean + cross.T @ model._alpha
        prior = torch.full((x.shape[0],), model.prior_variance(model.target), dtype=x.dtype)
        variance = (prior - whitened.square().sum(0)).clamp_min(0.0)
    sigma = variance.clamp_min(1e-12).sqrt()
    return _log_ei_helper((mean - best_f) / sigma) + sigma.log()


class ClosedFormLogEI:
    """log EI(x; y* = `best_f`) on `model` (a frozen view of its posterior), batched.

    Calling it on a torch `m x d` batch is :func:`log_expected_improvement`;
    :meth:`value_and_grad` gives the same values (to rounding) and their gradients in closed
    form, which is what :func:`~simtune.acquisition.optimize.maximize` uses in L-BFGS-B.
    """

    def __init__(self, model: MultiSourceDerivativeGP, best_f: float) -> None:
        self.model = model
        self.best_f = float(best_f)
        self._cross = TargetCross(model)

    def __call__(self, x: Tensor) -> Tensor:
        """log EI at each candidate (`n x d` -> `n`)."""
        return log_expected_improvement(self.model, x, self.best_f)

    def value_and_grad(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """log EI at the rows of `x` (`m x d`) and its gradient in each row (`m x d`)."""
        cross = self._cross
        x = np.asarray(x, dtype=np.float64)
        m = x.shape[0]
        if cross.n == 0:
            mean = np.full(m, cross.mean)
            variance = np.full(m, cross.prior)
            grad_mean = grad_variance = np.zeros_like(x)
        else:
            kappa, shares = cross.covariance(x)
            whitened, back = cross.solve(kappa)
            mean = cross.mean + kappa.T @ cross.alpha
            variance = cross.prior - np.square(whitened).sum(0)
            grad_mean = cross.gradient(cross.alpha[:, None], x, shares)
            grad_variance = cross.gradient(-2.0 * back, x, shares)
        # σ = √max(σ², 10⁻¹²) (σ² floored at 0 first): no gradient where a floor is active.
        passes = variance >= _MIN_VARIANCE
        sigma = np.sqrt(np.maximum(np.maximum(variance, 0.0), _MIN_VARIANCE))
        u = (mean - self.best_f) / sigma
        log_h, slope = _log_h_and_slope(u)
        grad_sigma = np.where(passes[:, None], grad_variance / (2.0 * sigma[:, None]), 0.0)
        grad = (slope[:, None] * (grad_mean - u[:, None] * grad_sigma) + grad_sigma) / sigma[
            :, None
        ]
        return log_h + np.log(sigma), grad


def _log_h_and_slope(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log h(u) by BoTorch's branches (`_log_ei_helper`) and d log h/du = Φ(u)/h(u).

    u > −1: h = φ + uΦ directly. −10⁶ < u ≤ −1: log h = log φ + log(1 − e^w) with
    w = log(|u| Φ/φ) from erfcx, and Φ/h = e^w / (|u| (1 − e^w)) (no cancellation). u ≤ −10⁶:
    BoTorch's leading order log φ − 2 log|u|, whose slope is −u − 2/u.
    """
    log_h = np.empty_like(u)
    slope = np.empty_like(u)
    upper = u > _UPPER_BRANCH
    if upper.any():
        v = u[upper]
        cdf = 0.5 * erfc(_NEG_INV_SQRT_2 * v)
        h = _INV_SQRT_2PI * np.exp(-0.5 * np.square(v)) + v * cdf
        log_h[upper] = np.log(h)
        slope[upper] = cdf / h
    middle = ~upper & (u > _NEG_INV_SQRT_EPS)
    if middle.any():
        v = u[middle]
        w = np.log(erfcx(_NEG_INV_SQRT_2 * v) * np.abs(v)) + _LOG_SQRT_PI_DIV_2
        one_minus = -np.expm1(w)
        log1mexp = np.where(-math.log(2.0) < w, np.log(one_minus), np.log1p(-np.exp(w)))
        log_h[middle] = -0.5 * np.square(v) - _LOG_SQRT_2PI + log1mexp
        slope[middle] = np.exp(w) / (np.abs(v) * one_minus)
    lower = ~upper & ~middle
    if lower.any():
        v = u[lower]
        log_h[lower] = -0.5 * np.square(v) - _LOG_SQRT_2PI - 2.0 * np.log(np.abs(v))
        slope[lower] = -v - 2.0 / v
    return log_h, slope
