"""The target source's cross-covariances with a GP's data, in numpy, for closed-form gradients.

With κ(p) = k(X, (p, target)) (`n`, K_f plus the target's gap kernel on its own points) and
A = K + noise the model's data covariance (Cholesky factor L):

    μ(p) = m + κ(p)ᵀ α,   σ²(p) = k(p, p) − ‖L⁻¹ κ(p)‖²
    ∂κ_i(p)/∂p = k(X_i, p) Λ⁻¹ (X_i − p)      (per kernel term)

so any acquisition built from μ, σ² and κ gets its gradient as Σ_i c_i ∂κ_i/∂p for coefficients
c it derives (:meth:`TargetCross.gradient`). The squared distance is clamped at 0 as in
:class:`~simtune.models.kernels.SEKernel`, with no gradient where the clamp is active (autograd's
convention). Used by the confidence bounds (:mod:`simtune.acquisition.confidence`) and log EI
(:mod:`simtune.acquisition.improvement`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg.lapack import dtrtrs

from simtune.models.gp import MultiSourceDerivativeGP


class TargetCross:
    """The model's data-only quantities in numpy, for the closed-form gradients: its
    cross-covariances κ(p) = k(X, (p, target)) with their gradients, and solves with L."""

    def __init__(self, model: MultiSourceDerivativeGP) -> None:
        target = model.target
        self.dim = model.dim
        self.n = model.n
        self.mean = float(model.mean)
        self.prior = float(model.prior_variance(target))
        self.noise = float(model.noise[target])
        train_x = model.train_X.numpy()
        self.train_x = train_x
        self.factor = np.asfortranarray(model.cholesky_factor.numpy())
        self.alpha = model._alpha.numpy().copy()
        # Per kernel term: σ², l, X/l, ‖X/l‖² and the rows it covers (None: all rows).
        kernels: list[tuple[Any, np.ndarray | None]] = [(model.kernel, None)]
        gap = model.gaps.get(target)
        if gap is not None:
            kernels.append((gap, (model.train_source == target).numpy().astype(np.float64)))
        self.terms = []
        for kernel, rows in kernels:
            lengthscale = kernel.lengthscale.numpy().copy()
            scaled = train_x / lengthscale
            self.terms.append(
                (kernel.outputscale, lengthscale, scaled, np.square(scaled).sum(-1), rows)
            )

    def covariance(self, points: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """κ at the rows of `points` (`n x p`), and each term's share of it (where its
        gradient is not cut by the clamp of the squared distance)."""
        shares = []
        total = np.zeros((self.n, points.shape[0]))
        for outputscale, lengthscale, scaled, norms, rows in self.terms:
            b = points / lengthscale
            # As SEKernel: ‖a−b‖² = ‖a‖² + ‖b‖² − 2a·b, clamped at 0 (zero gradient below).
            sq = norms[:, None] + np.square(b).sum(-1)[None, :] - 2.0 * (scaled @ b.T)
            value = outputscale * np.exp(-0.5 * np.maximum(sq, 0.0))
            if rows is not None:
                value = rows[:, None] * value
            total += value
            shares.append(np.where(sq >= 0.0, value, 0.0))
        return total, shares

    def solve(self, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """w = L⁻¹ κ and u = L⁻ᵀ w = A⁻¹ κ."""
        w, info = dtrtrs(self.factor, kappa, lower=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"triangular solve failed (LAPACK info {info})")
        u, info = dtrtrs(self.factor, w, lower=1, trans=1)
        if info != 0:
            raise np.linalg.LinAlgError(f"triangular solve failed (LAPACK info {info})")
        return w, u

    def gradient(
        self, coefficient: np.ndarray, points: np.ndarray, shares: list[np.ndarray]
    ) -> np.ndarray:
        """Σ_i coefficient_ip ∂κ_i(p)/∂p for each row p of `points` (`p x d`)."""
        gradient = np.zeros_like(points)
        for (_, lengthscale, _, _, _), share in zip(self.terms, shares, strict=True):
            weights = coefficient * share
            gradient += (weights.T @ self.train_x - weights.sum(0)[:, None] * points) / np.square(
                lengthscale
            )
        return gradient
