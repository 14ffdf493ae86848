"""Squared-exponential kernel expansions: the maths behind the synthetic objectives.

Notation:
    N         number of support points (1000 in the benchmark)
    d         dimension
    P         number of query points in one batched call
    X         support points, `N x d`, rows ``x_i``
    l         ARD lengthscales, `d`; ``Λ = diag(l²)``
    σ²        outputscale (a variance)
    k(a, b)   ``σ²·exp(−½·(a − b)ᵀΛ⁻¹(a − b))`` (gpytorch's ``ScaleKernel(RBFKernel)``)
    K         ``k(X, X)``, `N x N`
    s²        smoothing noise of the posterior mean (a variance)
    y         prior sample at ``X``, `N`
    α         weights ``(K + s²I)⁻¹ y``, `N`
    g(θ)      expansion ``Σ_i α_i·k(θ, x_i)`` (the GP posterior mean of ``y``)
    ∇g(θ)     ``Σ_i α_i·k(θ, x_i)·Λ⁻¹(x_i − θ)``
"""

from __future__ import annotations

import numpy as np

from simtune.tasks.protocol import Array

__all__ = ["KernelExpansion", "prior_cholesky", "unit_kernel_matrix"]


_CHUNK_ROWS = 2048
"""Query rows per kernel block: bounds the `P x N` temporary at 16 MiB for ``N = 1000``."""

_MAX_JITTER_INCREASES = 4


def _squared_distances(a: Array, b: Array, b_sqnorm: Array) -> Array:
    """Squared distances between the rows of two (already lengthscale-scaled) point sets.

    ``‖a_p − b_i‖² = ‖a_p‖² + ‖b_i‖² − 2·a_pᵀb_i``

    Args:
        a: Points, `P x d`.
        b: Points, `N x d`.
        b_sqnorm: ``‖b_i‖²``, `N`.

    Returns:
        Squared distances, `P x N`.
    """
    sq = np.einsum("pj,pj->p", a, a)[:, None] + b_sqnorm[None, :] - 2.0 * (a @ b.T)
    # The expansion loses a few ulps near a == b; a squared distance is never negative.
    return np.maximum(sq, 0.0, out=sq)


def unit_kernel_matrix(points: Array, lengthscales: Array) -> Array:
    """SE-ARD kernel matrix with unit outputscale.

    ``K_ij = exp(−½·(x_i − x_j)ᵀΛ⁻¹(x_i − x_j))``

    Args:
        points: Support points, `N x d`.
        lengthscales: ARD lengthscales, `d`.

    Returns:
        Symmetric kernel matrix, `N x N`, float64, exactly 1 on the diagonal.
    """
    scaled = points / lengthscales
    gram = np.exp(-0.5 * _squared_distances(scaled, scaled, np.einsum("ij,ij->i", scaled, scaled)))
    # Symmetrise so that the roundoff of the expansion cannot make the matrix asymmetric.
    gram = 0.5 * (gram + gram.T)
    np.fill_diagonal(gram, 1.0)
    return gram


def prior_cholesky(unit_kernel: Array, jitter: float) -> tuple[Array, float]:
    """Lower Cholesky factor of ``K₁ + jitter·I``, raising the jitter tenfold until it succeeds.

    ``L Lᵀ = K₁ + j·I``

    Args:
        unit_kernel: Unit-outputscale kernel matrix ``K₁``, `N x N`.
        jitter: First jitter ``j`` to try (relative to the unit outputscale).

    Returns:
        ``(L, j)``: the lower factor, `N x N`, and the jitter that was used.

    Raises:
        numpy.linalg.LinAlgError: If ``K₁ + j·I`` is not positive definite even after
            raising ``j`` by ``10**4``.
    """
    current = jitter
    identity = np.eye(unit_kernel.shape[0])
    for _ in range(_MAX_JITTER_INCREASES + 1):
        try:
            return np.linalg.cholesky(unit_kernel + current * identity), current
        except np.linalg.LinAlgError:
            current *= 10.0
    raise np.linalg.LinAlgError(
        f"kernel matrix not positive definite with jitter up to {current / 10.0:.1e}"
    )


class KernelExpansion:
    """A fixed weighted sum of SE-ARD kernels, evaluated in batches.

    ``g(θ) = Σ_i c_i·exp(−½·(θ − x_i)ᵀΛ⁻¹(θ − x_i))`` with ``c_i = σ²·α_i``

    Everything that does not depend on ``θ`` (scaled points, their norms, ``c``) is computed once,
    so a call costs one `P x N` kernel block.
    """

    def __init__(
        self,
        points: Array,
        lengthscales: Array,
        coefficients: Array,
    ) -> None:
        """Store the expansion.

        Args:
            points: Support points ``X``, `N x d`.
            lengthscales: ARD lengthscales ``l``, `d`.
            coefficients: ``c = σ²·α``, `N`.
        """
        self.lengthscales = lengthscales
        self._scaled = points / lengthscales
        self._sqnorm = np.einsum("ij,ij->i", self._scaled, self._scaled)
        self._coefficients = coefficients

    def _weighted_kernel(self, scaled_theta: Array) -> Array:
        """``c_i·k₁(θ_p, x_i)``, `P x N`, for lengthscale-scaled queries `P x d`."""
        block = _squared_distances(scaled_theta, self._scaled, self._sqnorm)
        np.multiply(block, -0.5, out=block)
        np.exp(block, out=block)
        block *= self._coefficients
        return block

    def value(self, theta: Array) -> Array:
        """Evaluate the expansion.

        ``g(θ_p) = Σ_i c_i·k₁(θ_p, x_i)``

        Args:
            theta: Query points, `P x d`, float64.

        Returns:
            Values, `P`.
        """
        out = np.empty(theta.shape[0])
        for start in range(0, theta.shape[0], _CHUNK_ROWS):
            rows = slice(start, start + _CHUNK_ROWS)
            out[rows] = self._weighted_kernel(theta[rows] / self.lengthscales).sum(axis=1)
        return out

    def value_and_gradient(self, theta: Array) -> tuple[Array, Array]:
        """Evaluate the expansion and its gradient with respect to ``θ``.

        ``∇g(θ_p) = Λ^{-1/2}·Σ_i c_i·k₁(θ_p, x_i)·(x_i/l − θ_p/l)``

        Args:
            theta: Query points, `P x d`, float64.

        Returns:
            ``(values, gradients)`` with shapes `P` and `P x d`.
        """
        values = np.empty(theta.shape[0])
        gradients = np.empty(theta.shape)
        for start in range(0, theta.shape[0], _CHUNK_ROWS):
            rows = slice(start, start + _CHUNK_ROWS)
            scaled_theta = theta[rows] / self.lengthscales
            block = self._weighted_kernel(scaled_theta)
            totals = block.sum(axis=1)
            values[rows] = totals
            # In scaled coordinates u = θ/l the gradient is Σ_i c_i k_i (s_i − u); dθ = l·du.
            gradients[rows] = (block @ self._scaled - totals[:, None] * scaled_theta) / (
                self.lengthscales
            )
        return values, gradients
