"""Hyperparameters from the simulator: a fitted GP prior for f, before any robot rollout.

The simulator is free, so the kernel hyperparameters that a user would otherwise hand-tune are
fitted to simulator rollouts at a space-filling design:

    design    x0 plus n − 1 points of Latin hypercubes (random-CD optimized, seeded) in nested
              boxes around x0 of half-widths h, h/2, h/4, h/8 inside the design region
              R = bounds ∩ (x0 ± radius) (default: the bounds, the box the optimizer may
              search), see :func:`space_filling_design`; n = 10·d by default
    fit       MAP of log p(y | l, σ_f², σ_n², m) + log p(l, σ_f², σ_n²) with GPyTorch
              (SE-ARD, constant mean, learned homoscedastic noise), on standardized y, from
              three starting lengthscales (0.1, 0.3, 1 × the region's width); best posterior wins

What is derived from the fit (`Prior.optimizer_kwargs`, documented in docs/deviations.md H14):
    lengthscale                         the fitted values, capped at the design region's width
                                        (`Prior.search_lengthscale`; a longer one is flagged)
    outputscale, mean                   the fitted values
    noise (robot, initial)              max(σ_n² of the simulator, NOISE_FLOOR · σ_f²); the robot's
                                        own noise is re-estimated from real data as it arrives
    reality gap K_m (S-HCI-GIBO)        the same lengthscales, GAP_FRACTION · σ_f²
    simulator noise (S-HCI-GIBO)        max(σ_n² of the simulator, SIM_NOISE_FLOOR · σ_f²)
    δ (query half-width)                DELTA_FACTOR · mean(l)
    η                                   unchanged: with the normalized step (the default) it is
                                        already a fraction of the lengthscale

:func:`simtune.models.hyperposterior.pair_posterior` refines the gap variance and the robot's
noise from differences real − sim at points evaluated on both. Warnings (:class:`PriorWarning`)
flag fits the data do not support.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from simtune.models.kernels import DTYPE

logger = logging.getLogger(__name__)

#: Gap variance as a fraction of the fitted σ_f² (before any robot data refines it).
GAP_FRACTION = 0.2
#: δ = DELTA_FACTOR · mean fitted lengthscale.
DELTA_FACTOR = 0.5
#: Initial robot noise is at least NOISE_FLOOR · σ_f² (a deterministic simulator fits σ_n² ≈ 0).
NOISE_FLOOR = 1e-3
#: The simulator's observations in S-HCI-GIBO's model have noise at least SIM_NOISE_FLOOR · σ_f²
#: (`Prior.sim_model_noise`): the robot's floor.
SIM_NOISE_FLOOR = NOISE_FLOOR
#: Design points per dimension when `n` is not given (and at least MIN_DESIGN points).
POINTS_PER_DIMENSION = 10
MIN_DESIGN = 10
#: A fitted lengthscale above EDGE_FACTOR × the region's width is "at the edge of the box".
EDGE_FACTOR = 2.0
#: A fitted lengthscale below SHORT_FACTOR × the region's width is too short to be resolved.
SHORT_FACTOR = 0.05
_START_FACTORS = (0.1, 0.3, 1.0)
_LENGTHSCALE_RANGE = (1e-3, 20.0)  # × region width: the box constraint of the fit
_NOISE_MIN = 1e-8  # × var(y): the smallest noise the fit may reach


class PriorWarning(UserWarning):
    """The simulator data (or the robot data) contradict the fitted or stated prior."""


@dataclass(frozen=True)
class Prior:
    """A GP prior for f fitted from simulator rollouts (see the module docstring).

    Attributes:
        lengthscale: `d` SE-ARD lengthscales.
        outputscale: signal variance σ_f².
        noise: the simulator's fitted noise variance σ_n².
        mean: constant prior mean (in the direction of the values it was fitted on).
        n: simulator runs used.
        lower, upper: the design region.
        warnings: messages of the checks that failed (also issued as `PriorWarning`).
    """

    lengthscale: np.ndarray
    outputscale: float
    noise: float
    mean: float
    n: int
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)
    warnings: tuple[str, ...] = ()

    @property
    def dim(self) -> int:
        """The dimension of the fitted space."""
        return int(self.lengthscale.shape[0])

    @property
    def search_lengthscale(self) -> np.ndarray:
        """Lengthscales the optimizer uses: min(l_j, width_j of the design region).

        A lengthscale longer than the region is only bounded from below by the data (the
        simulator barely varies along it there); GIBO's step η·l and δ would then leave the
        region the prior was fitted on, so such lengthscales are capped at the region's width.
        """
        return np.minimum(self.lengthscale, self.upper - self.lower)

    @property
    def robot_noise(self) -> float:
        """Initial robot noise variance: max(simulator σ_n², NOISE_FLOOR · σ_f²)."""
        return max(self.noise, NOISE_FLOOR * self.outputscale)

    @property
    def sim_noise(self) -> float:
        """The simulator's own noise variance, as fitted (floored at 1e-6 · σ_f² for
        Cholesky): what the differences real − sim carry from the simulator (the pairs'
        posterior)."""
        return max(self.noise, 1e-6 * self.outputscale)

    def sim_model_noise(self, floor: float = SIM_NOISE_FLOOR) -> float:
        """Noise variance of the simulator's observations in S-HCI-GIBO's model:
        max(σ_n² of the simulator, floor · σ_f²).

        A deterministic simulator fits σ_n² ≈ 0, but the SE prior is not exact for it: with
        (near) zero noise the model interpolates hundreds of simulator values exactly and its
        gradient belief near θ* follows their fine structure. The default floor is the robot's
        (`NOISE_FLOOR`); `floor=1e-6` is the earlier rule (S-HCI-GIBO studies stored before
        `sim_noise_floor` existed replay with it).
        """
        return max(self.sim_noise, float(floor) * self.outputscale)

    @property
    def delta(self) -> float:
        """Query half-width δ = DELTA_FACTOR · mean(l)."""
        return DELTA_FACTOR * float(np.mean(self.search_lengthscale))

    @property
    def gap_outputscale(self) -> float:
        """Default reality-gap variance GAP_FRACTION · σ_f²."""
        return GAP_FRACTION * self.outputscale

    def optimizer_kwargs(self, method: str = "hci-gibo") -> dict[str, Any]:
        """Constructor keywords of a GIBO-family optimizer with these hyperparameters.

        The mean is in the direction of the values the prior was fitted on (the simulator's
        values as returned, i.e. the user's direction). For "s-hci-gibo" the default gap prior
        (same lengthscales, GAP_FRACTION · σ_f²) and the simulator's noise are included.
        """
        kwargs: dict[str, Any] = {
            "lengthscale": self.search_lengthscale.tolist(),
            "outputscale": self.outputscale,
            "noise": self.robot_noise,
            "mean": self.mean,
            "delta": self.delta,
        }
        if method == "s-hci-gibo":
            kwargs.update(
                sim_lengthscale=self.search_lengthscale.tolist(),
                sim_outputscale=self.gap_outputscale,
                sim_noise=self.sim_model_noise(),
            )
        elif method not in ("gibo", "hci-gibo"):
            raise ValueError(f"method must be 'gibo', 'hci-gibo' or 's-hci-gibo', got {method!r}")
        return kwargs

    def to_dict(self) -> dict[str, Any]:
        """JSON-serializable form."""
        return {
            "lengthscale": self.lengthscale.tolist(),
            "outputscale": self.outputscale,
            "noise": self.noise,
            "mean": self.mean,
            "n": self.n,
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "warnings": list(self.warnings),
        }


def default_design_size(dim: int) -> int:
    """Simulator runs of the design when `n` is not given: max(MIN_DESIGN, 10·d)."""
    return max(MIN_DESIGN, POINTS_PER_DIMENSION * int(dim))


def design_region(x0: Any, bounds: Any = None, radius: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """The design region bounds ∩ (x0 ± radius); without a radius, the bounds.

    Raises:
        ValueError: neither bounds nor a radius, a non-positive radius, or x0 outside bounds.
    """
    x = np.asarray(x0, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(x)):
        raise ValueError(f"x0 must be finite, got {x.tolist()}")
    if bounds is None and radius is None:
        raise ValueError(
            "fitting a prior needs a design region: give bounds (the box the optimizer may "
            "search) or a radius (a half-width around x0)"
        )
    lower, upper = np.full_like(x, -np.inf), np.full_like(x, np.inf)
    if bounds is not None:
        lower = np.broadcast_to(np.asarray(bounds[0], dtype=np.float64), x.shape).copy()
        upper = np.broadcast_to(np.asarray(bounds[1], dtype=np.float64), x.shape).copy()
        if np.any(lower >= upper):
            raise ValueError("bounds: lower must be below upper in every dimension")
        if np.any((x < lower) | (x > upper)):
            raise ValueError("x0 lies outside the bounds")
    if radius is not None:
        r = np.broadcast_to(np.asarray(radius, dtype=np.float64), x.shape)
        if not np.all(np.isfinite(r) & (r > 0)):
            raise ValueError(f"radius must be positive and finite, got {radius!r}")
        lower, upper = np.maximum(lower, x - r), np.minimum(upper, x + r)
    return lower, upper


def space_filling_design(
    x0: Any, lower: Any, upper: Any, n: int, seed: int = 0, levels: int | None = None
) -> np.ndarray:
    """`n x d` multi-scale design: x0 first, then Latin hypercubes in nested boxes around x0.

    Level k (k = 0 … K − 1) is a Latin hypercube (random-CD optimized) in
    [lower, upper] ∩ (x0 ± 2^(−k)·h), h = max(x0 − lower, upper − x0) per dimension, with
    (n − 1)/K points (the remainder goes to the outer levels). Nested scales put pairs of points
    at every separation from the region's width down to 1/2^(K−1) of it, so lengthscales shorter
    than the spacing of a single-scale design stay identifiable. K defaults to
    min(4, (n − 1) // 5) (at least 1). Each level's points lie in their own one of m equal
    slices of every dimension of its box (the Latin property). The same seed gives the same
    design.
    """
    from scipy.stats import qmc

    x = np.asarray(x0, dtype=np.float64).reshape(-1)
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    n = int(n)
    if n < 2:
        raise ValueError(f"a design needs at least 2 points, got n = {n}")
    count = max(1, min(4, (n - 1) // 5)) if levels is None else int(levels)
    if not 1 <= count <= n - 1:
        raise ValueError(f"levels must be between 1 and n - 1 = {n - 1}, got {levels}")
    sizes = [(n - 1) // count + (1 if k < (n - 1) % count else 0) for k in range(count)]
    half = np.maximum(x - lower, upper - x)
    points = [x.reshape(1, -1)]
    for k, size in enumerate(sizes):
        box_lower = np.maximum(lower, x - half * 0.5**k)
        box_upper = np.minimum(upper, x + half * 0.5**k)
        sampler = qmc.LatinHypercube(
            d=x.shape[0], optimization="random-cd", rng=np.random.default_rng([seed, 14, k])
        )
        points.append(box_lower + sampler.random(size) * (box_upper - box_lower))
    return np.concatenate(points, axis=0)


def design_levels(n: int) -> list[int]:
    """Points per level of :func:`space_filling_design` with the default level count."""
    count = max(1, min(4, (n - 1) // 5))
    return [(n - 1) // count + (1 if k < (n - 1) % count else 0) for k in range(count)]


def fit_hyperparameters(X: Any, y: Any, lower: Any, upper: Any, *, warn: bool = True) -> Prior:
    """MAP fit of (l, σ_f², σ_n², m) to simulator values `y` at `X` (see module docstring).

    Raises:
        ValueError: fewer than 2 points, non-finite values, or constant values.
    """
    from botorch.fit import fit_gpytorch_mll
    from botorch.models import SingleTaskGP
    from gpytorch.constraints import GreaterThan, Interval
    from gpytorch.kernels import RBFKernel, ScaleKernel
    from gpytorch.likelihoods import GaussianLikelihood
    from gpytorch.mlls import ExactMarginalLogLikelihood
    from gpytorch.priors import LogNormalPrior

    X = np.asarray(X, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    lower, upper = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    if X.ndim != 2 or X.shape[0] != y.shape[0] or X.shape[0] < 2:
        raise ValueError(f"need n >= 2 points with one value each, got X {X.shape}, y {y.shape}")
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
        raise ValueError("simulator values and design points must be finite")
    scale = float(np.std(y))
    if not scale > 0:
        raise ValueError(
            f"the simulator returned the same value {y[0]} at all {y.size} design points; "
            "no hyperparameters can be fitted (is the design region too small?)"
        )
    center = float(np.mean(y))
    width = upper - lower
    d = X.shape[1]
    Xt = torch.as_tensor((X - lower) / width, dtype=DTYPE)  # fit in unit coordinates
    Yt = torch.as_tensor((y - center) / scale, dtype=DTYPE).reshape(-1, 1)
    low, high = _LENGTHSCALE_RANGE
    best: tuple[float, Any] | None = None
    for factor in _START_FACTORS:
        start = factor * math.sqrt(d)  # in unit coordinates; √d: distances grow with d
        start = min(max(start, 2 * low), 0.5 * high)
        kernel = ScaleKernel(
            RBFKernel(
                ard_num_dims=d,
                lengthscale_prior=LogNormalPrior(
                    torch.tensor(math.log(0.5 * math.sqrt(d)), dtype=DTYPE),
                    torch.tensor(2.0, dtype=DTYPE),
                ),
                lengthscale_constraint=Interval(low, high),
            ),
            outputscale_prior=LogNormalPrior(
                torch.tensor(0.0, dtype=DTYPE), torch.tensor(2.0, dtype=DTYPE)
            ),
        )
        likelihood = GaussianLikelihood(noise_constraint=GreaterThan(_NOISE_MIN))
        model = SingleTaskGP(
            Xt, Yt, likelihood=likelihood, covar_module=kernel, outcome_transform=None
        ).to(DTYPE)
        model.covar_module.base_kernel.lengthscale = torch.full((1, d), start, dtype=DTYPE)
        model.covar_module.outputscale = torch.tensor(1.0, dtype=DTYPE)
        model.likelihood.noise = torch.tensor(1e-4, dtype=DTYPE)
        mll = ExactMarginalLogLikelihood(model.likelihood, model)
        try:
            fit_gpytorch_mll(mll)
        except Exception as error:  # one failed start is not fatal
            logger.warning("prior fit from start %.3g failed: %s", start, error)
            continue
        model.train()
        with torch.no_grad():
            output = model(Xt)
            objective = float(mll(output, Yt.reshape(-1)))
        if math.isfinite(objective) and (best is None or objective > best[0]):
            best = (objective, model)
    if best is None:
        raise RuntimeError("fitting the prior failed from every start")
    model = best[1]
    unit_ls = model.covar_module.base_kernel.lengthscale.detach().reshape(-1).numpy()
    lengthscale = unit_ls * width
    outputscale = float(model.covar_module.outputscale.detach()) * scale**2
    noise = float(model.likelihood.noise.detach().reshape(-1)[0]) * scale**2
    mean = center + scale * float(model.mean_module.constant.detach())
    messages = _checks(unit_ls, outputscale, noise)
    if warn:
        for message in messages:
            warnings.warn(message, PriorWarning, stacklevel=3)
    return Prior(
        lengthscale=lengthscale,
        outputscale=outputscale,
        noise=noise,
        mean=mean,
        n=int(X.shape[0]),
        lower=lower.copy(),
        upper=upper.copy(),
        warnings=tuple(messages),
    )


def _checks(unit_ls: np.ndarray, outputscale: float, noise: float) -> list[str]:
    messages = []
    edge = np.flatnonzero(unit_ls > EDGE_FACTOR)
    if edge.size:
        messages.append(
            f"fitted lengthscales of dimensions {edge.tolist()} exceed {EDGE_FACTOR}x the width "
            "of the design region: the simulator barely varies along them there (the data "
            "only bound them from below; the fitted value is at the edge of what it supports)"
        )
    tiny = np.flatnonzero(unit_ls < SHORT_FACTOR)
    if tiny.size:
        messages.append(
            f"fitted lengthscales of dimensions {tiny.tolist()} are below {SHORT_FACTOR}x the "
            "width of the design region: the simulator looks discontinuous or much rougher "
            "than the design resolves (more design points, n, or a smaller radius may help)"
        )
    if noise > 0.5 * outputscale:
        messages.append(
            f"the fitted noise variance {noise:.3g} is more than half the signal variance "
            f"{outputscale:.3g}: the simulator data look mostly like noise at this design"
        )
    return messages


def fit_prior(
    sim: Callable[[np.ndarray], float],
    x0: Any,
    bounds: Any = None,
    *,
    n: int | None = None,
    seed: int = 0,
    radius: Any = None,
) -> Prior:
    """Fit a GP prior for f from simulator rollouts (see the module docstring).

    Args:
        sim: the simulator, `theta -> float` (called n times; simulator runs are free).
        x0: `d` start point of the optimizer.
        bounds: `(lower, upper)` box the optimizer searches (the default design region).
        n: simulator runs (default max(10, 10·d)).
        seed: seed of the design.
        radius: optional half-width around x0 that restricts the design region.

    Returns:
        The fitted `Prior`; `prior.n` is the number of simulator runs used and
        `prior.optimizer_kwargs(method)` the keywords to pass on.

    Raises:
        ValueError: no design region, bad n, or a simulator value that is not finite.
    """
    lower, upper = design_region(x0, bounds, radius)
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("the design region must be bounded: give bounds or a radius")
    count = default_design_size(lower.shape[0]) if n is None else int(n)
    if count < 2:
        raise ValueError(f"n must be at least 2, got {n}")
    design = space_filling_design(x0, lower, upper, count, seed)
    values = []
    for theta in design:
        value = float(sim(theta.copy()))
        if not math.isfinite(value):
            raise ValueError(f"the simulator returned {value} at {theta.tolist()}")
        values.append(value)
    return fit_hyperparameters(design, values, lower, upper)
