"""Confidence bounds for MinUCB and LA-MinUCB (Fan, Wang, Ng and Hu, NeurIPS 2024).

The paper minimizes UCB(x) = μ(x) + βσ(x); routines maximize, so the same step here maximizes the
lower bound LCB(x) = μ(x) − βσ(x) of f (the two are the same rule on −f).

LA-MinUCB's look-ahead: a query at z, before its value is seen, leaves the posterior mean's
expectation unchanged and lowers the variance at x deterministically,

    σ²_z(x) = σ²(x) − k_t(x, z)² / (σ²(z) + σ_n²),   k_t(x, z) = k(x, z) − c(x)ᵀ c(z)

with c = L⁻¹ k(X, ·). The look-ahead bound of a pair (z, x) is μ(x) − β σ_z(x), and the query is
the z whose best x is highest: max_z max_x [μ(x) − β σ_z(x)], a single maximization over the
concatenated pair (z, x) (`2d` inputs).

Both bounds also have a closed-form value and gradient in numpy (`value_and_grad`, which
:func:`simtune.acquisition.optimize.maximize` uses inside L-BFGS-B instead of autograd). With
κ(p) = k(X, (p, target)) (the cross-covariances with the data, `n`) and u(p) = A⁻¹ κ(p):

    ∂μ(x)/∂κ(x) = α,   ∂σ²(p)/∂κ(p) = −2 u(p),   ∂k_t(x, z)/∂κ(z) = −u(x)  (and z ↔ x)
    ∂κ_i(p)/∂p = k(X_i, p) Λ⁻¹ (X_i − p)       (per kernel term: K_f, and the target's gap)

and the clamps pass no gradient where they are active (as autograd's `clamp_min` below its
bound), so both paths are the same function and the same gradient up to rounding.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import Tensor

from simtune.acquisition.cross import TargetCross
from simtune.acquisition.gradient_information import _as_candidates
from simtune.errors import ShapeError
from simtune.models.gp import MultiSourceDerivativeGP

# Standard deviations are floored (√ has an infinite slope at 0).
_MIN_VARIANCE = 1e-12


def lower_bound(model: MultiSourceDerivativeGP, candidates: Tensor, beta: float) -> Tensor:
    """μ(x) − βσ(x) for each row of `candidates` (`m`)."""
    posterior = model.posterior(candidates)
    return posterior.mean - beta * posterior.variance.clamp_min(_MIN_VARIANCE).sqrt()


class LowerBound:
    """μ(x) − βσ(x) of the target source as an acquisition (:func:`lower_bound`), with its
    closed-form gradient (`value_and_grad`)."""

    def __init__(self, model: MultiSourceDerivativeGP, beta: float) -> None:
        self.model = model
        self.beta = float(beta)
        self._cross = TargetCross(model)

    def __call__(self, candidates: Tensor) -> Tensor:
        """The acquisition at each candidate (`n x d` -> `n`)."""
        return lower_bound(self.model, candidates, self.beta)

    def value_and_grad(self, candidates: Any) -> tuple[np.ndarray, np.ndarray]:
        """Values (`m`) and their gradients (`m x d`) at the rows of `candidates` (numpy)."""
        cross = self._cross
        x = _as_array(candidates, cross.dim)
        prior = cross.prior
        if cross.n == 0:
            values = np.full(
                x.shape[0], cross.mean - self.beta * np.sqrt(max(prior, _MIN_VARIANCE))
            )
            return values, np.zeros_like(x)
        kappa, terms = cross.covariance(x)
        w, u = cross.solve(kappa)
        mean = cross.mean + kappa.T @ cross.alpha
        var = prior - np.square(w).sum(0)
        var_pos = np.maximum(var, 0.0)
        floored = np.maximum(var_pos, _MIN_VARIANCE)
        std = np.sqrt(floored)
        # d value / d var (zero where either clamp is active), then through var = prior − κᵀu.
        slope = -0.5 * self.beta * ((var >= 0.0) & (var_pos >= _MIN_VARIANCE)) / std
        coefficient = cross.alpha[:, None] - 2.0 * slope * u
        return mean - self.beta * std, cross.gradient(coefficient, x, terms)


class LookAheadBound:
    """μ(x) − β σ_z(x) for each row (z, x) of a `m x 2d` batch (see the module docstring)."""

    def __init__(self, model: MultiSourceDerivativeGP, beta: float) -> None:
        self.model = model
        self.beta = float(beta)
        self._cross = TargetCross(model)

    def __call__(self, pairs: Tensor) -> Tensor:
        """The acquisition at each (query, point) pair (`n x 2d` -> `n`)."""
        model = self.model
        d = model.dim
        pairs = _as_candidates(pairs, 2 * d)
        z, x = pairs[:, :d], pairs[:, d:]
        source = model.target
        sz = _source_column(z, source)
        sx = _source_column(x, source)
        # Row-wise prior covariances k(z_i, x_i) (the diagonal of the batch kernel matrix).
        lengthscale = model.kernel.lengthscale
        k_zx = model.kernel.outputscale * (-0.5 * ((z - x) / lengthscale).square().sum(-1)).exp()
        gap = model.gaps.get(source)
        if gap is not None:
            k_zx = (
                k_zx + gap.outputscale * (-0.5 * ((z - x) / gap.lengthscale).square().sum(-1)).exp()
            )
        prior = model.prior_variance(source)
        var_z = torch.full_like(k_zx, prior)
        var_x = torch.full_like(k_zx, prior)
        mean_x = torch.full_like(k_zx, model.mean)
        if model.n:
            factor = model.cholesky_factor
            c_z = model.covariance(model.train_X, model.train_source, z, sz)
            c_x = model.covariance(model.train_X, model.train_source, x, sx)
            mean_x = model.mean + c_x.T @ model._alpha
            w_z = torch.linalg.solve_triangular(factor, c_z, upper=False)
            w_x = torch.linalg.solve_triangular(factor, c_x, upper=False)
            k_zx = k_zx - (w_z * w_x).sum(0)
            var_z = var_z - w_z.square().sum(0)
            var_x = var_x - w_x.square().sum(0)
        reduced = var_x.clamp_min(0.0) - k_zx.square() / (
            var_z.clamp_min(0.0) + model.noise[source]
        )
        return mean_x - self.beta * reduced.clamp_min(_MIN_VARIANCE).sqrt()

    def value_and_grad(self, pairs: Any) -> tuple[np.ndarray, np.ndarray]:
        """Values (`m`) and their gradients (`m x 2d`) at the rows (z, x) of `pairs` (numpy)."""
        cross = self._cross
        d = cross.dim
        pairs = _as_array(pairs, 2 * d)
        m = pairs.shape[0]
        z, x = pairs[:, :d], pairs[:, d:]
        # Prior k(z, x), one row-wise term per kernel, and its gradient in z (−that in x).
        k_zx = np.zeros(m)
        dk_dz = np.zeros((m, d))
        for outputscale, lengthscale, _, _, _ in cross.terms:
            scaled = (z - x) / lengthscale
            value = outputscale * np.exp(-0.5 * np.square(scaled).sum(-1))
            k_zx = k_zx + value
            dk_dz = dk_dz - (scaled / lengthscale) * value[:, None]
        prior = cross.prior
        if cross.n:
            points = np.concatenate([z, x])
            kappa, terms = cross.covariance(points)
            w, u = cross.solve(kappa)
            w_z, w_x = w[:, :m], w[:, m:]
            u_z, u_x = u[:, :m], u[:, m:]
            mean_x = cross.mean + kappa[:, m:].T @ cross.alpha
            k_zx = k_zx - (w_z * w_x).sum(0)
            var_z = prior - np.square(w_z).sum(0)
            var_x = prior - np.square(w_x).sum(0)
        else:
            var_z = var_x = np.full(m, prior)
            mean_x = np.full(m, cross.mean)
        denominator = np.maximum(var_z, 0.0) + cross.noise
        reduced = np.maximum(var_x, 0.0) - np.square(k_zx) / denominator
        std = np.sqrt(np.maximum(reduced, _MIN_VARIANCE))
        values = mean_x - self.beta * std
        # value = mean_x − β √reduced: d value / d reduced, then reduced's partial derivatives.
        slope = -0.5 * self.beta * (reduced >= _MIN_VARIANCE) / std
        d_k = slope * (-2.0 * k_zx / denominator)
        gradient = np.empty((m, 2 * d))
        gradient[:, :d] = d_k[:, None] * dk_dz
        gradient[:, d:] = -d_k[:, None] * dk_dz
        if cross.n:
            d_var_z = slope * np.square(k_zx / denominator) * (var_z >= 0.0)
            d_var_x = slope * (var_x >= 0.0)
            coefficient = np.empty_like(kappa)
            coefficient[:, :m] = -d_k * u_x - 2.0 * d_var_z * u_z
            coefficient[:, m:] = cross.alpha[:, None] - d_k * u_z - 2.0 * d_var_x * u_x
            through = cross.gradient(coefficient, points, terms)
            gradient[:, :d] += through[:m]
            gradient[:, d:] += through[m:]
        return values, gradient


def _as_array(candidates: Any, dim: int) -> np.ndarray:
    x = np.asarray(candidates, dtype=np.float64)
    if x.ndim == 1 and x.size == dim:
        x = x.reshape(1, dim)
    if x.ndim != 2 or x.shape[1] != dim:
        raise ShapeError(f"candidates must have shape m x {dim}, got {x.shape}")
    return x


def _source_column(x: Tensor, source: int) -> Tensor:
    return torch.full((x.shape[0],), source, dtype=torch.long)
