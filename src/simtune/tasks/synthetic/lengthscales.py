"""Lengthscale distribution of the within-model benchmark (docs/synthetic.md, "Generation").

Notation:
    d         dimension of the domain ``[0, 1]^d``
    δ(n)      approximate mean distance between two uniform points in ``[0, 1]^n``
    l(d)      mean lengthscale scale of dimension ``d``; ``l(2) = 0.1``
    l_j       ARD lengthscale of coordinate ``j``; ``l_j ~ U(2·l(d)·0.7, 2·l(d)·1.3)``

The lengthscales grow with ``d`` so that an objective varies about as much over the mean distance
between two points of the cube in every dimension, which keeps the difficulty comparable
(the paper's Section "Synthetic experiments", after Müller et al., Appendix A.5).
"""

from __future__ import annotations

import math
import operator

import numpy as np
import numpy.typing as npt

__all__ = [
    "DIMENSIONS",
    "LENGTHSCALE_FACTOR",
    "LENGTHSCALE_SPREAD",
    "lengthscale_bounds",
    "mean_distance",
    "mean_lengthscale",
    "sample_lengthscales",
]

DIMENSIONS: tuple[int, ...] = (4, 8, 12, 20, 32, 52)
"""Dimensions of the paper's within-model comparison (one figure panel each)."""

LENGTHSCALE_FACTOR: float = 2.0
"""The mean of the sampled lengthscales is ``LENGTHSCALE_FACTOR·l(d)`` (``factor_lengthscale``)."""

LENGTHSCALE_SPREAD: float = 0.3
"""Half-width of the uniform lengthscale distribution relative to its mean (``γ``)."""


def check_dimension(d: object) -> int:
    """Return ``d`` as an ``int`` after checking that it is a positive integer.

    Args:
        d: The candidate dimension.

    Returns:
        ``d`` as a Python ``int``.

    Raises:
        TypeError: If ``d`` is not an integer (``bool`` included).
        ValueError: If ``d < 1``.
    """
    return check_count(d, "dimension", 1)


def check_count(value: object, name: str, minimum: int) -> int:
    """Return ``value`` as an ``int`` after checking that it is an integer ``>= minimum``.

    Raises:
        TypeError: If ``value`` is not an integer (``bool`` included), naming ``name``.
        ValueError: If ``value < minimum``.
    """
    if isinstance(value, bool):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    try:
        number = operator.index(value)
    except TypeError:
        raise TypeError(f"{name} must be an integer, got {value!r}") from None
    if number < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {number}")
    return number


def mean_distance(n: int) -> float:
    """Approximate mean distance between two uniform points of ``[0, 1]^n``.

    ``δ(n) = sqrt(n/6)·sqrt((1 + 2·sqrt(1 − 3/(5n)))/3)``

    Args:
        n: Dimension, ``n >= 1``.

    Returns:
        ``δ(n)``.
    """
    n = check_dimension(n)
    return math.sqrt(n / 6.0) * math.sqrt((1.0 + 2.0 * math.sqrt(1.0 - 3.0 / (5.0 * n))) / 3.0)


def mean_lengthscale(d: int) -> float:
    """Lengthscale scale ``l(d)`` of the benchmark (docs/synthetic.md table: ``l(4) = 0.1459``).

    ``l(d) = 0.1·δ(d)/δ(2)``

    Args:
        d: Dimension, ``d >= 1``.

    Returns:
        ``l(d)``; the sampled lengthscales have mean ``2·l(d)``.
    """
    return 0.1 * mean_distance(d) / mean_distance(2)


def lengthscale_bounds(d: int) -> tuple[float, float]:
    """Support of the per-coordinate lengthscale distribution.

    ``[2·l(d)·(1 − 0.3), 2·l(d)·(1 + 0.3)]``

    Args:
        d: Dimension, ``d >= 1``.

    Returns:
        ``(low, high)``.
    """
    centre = LENGTHSCALE_FACTOR * mean_lengthscale(d)
    return centre * (1.0 - LENGTHSCALE_SPREAD), centre * (1.0 + LENGTHSCALE_SPREAD)


def sample_lengthscales(d: int, rng: np.random.Generator) -> npt.NDArray[np.float64]:
    """Draw one ARD lengthscale vector.

    ``l_j ~ Uniform(2·l(d)·0.7, 2·l(d)·1.3)`` independently for ``j = 1..d``

    Args:
        d: Dimension, ``d >= 1``.
        rng: Source of randomness; ``d`` uniforms are drawn from it.

    Returns:
        Lengthscales, shape `d`, float64.

    Raises:
        TypeError: If ``rng`` is not a ``numpy.random.Generator``.
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    low, high = lengthscale_bounds(d)
    return rng.uniform(low, high, size=check_dimension(d)).astype(np.float64, copy=False)
