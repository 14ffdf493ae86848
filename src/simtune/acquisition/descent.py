"""Probability of descent (MPD; Nguyen, Wu, Gardner and Garnett, NeurIPS 2022), closed form.

Routines maximize, so "descent" of the paper's minimization is *ascent* here. With the gradient
posterior ∇f(θ) ~ N(μ, Σ) at θ (:meth:`MultiSourceDerivativeGP.gradient_posterior`):

    P(vᵀ∇f(θ) > 0) = Φ(vᵀμ / √(vᵀΣv))                  probability that v ascends
    v* = Σ⁻¹μ / ‖Σ⁻¹μ‖,   p* = Φ(√(μᵀΣ⁻¹μ))            the most probable ascent direction

(Cauchy–Schwarz in the Σ inner product: vᵀμ / √(vᵀΣv) ≤ √(μᵀΣ⁻¹μ), with equality at v ∝ Σ⁻¹μ.)

MPD's acquisition is the expected value, over the unseen observation y at x, of the quantity
under p* after y is added. One observation lowers Σ by the rank-one term a aᵀ with
a = v(x)/√(σ²(x) + σ_n²) (see :meth:`GradientInformation.cross_covariance`), so Σ_x = Σ − a aᵀ
is known before y, while the new mean μ_x = μ + a z with z ~ N(0, 1). Hence

    E_y[μ_xᵀ Σ_x⁻¹ μ_x] = μᵀ Σ_x⁻¹ μ + aᵀ Σ_x⁻¹ a
                        = q + (c² + r) / (1 − r)      (Sherman–Morrison)

with q = μᵀΣ⁻¹μ, r = aᵀΣ⁻¹a < 1 and c = μᵀΣ⁻¹a, all from one Cholesky factor of Σ.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import torch
from torch import Tensor

from simtune.acquisition.gradient_information import GradientInformation, _as_candidates
from simtune.models.gp import MultiSourceDerivativeGP
from simtune.models.kernels import DTYPE, as_float64
from simtune.models.linalg import robust_cholesky

# 1 − r is floored here: r → 1 only when one observation would pin ∇f along a down to zero
# variance (noise-free data), where the expectation is unbounded.
_MIN_RESIDUAL = 1e-12


class Ascent(NamedTuple):
    """Most probable ascent direction v* (`d`, unit length; zeros if μ = 0) and p*."""

    direction: Tensor
    probability: float


def ascent_probability(mean: Any, covariance: Any, directions: Any) -> Tensor:
    """P(vᵀ∇f > 0) = Φ(vᵀμ/√(vᵀΣv)) for each row v of `directions` (`m`)."""
    mean = as_float64(mean).reshape(-1)
    covariance = as_float64(covariance)
    v = _as_candidates(directions, mean.numel())
    spread = ((v @ covariance) * v).sum(-1).clamp_min(1e-300).sqrt()
    return torch.special.ndtr((v @ mean) / spread)


def most_probable_ascent(mean: Any, covariance: Any) -> Ascent:
    """v* = Σ⁻¹μ/‖Σ⁻¹μ‖ and p* = Φ(√(μᵀΣ⁻¹μ)) of the Gaussian N(μ, Σ) over ∇f."""
    mean = as_float64(mean).reshape(-1)
    factor = robust_cholesky(as_float64(covariance))
    whitened = torch.linalg.solve_triangular(factor, mean.reshape(-1, 1), upper=False)
    direction = torch.cholesky_solve(mean.reshape(-1, 1), factor).reshape(-1)
    norm = torch.linalg.vector_norm(direction)
    unit = direction / norm if float(norm) > 0 else torch.zeros_like(direction)
    return Ascent(unit, float(torch.special.ndtr(whitened.square().sum().sqrt())))


class ExpectedAscent:
    """MPD's acquisition at θ: E_y[μ_xᵀ Σ_x⁻¹ μ_x] for a batch of candidates x.

    Args:
        model: derivative GP.
        theta: `d` point whose gradient is inferred.

    Maximizing it maximizes the expected squared argument of p* = Φ(√(μᵀΣ⁻¹μ)) after the
    query. The data-dependent parts are computed once per θ.
    """

    def __init__(self, model: MultiSourceDerivativeGP, theta: Any) -> None:
        self.information = GradientInformation(model, theta)
        posterior = model.gradient_posterior(theta)
        self._factor = robust_cholesky(posterior.covariance)
        self._mean = torch.linalg.solve_triangular(
            self._factor, posterior.mean.reshape(-1, 1), upper=False
        ).reshape(-1)
        #: μᵀΣ⁻¹μ with the current data (the acquisition of a useless query).
        self.current = float(self._mean.square().sum())

    def __call__(self, candidates: Tensor, source: int | None = None) -> Tensor:
        """The acquisition of each candidate on `source` (`n x d` -> `n`)."""
        cross, denominator = self.information.cross_covariance(candidates, source)
        a = cross / denominator.sqrt()[:, None]  # m x d
        b = torch.linalg.solve_triangular(self._factor, a.T, upper=False).T
        r = b.square().sum(-1)
        c = b @ self._mean
        return self.current + (c.square() + r) / (1.0 - r).clamp_min(_MIN_RESIDUAL)


def expected_ascent(
    model: MultiSourceDerivativeGP, theta: Any, candidates: Any, source: int | None = None
) -> Tensor:
    """MPD acquisition of each candidate (`m`); see :class:`ExpectedAscent`."""
    x = _as_candidates(candidates, model.dim).to(DTYPE)
    return ExpectedAscent(model, theta)(x, source)
