"""Seeded generation of within-model objectives (docs/synthetic.md, "Generation").

Notation (see :mod:`simtune.tasks.synthetic.kernel`):
    K₁        unit-outputscale kernel matrix at the Sobol points, `N x N`
    j         prior jitter (``1e-6``, raised tenfold if Cholesky fails)
    L₁        lower Cholesky factor, ``L₁L₁ᵀ = K₁ + j·I``
    z         standard normal vector, `N`
    y         prior sample ``σ·L₁z`` at the support points
    α         ``(σ²K₁ + s²I)⁻¹ y``; the exact generator uses ``s² = σ²·j``, so ``α = L₁⁻ᵀz/σ``

Randomness: every draw comes from its own stream
``numpy.random.SeedSequence(seed, spawn_key=(d, scope, index, stream))``, so objective ``k`` is
the same whether it is built alone or in a batch, with or without a simulator, and the streams
never overlap (the spawn key has a fixed length and numpy pads the entropy to the pool size).
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, replace
from enum import IntEnum

import numpy as np
import scipy.linalg
import scipy.optimize
import torch

from simtune.tasks.protocol import Array
from simtune.tasks.synthetic.kernel import KernelExpansion, prior_cholesky, unit_kernel_matrix
from simtune.tasks.synthetic.lengthscales import (
    check_count,
    check_dimension,
    sample_lengthscales,
)
from simtune.tasks.synthetic.objective import (
    GAP_OUTPUTSCALE,
    OUTPUTSCALE,
    Generator,
    SyntheticObjective,
    check_generator,
)

__all__ = [
    "N_OPTIMIZER_STARTS",
    "N_POINTS",
    "PRIOR_JITTER",
    "PUBLISHED_SMOOTHING_NOISE",
    "make_objective",
    "make_objectives",
    "sobol_points",
]

logger = logging.getLogger(__name__)

N_POINTS: int = 1000
"""Support points (and prior-sample size) per objective."""

N_OPTIMIZER_STARTS: int = 15
"""L-BFGS-B starts from support points when computing ``f_max`` (``n_max``)."""

PUBLISHED_SMOOTHING_NOISE: float = math.log(2.0) + 1e-4
"""gpytorch's default likelihood noise ``softplus(0) + 1e-4 ≈ 0.6932``, left in by the published
generator's posterior mean (docs/deviations.md Y1)."""

PRIOR_JITTER: float = 1e-6
"""Jitter added to ``K₁`` for the prior Cholesky (relative to the outputscale)."""

_SHARED_SCOPE = 0  # per-dimension draws (the published generator's lengthscales); index is 0
_OBJECTIVE_SCOPE = 1  # per-objective draws


class _Stream(IntEnum):
    """What a random stream is used for; part of its spawn key."""

    LENGTHSCALES = 0
    GAP_LENGTHSCALES = 1
    PRIOR = 2
    GAP_PRIOR = 3
    OPTIMIZER_STARTS = 4


def _generator(seed: int, d: int, scope: int, index: int, stream: _Stream) -> np.random.Generator:
    """The numpy generator of one stream (see the module docstring)."""
    key = (d, scope, index, int(stream))
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


@functools.lru_cache(maxsize=16)
def _cached_sobol(d: int, n: int) -> Array:
    engine = torch.quasirandom.SobolEngine(d, scramble=False)
    points = engine.draw(n, dtype=torch.float64).numpy()
    points.flags.writeable = False
    return points


def sobol_points(d: int, n: int = N_POINTS) -> Array:
    """The first ``n`` points of the unscrambled Sobol sequence in ``[0, 1)^d`` (first is 0).

    Args:
        d: Dimension, ``1 <= d <= 21201``.
        n: Number of points.

    Returns:
        Read-only points, `n x d`, float64.
    """
    return _cached_sobol(check_dimension(d), check_count(n, "n", 1))


@dataclass(frozen=True)
class _Component:
    """Everything about ``f`` or the gap that does not depend on the prior draw ``z``.

    Attributes:
        lengthscales: ARD lengthscales, `d`.
        outputscale: ``σ²``.
        unit_cholesky: ``L₁``, `N x N`.
        jitter: The ``j`` in ``L₁L₁ᵀ = K₁ + j·I``.
        smoothing_noise: ``s²`` of the posterior mean.
        smoothing_factor: ``cho_factor(σ²K₁ + s²I)``, or ``None`` when ``s² = σ²·j``
            (the system is then ``σ²L₁L₁ᵀ`` and needs no second factorization).
    """

    lengthscales: Array
    outputscale: float
    unit_cholesky: Array
    jitter: float
    smoothing_noise: float
    smoothing_factor: tuple[Array, bool] | None

    def draw(self, z: Array) -> tuple[Array, Array]:
        """Prior sample and posterior-mean weights for one standard normal vector.

        ``y = σ·L₁z``, ``α = (σ²K₁ + s²I)⁻¹ y``

        Args:
            z: Standard normal draws, `N`.

        Returns:
            ``(y, α)``, each `N`.
        """
        scale = math.sqrt(self.outputscale)
        values = scale * (self.unit_cholesky @ z)
        if self.smoothing_factor is None:
            # (σ²L₁L₁ᵀ)⁻¹·σL₁z = L₁⁻ᵀz/σ: one triangular solve, no extra factorization.
            weights = scipy.linalg.solve_triangular(
                self.unit_cholesky, z, trans="T", lower=True, check_finite=False
            )
            return values, weights / scale
        return values, scipy.linalg.cho_solve(self.smoothing_factor, values, check_finite=False)

    def with_outputscale(self, outputscale: float) -> _Component:
        """The same kernel shape with another outputscale (exact generator only)."""
        if self.smoothing_factor is not None:
            raise ValueError("only a jitter-smoothed component can be rescaled")
        return replace(self, outputscale=outputscale, smoothing_noise=outputscale * self.jitter)


def _component(
    points: Array, lengthscales: Array, outputscale: float, generator: Generator
) -> _Component:
    """Factorize the kernel of one lengthscale vector for the given generator."""
    unit_kernel = unit_kernel_matrix(points, lengthscales)
    unit_cholesky, jitter = prior_cholesky(unit_kernel, PRIOR_JITTER)
    if jitter != PRIOR_JITTER:
        logger.warning("prior Cholesky needed jitter %.1e (lengthscales %s)", jitter, lengthscales)
    if generator == "exact":
        return _Component(
            lengthscales, outputscale, unit_cholesky, jitter, outputscale * jitter, None
        )
    system = outputscale * unit_kernel
    system[np.diag_indices_from(system)] += PUBLISHED_SMOOTHING_NOISE
    factor = scipy.linalg.cho_factor(system, lower=True, check_finite=False)
    return _Component(
        lengthscales, outputscale, unit_cholesky, jitter, PUBLISHED_SMOOTHING_NOISE, factor
    )


def _negated_sum(flat: Array, f: KernelExpansion, shape: tuple[int, int]) -> tuple[float, Array]:
    """``−Σ_k f(θ_k)`` and its gradient for a flattened batch of points (minimized by scipy)."""
    values, gradients = f.value_and_gradient(flat.reshape(shape))
    return -float(values.sum()), -gradients.ravel()


def _maximize(f: KernelExpansion, starts: Array, *, joint: bool) -> Array:
    """Local maxima of ``f`` inside ``[0, 1]^d`` by L-BFGS-B with the analytic gradient.

    Args:
        f: The objective's expansion.
        starts: Start points, `S x d`.
        joint: Optimize ``Σ_k f(θ_k)`` as one ``S·d`` problem, as botorch's
            ``gen_candidates_scipy`` does in the published code; otherwise one tight run per start.

    Returns:
        End points, `S x d`.
    """
    n_starts, d = starts.shape
    if joint:
        result = scipy.optimize.minimize(
            _negated_sum,
            starts.ravel(),
            args=(f, (n_starts, d)),
            jac=True,
            method="L-BFGS-B",
            bounds=[(0.0, 1.0)] * (n_starts * d),
        )
        return result.x.reshape(n_starts, d)
    ends = np.empty_like(starts)
    for k, start in enumerate(starts):
        result = scipy.optimize.minimize(
            _negated_sum,
            start,
            args=(f, (1, d)),
            jac=True,
            method="L-BFGS-B",
            bounds=[(0.0, 1.0)] * d,
            options={"ftol": 1e-13, "gtol": 1e-9, "maxiter": 2000},
        )
        ends[k] = result.x
    return ends


def _optimum(
    f: KernelExpansion,
    points: Array,
    prior_values: Array,
    generator: Generator,
    rng: np.random.Generator,
) -> tuple[float, Array]:
    """``f_max`` and the best point found (docs/deviations.md Y4; docs/synthetic.md has both).

    Published: L-BFGS-B from the ``N_OPTIMIZER_STARTS`` support points with the *smallest* prior
    values, ``f_max = max(best end value, max y)``. Exact: starts at the largest ``f(X)`` plus
    as many uniform random points, ``f_max = max(best end value, max f(X))``.

    Returns:
        ``(f_max, theta_max)``. ``theta_max``, `d`, is the best optimizer end point with the
        published generator, and the maximizer of ``f`` over the end points and the support
        points with the exact one.
    """
    support_values = f.value(points)
    if generator == "published":
        starts = points[np.argsort(prior_values, kind="stable")[:N_OPTIMIZER_STARTS]]
        ends = _maximize(f, starts, joint=True)
    else:
        best_support = np.argsort(-support_values, kind="stable")[:N_OPTIMIZER_STARTS]
        random_starts = rng.uniform(size=(N_OPTIMIZER_STARTS, points.shape[1]))
        ends = _maximize(f, np.vstack([points[best_support], random_starts]), joint=False)
    end_values = f.value(ends)
    if generator == "published":
        theta_max = ends[int(np.argmax(end_values))]
        f_max = max(float(end_values.max()), float(prior_values.max()))
    else:
        candidates = np.vstack([ends, points])
        candidate_values = np.concatenate([end_values, support_values])
        theta_max = candidates[int(np.argmax(candidate_values))]
        f_max = float(candidate_values.max())
    logger.debug(
        "f_max %.4f (optimizer %.4f, max f(X) %.4f, max y %.4f)",
        f_max,
        end_values.max(),
        support_values.max(),
        prior_values.max(),
    )
    return f_max, theta_max


@dataclass(frozen=True)
class _Family:
    """Everything shared by the objectives of one ``(d, seed, generator, two_source)``."""

    d: int
    seed: int
    generator: Generator
    two_source: bool
    points: Array
    shared_f: _Component | None
    shared_gap: _Component | None


def _family(d: int, seed: int, generator: Generator, two_source: bool) -> _Family:
    """Sobol points and, for the published generator, the per-dimension lengthscales and
    factorizations."""
    points = sobol_points(d)
    if generator == "exact":
        return _Family(d, seed, generator, two_source, points, None, None)

    def shared(stream: _Stream, outputscale: float) -> _Component:
        lengthscales = sample_lengthscales(d, _generator(seed, d, _SHARED_SCOPE, 0, stream))
        return _component(points, lengthscales, outputscale, generator)

    shared_f = shared(_Stream.LENGTHSCALES, OUTPUTSCALE)
    shared_gap = shared(_Stream.GAP_LENGTHSCALES, GAP_OUTPUTSCALE) if two_source else None
    return _Family(d, seed, generator, two_source, points, shared_f, shared_gap)


def _build(family: _Family, index: int) -> SyntheticObjective:
    """Objective ``index`` of a family."""
    d, seed, points = family.d, family.seed, family.points

    def stream(kind: _Stream) -> np.random.Generator:
        return _generator(seed, d, _OBJECTIVE_SCOPE, index, kind)

    f_component = family.shared_f
    if f_component is None:
        lengthscales = sample_lengthscales(d, stream(_Stream.LENGTHSCALES))
        f_component = _component(points, lengthscales, OUTPUTSCALE, family.generator)
    prior_values, weights = f_component.draw(stream(_Stream.PRIOR).standard_normal(N_POINTS))
    f = KernelExpansion(points, f_component.lengthscales, OUTPUTSCALE * weights)
    f_max, theta_max = _optimum(
        f, points, prior_values, family.generator, stream(_Stream.OPTIMIZER_STARTS)
    )
    gap: dict[str, object] = {}
    if family.two_source:
        # Published: an independent per-dimension lengthscale draw; exact: f's lengthscales, as
        # the paper states ("sampled independently ... using the same lengthscale").
        gap_component = family.shared_gap
        if gap_component is None:
            gap_component = f_component.with_outputscale(GAP_OUTPUTSCALE)
        gap_values, gap_weights = gap_component.draw(
            stream(_Stream.GAP_PRIOR).standard_normal(N_POINTS)
        )
        gap = {
            "gap_lengthscales": gap_component.lengthscales,
            "gap_prior_values": gap_values,
            "gap_weights": gap_weights,
            "gap_smoothing_noise": gap_component.smoothing_noise,
        }
    return SyntheticObjective(
        dim=d,
        index=index,
        seed=seed,
        generator=family.generator,
        points=points,
        lengthscales=f_component.lengthscales,
        prior_values=prior_values,
        weights=weights,
        smoothing_noise=f_component.smoothing_noise,
        f_max=f_max,
        theta_max=theta_max,
        **gap,  # type: ignore[arg-type]
    )


def make_objective(
    d: int,
    index: int,
    seed: int,
    *,
    generator: Generator | None = None,
    two_source: bool = True,
) -> SyntheticObjective:
    """Build objective ``index`` of the ``(d, seed)`` family without building the others.

    Identical to ``make_objectives(d, index + 1, seed, ...)[index]``. With the published
    generator this refactorizes the shared per-dimension kernels, so prefer
    :func:`make_objectives` when one process needs several objectives.

    Args:
        d: Dimension, ``d >= 1`` (the paper uses :data:`DIMENSIONS`).
        index: Objective index, ``>= 0``.
        seed: Family seed, ``>= 0``.
        generator: ``"published"`` (the published generator, the default) or ``"exact"``
            (each objective is exactly its GP sample); see docs/synthetic.md. The earlier
            names ``"reference"`` and ``"corrected"`` are accepted.
        two_source: Also generate the gap (the simulator). ``f`` does not depend on this flag.

    Returns:
        The objective.

    Raises:
        TypeError: If ``d``, ``index`` or ``seed`` is not an integer.
        ValueError: If one is out of range or ``generator`` is unknown.
    """
    chosen = check_generator("published" if generator is None else generator)
    d = check_dimension(d)
    index = check_count(index, "index", 0)
    seed = check_count(seed, "seed", 0)
    return _build(_family(d, seed, chosen, bool(two_source)), index)


def make_objectives(
    d: int,
    n_functions: int,
    seed: int,
    *,
    generator: Generator | None = None,
    two_source: bool = True,
) -> list[SyntheticObjective]:
    """Build objectives ``0 .. n_functions − 1`` of the ``(d, seed)`` family.

    Args:
        d: Dimension, ``d >= 1`` (the paper uses :data:`DIMENSIONS`, 100 functions each).
        n_functions: Number of objectives, ``>= 1``.
        seed: Family seed, ``>= 0``.
        generator: ``"published"`` (the default) or ``"exact"``, as for :func:`make_objective`.
        two_source: Also generate the gaps (the simulators).

    Returns:
        The objectives, ``result[k].index == k``.

    Raises:
        TypeError: If ``d``, ``n_functions`` or ``seed`` is not an integer.
        ValueError: If one is out of range or ``generator`` is unknown.
    """
    chosen = check_generator("published" if generator is None else generator)
    d = check_dimension(d)
    n_functions = check_count(n_functions, "n_functions", 1)
    seed = check_count(seed, "seed", 0)
    family = _family(d, seed, chosen, bool(two_source))
    return [_build(family, index) for index in range(n_functions)]
