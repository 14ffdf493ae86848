"""One within-model objective: the real function ``f``, its simulator ``f + gap`` and noise.

Notation (see :mod:`simtune.tasks.synthetic.kernel` for the kernel symbols):
    f(θ)       ``k_f(θ, X)·α_f``, the noiseless real objective (σ_f² = 1)
    gap(θ)     ``k_gap(θ, X)·α_gap``, the noiseless sim-to-real gap (σ_gap² = 0.2)
    sim(θ)     ``f(θ) + gap(θ)``, the noiseless simulator
    ε          observation noise ``N(0, σ²)`` with ``σ = 0.1``, for either source
    f_max      the optimum used for the solution accuracy ``SA = f(θ̂)/f_max``
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt
import torch

from simtune.tasks.protocol import Array
from simtune.tasks.switches import GENERATOR_SWITCH, Generator
from simtune.tasks.synthetic.kernel import KernelExpansion
from simtune.tasks.synthetic.lengthscales import check_dimension

__all__ = [
    "GAP_OUTPUTSCALE",
    "GENERATOR_ALIASES",
    "GENERATOR_SWITCH",
    "MEAN_SQUARE_POINTS",
    "NOISE_STD",
    "OUTPUTSCALE",
    "Generator",
    "SourceName",
    "SyntheticObjective",
    "ThetaLike",
    "check_generator",
]

GENERATOR_ALIASES = GENERATOR_SWITCH.aliases
"""Earlier names of the ``generator`` switch (:mod:`simtune.tasks.switches`)."""
check_generator = GENERATOR_SWITCH.check
SourceName = Literal["real", "sim"]
ThetaLike = npt.ArrayLike | torch.Tensor

NOISE_STD: float = 0.1
"""Standard deviation of the observation noise of both sources (variance 0.01)."""

OUTPUTSCALE: float = 1.0
"""Prior variance of ``f``."""

MEAN_SQUARE_POINTS: int = 4096
"""Sobol points of :meth:`SyntheticObjective.mean_square`."""

GAP_OUTPUTSCALE: float = 0.2
"""Prior variance of the gap (20 % of ``f``'s; a gap std of about 0.447 a priori)."""


def _frozen(value: object, shape: tuple[int, ...], name: str) -> Array:
    """Copy ``value`` into a read-only float64 array of the given shape, rejecting NaN/inf."""
    array = np.array(value, dtype=np.float64, copy=True)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {np.array2string(array, threshold=10)}")
    array.flags.writeable = False
    return array


@dataclass(frozen=True, eq=False)
class SyntheticObjective:
    """A GP-posterior-mean objective on ``[0, 1]^d`` with an optional biased simulator.

    ``f(θ) = Σ_i α_f,i·exp(−½·(θ − x_i)ᵀΛ_f⁻¹(θ − x_i))``, ``α_f = (K_f + s²I)⁻¹ y``

    Build instances with :func:`simtune.tasks.synthetic.make_objective`. All arrays are read-only
    float64 copies. Every evaluation method accepts one point (`d`, returns ``float``) or a batch
    (`P x d`, returns `P` numpy float64), as numpy, torch or nested sequences. Points outside
    the unit cube are allowed: the published optimizers can leave it, and ``f`` is defined
    everywhere (it decays to 0 far from ``X``).

    Attributes:
        dim: Dimension ``d``.
        index: Index of the objective within its ``(d, seed)`` family.
        seed: Seed of the family.
        generator: ``"published"`` (the published generator) or ``"exact"`` (each objective is
            exactly its GP sample); see docs/synthetic.md.
        points: Support points ``X``, `N x d` (unscrambled Sobol, same for every index).
        lengthscales: ARD lengthscales of ``f``, `d`.
        prior_values: The GP prior sample ``y`` at ``X``, `N`.
        weights: ``α_f = (σ_f²·K₁ + s²I)⁻¹ y``, `N`.
        smoothing_noise: ``s²`` of ``f``'s posterior mean (0.6932 with the published
            generator, the jitter ``σ_f²·j`` with the exact one).
        f_max: Optimum used by :meth:`solution_accuracy`.
        theta_max: Best point of ``f`` found while computing ``f_max``, `d`. Published: the
            best L-BFGS-B end point, so ``f_max = max(f(theta_max), max prior_values)``. Exact:
            the best of the end points and the support points, so ``f(theta_max) == f_max``.
        gap_lengthscales: ARD lengthscales of the gap, `d`, or ``None`` without a simulator.
        gap_prior_values: The gap's prior sample at ``X``, `N`, or ``None``.
        gap_weights: ``α_gap``, `N`, or ``None``.
        gap_smoothing_noise: ``s²`` of the gap's posterior mean, or ``None``.
        outputscale: ``σ_f²`` (a variance).
        gap_outputscale: ``σ_gap²`` (a variance).
        noise_std: Standard deviation of the observation noise.
    """

    dim: int
    index: int
    seed: int
    generator: Generator
    points: Array = field(repr=False)
    lengthscales: Array = field(repr=False)
    prior_values: Array = field(repr=False)
    weights: Array = field(repr=False)
    smoothing_noise: float
    f_max: float
    theta_max: Array = field(repr=False)
    gap_lengthscales: Array | None = field(default=None, repr=False)
    gap_prior_values: Array | None = field(default=None, repr=False)
    gap_weights: Array | None = field(default=None, repr=False)
    gap_smoothing_noise: float | None = None
    outputscale: float = OUTPUTSCALE
    gap_outputscale: float = GAP_OUTPUTSCALE
    noise_std: float = NOISE_STD
    _f: KernelExpansion = field(init=False, repr=False)
    _gap: KernelExpansion | None = field(init=False, repr=False)
    _sim: tuple[KernelExpansion, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        """Validate, freeze the arrays and precompute the kernel expansions."""
        set_ = object.__setattr__  # the dataclass is frozen; these run once, at construction
        set_(self, "generator", check_generator(self.generator))
        d = check_dimension(self.dim)
        set_(self, "dim", d)
        n = np.shape(self.points)[0] if np.ndim(self.points) == 2 else -1
        if n < 1:
            raise ValueError(f"points must have shape (N, {d}), got {np.shape(self.points)}")
        set_(self, "points", _frozen(self.points, (n, d), "points"))
        for name, shape in (("lengthscales", (d,)), ("prior_values", (n,)), ("weights", (n,))):
            set_(self, name, _frozen(getattr(self, name), shape, name))
        set_(self, "theta_max", _frozen(self.theta_max, (d,), "theta_max"))
        for name in ("smoothing_noise", "outputscale", "gap_outputscale", "noise_std", "f_max"):
            set_(self, name, float(getattr(self, name)))
        if not (math.isfinite(self.f_max) and self.f_max > 0.0):
            raise ValueError(
                f"f_max must be finite and > 0 for the solution accuracy, got {self.f_max}"
            )
        if np.any(self.lengthscales <= 0.0):
            raise ValueError(f"lengthscales must be > 0, got {self.lengthscales}")
        if self.noise_std < 0.0:
            raise ValueError(f"noise_std must be >= 0, got {self.noise_std}")
        f = KernelExpansion(self.points, self.lengthscales, self.outputscale * self.weights)
        set_(self, "_f", f)

        gap_fields = ("gap_lengthscales", "gap_prior_values", "gap_weights", "gap_smoothing_noise")
        present = [getattr(self, name) is not None for name in gap_fields]
        if any(present) and not all(present):
            raise ValueError(f"give all of {gap_fields} or none of them, got presence {present}")
        if not all(present):
            set_(self, "_gap", None)
            set_(self, "_sim", ())
            return
        set_(self, "gap_lengthscales", _frozen(self.gap_lengthscales, (d,), "gap_lengthscales"))
        set_(self, "gap_prior_values", _frozen(self.gap_prior_values, (n,), "gap_prior_values"))
        set_(self, "gap_weights", _frozen(self.gap_weights, (n,), "gap_weights"))
        set_(self, "gap_smoothing_noise", float(self.gap_smoothing_noise))  # type: ignore[arg-type]
        gap_coefficients = self.gap_outputscale * self.gap_weights
        gap = KernelExpansion(self.points, self.gap_lengthscales, gap_coefficients)
        set_(self, "_gap", gap)
        if np.array_equal(self.lengthscales, self.gap_lengthscales):
            # Same kernel shape: f + gap is a single expansion, one kernel block per call.
            merged = self.outputscale * self.weights + gap_coefficients
            set_(self, "_sim", (KernelExpansion(self.points, self.lengthscales, merged),))
        else:
            set_(self, "_sim", (f, gap))

    def mean_square(self, which: Literal["f", "gap"] = "f", n: int = MEAN_SQUARE_POINTS) -> float:
        """E[g(θ)²] for θ uniform in [0, 1]^d, g = ``f`` or the gap: the scale the generated
        function shows about the models' prior mean 0 (what "σ_f²" should be told to be).

        Estimated on `n` scrambled Sobol points (seed 0, so every method of a sweep gets the
        same number). In high dimensions it falls well below :data:`OUTPUTSCALE`: the function
        is a kernel expansion on finitely many support points and decays away from them.

        Raises:
            ValueError: For an unknown `which` or `n` < 1, or "gap" without a simulator.
        """
        from scipy.stats import qmc

        if which not in ("f", "gap"):
            raise ValueError(f"which must be 'f' or 'gap', got {which!r}")
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        expansion = self._f if which == "f" else self._require_simulator()
        points = qmc.Sobol(self.dim, scramble=True, seed=0).random(n)
        return float(np.mean(np.square(expansion.value(points))))

    @property
    def two_source(self) -> bool:
        """Whether the objective has a gap, i.e. a simulator source."""
        return self._gap is not None

    def _as_batch(self, theta: ThetaLike) -> tuple[Array, bool]:
        """Convert ``theta`` to a float64 `P x d` array; the flag says whether it was one point."""
        if isinstance(theta, torch.Tensor):
            array = theta.detach().to(device="cpu", dtype=torch.float64).numpy()
        else:
            array = np.asarray(theta, dtype=np.float64)
        if array.ndim not in (1, 2) or array.shape[-1] != self.dim:
            raise ValueError(
                f"theta must have shape ({self.dim},) or (P, {self.dim}), got shape {array.shape}"
            )
        if not np.all(np.isfinite(array)):
            raise ValueError(f"theta must be finite, got {np.array2string(array, threshold=20)}")
        single = array.ndim == 1
        return (array[None, :] if single else array), single

    def _require_simulator(self) -> KernelExpansion:
        if self._gap is None:
            raise ValueError(
                f"objective (d={self.dim}, index={self.index}, seed={self.seed}) was built with "
                "two_source=False and has no gap or simulator"
            )
        return self._gap

    def f(self, theta: ThetaLike) -> float | Array:
        """Noiseless real objective.

        ``f(θ) = k_f(θ, X)·α_f``

        Args:
            theta: One point, `d`, or a batch, `P x d`.

        Returns:
            ``float`` for one point, else `P` float64.
        """
        batch, single = self._as_batch(theta)
        values = self._f.value(batch)
        return float(values[0]) if single else values

    def gap(self, theta: ThetaLike) -> float | Array:
        """Noiseless sim-to-real gap.

        ``gap(θ) = k_gap(θ, X)·α_gap``

        Takes and returns what :meth:`f` does.

        Raises:
            ValueError: If the objective has no simulator (``two_source=False``).
        """
        gap = self._require_simulator()
        batch, single = self._as_batch(theta)
        values = gap.value(batch)
        return float(values[0]) if single else values

    def sim(self, theta: ThetaLike) -> float | Array:
        """Noiseless simulator.

        ``sim(θ) = f(θ) + gap(θ)``

        Takes and returns what :meth:`f` does.

        Raises:
            ValueError: If the objective has no simulator (``two_source=False``).
        """
        self._require_simulator()
        batch, single = self._as_batch(theta)
        values = sum(term.value(batch) for term in self._sim)
        return float(values[0]) if single else values

    def gradient(self, theta: ThetaLike) -> Array:
        """Analytic gradient of the noiseless real objective.

        ``∇f(θ) = Σ_i σ_f²·α_f,i·k₁(θ, x_i)·Λ_f⁻¹(x_i − θ)``

        Args:
            theta: One point, `d`, or a batch, `P x d`.

        Returns:
            Gradient, `d` for one point, else `P x d`.
        """
        batch, single = self._as_batch(theta)
        _, gradients = self._f.value_and_gradient(batch)
        return gradients[0] if single else gradients

    def value(self, theta: ThetaLike, source: SourceName = "real") -> float | Array:
        """Noiseless value of an information source: ``f`` for ``"real"``, ``sim`` for ``"sim"``.

        Args:
            theta: One point, `d`, or a batch, `P x d`.
            source: ``"real"`` or ``"sim"``.

        Returns:
            ``float`` for one point, else `P` float64.

        Raises:
            ValueError: For an unknown source, or ``"sim"`` without a simulator.
        """
        if source == "real":
            return self.f(theta)
        if source == "sim":
            return self.sim(theta)
        raise ValueError(f"source must be one of {get_args(SourceName)}, got {source!r}")

    def observe(
        self, theta: ThetaLike, source: SourceName, rng: np.random.Generator
    ) -> float | Array:
        """Noisy observation of an information source (docs/synthetic.md, "Generation", step 5).

        ``y = value(θ, source) + ε``, ``ε ~ N(0, noise_std²)`` independently per point

        Args:
            theta: One point, `d`, or a batch, `P x d`.
            source: ``"real"`` (``f``) or ``"sim"`` (``f + gap``; the gap itself is noiseless).
            rng: Source of the noise; one standard normal is drawn per point.

        Returns:
            ``float`` for one point, else `P` float64.

        Raises:
            TypeError: If ``rng`` is not a ``numpy.random.Generator``.
            ValueError: For an unknown source, or ``"sim"`` without a simulator.
        """
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        clean = self.value(theta, source)
        if isinstance(clean, float):
            return clean + self.noise_std * float(rng.standard_normal())
        return clean + self.noise_std * rng.standard_normal(clean.shape[0])

    def solution_accuracy(self, value: npt.ArrayLike) -> float | Array:
        """Solution accuracy of noiseless real values (paper, "Results"; docs/deviations.md Y5).

        Published generator: ``SA = value/f_max`` (no rescaling, may be < 0, and may be
        unreachable or exceed 1 because of the published ``f_max``). Exact generator:
        ``SA = value/max(f_max, value)``, so ``SA <= 1`` even if an optimizer beats ``f_max``
        (it can only do so by the optimizer tolerance of ``f_max``'s multi-start search).

        Args:
            value: Noiseless ``f`` at the iterates, a scalar or any array shape.

        Returns:
            ``float`` for a scalar, else a float64 array of the same shape.

        Raises:
            ValueError: If a value is not finite.
        """
        array = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(array)):
            raise ValueError(f"value must be finite, got {np.array2string(array, threshold=20)}")
        if self.generator == "published":
            accuracy = array / self.f_max
        else:
            accuracy = array / np.maximum(self.f_max, array)
        return float(accuracy) if accuracy.ndim == 0 else accuracy
