"""Confidence-region Bayesian optimization (CRBO; Fröhlich, Zeilinger and Klenske, L4DC 2021).

"Cautious Bayesian Optimization for Efficient and Scalable Policy Search": BO whose search space
is the sublevel set of the posterior standard deviation,

    C_γ = {x ∈ [lower, upper] : σ_t(x) ≤ γ σ_f}          (σ_f² = outputscale, γ ∈ (0, 1))
    x_{t+1} = argmax_{x ∈ C_γ} μ_t(x) + β σ_t(x)         (UCB; the paper's LCB for minimization)

with γ = 0.6 and β = 2 as in the authors' setup. The region grows around the data as they
accumulate, which keeps the search local to the start policy x0 (the first query).

Maximizing inside C_γ:
    1. Feasible starts. With a single observation x_i the posterior variance is
       σ²(x) = σ_f² − k(x, x_i)² / (σ_f² + σ_n²), so C_γ contains the ellipsoid
       ‖(x − x_i)/l‖² ≤ r² with r² = −log((1 − γ²)(1 + σ_n²/σ_f²)); more data only lower σ, so
       these ellipsoids around every observed point lie in C_γ (clipping into the box keeps
       them inside, as x_i is in the box). Raw samples are drawn inside them and in the shells
       r < ‖·‖ ≤ 2r (kept only where σ ≤ γσ_f holds), plus the observed points themselves.
    2. SLSQP on the best starts with the constraint γ²σ_f²(1 − 10⁻⁶) − σ²(x) ≥ 0 and the box;
       a result is accepted only if it satisfies σ²(x) ≤ γ²σ_f²(1 − 10⁻⁹), otherwise its
       (feasible) start is kept. The query therefore always lies in C_γ (the one exception:
       points told as run far outside the bounds can leave no candidate of the bounds in C_γ;
       then the least uncertain candidate is queried and a warning logged).
The region is non-empty iff σ_n²/σ_f² < γ²/(1 − γ²), which is checked.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from scipy.optimize import minimize

from simtune.models.kernels import DTYPE
from simtune.optimizers.base import OptimizerConfig, Routine
from simtune.optimizers.gp_baseline import GPBaseline, GPBaselineConfig
from simtune.threads import decision_threads

logger = logging.getLogger(__name__)

# SLSQP aims slightly inside the region so that its small constraint violations stay inside.
_CONSTRAINT_MARGIN = 1e-6
# Accepted points satisfy σ² ≤ γ²σ_f²(1 − 10⁻⁹), so a recomputation that rounds differently
# (batched versus single-point kernel matrices) still finds them inside.
_FEASIBILITY_MARGIN = 1e-9


@dataclass(frozen=True, kw_only=True)
class CRBOConfig(GPBaselineConfig):
    """The keyword arguments of :class:`CRBO` (see there), validated."""

    optimizer: ClassVar[str] = "CRBO"
    needs_bounds: ClassVar[bool] = False

    gamma: float = 0.6
    beta: float = 2.0
    raw_samples: int = 256

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.gamma < 1:
            raise ValueError(f"gamma must lie in (0, 1), got {self.gamma!r}")
        if not (np.isfinite(self.beta) and self.beta >= 0):
            raise ValueError(f"beta must be non-negative, got {self.beta!r}")


class CRBO(GPBaseline):
    """CRBO: UCB maximized inside the confidence region σ(x) ≤ γσ_f, ask/tell.

    The recommendation `theta` is the evaluated point with the highest posterior mean (as in
    the authors' evaluation).

    The keywords `x0`, `lengthscale`, `outputscale`, `noise`, `mean`, `hyperpriors`, `direction`
    are those of every GP baseline (:class:`GPBaseline`). Its own keywords, and the shared ones
    that mean more here:

    Args:
        gamma: confidence-region level γ ∈ (0, 1).
        beta: UCB exploration weight β.
        bounds: optional `(lower, upper)` intersected with the region.
        num_restarts: SLSQP starts (the best feasible raw samples).
        raw_samples: candidate starts drawn in the region.
        hyperparameters: "fixed" (default) or "map" (a refit that would empty the region is
            rejected).
        seed: seed of the raw samples.
    """

    method = "crbo"
    Config = CRBOConfig
    _config: CRBOConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        super()._start(x0, config)
        gamma, beta = self._config.gamma, self._config.beta
        self.gamma = float(gamma)
        self.beta = float(beta)
        if self.ball_radius() is None:
            raise ValueError(
                f"the confidence region is empty: noise/outputscale = {self.noise}/"
                f"{self.kernel.outputscale} must be below gamma²/(1 − gamma²) = "
                f"{self.gamma**2 / (1 - self.gamma**2):.4g}"
            )

    @property
    def theta(self) -> np.ndarray:
        """The recommendation: the best posterior-mean point among the data."""
        return self._best_mean_point()

    @property
    def threshold(self) -> float:
        """γ σ_f, the largest posterior standard deviation allowed for a query."""
        return self.gamma * math.sqrt(self.kernel.outputscale)

    def ball_radius(self) -> float | None:
        """r with C_γ ⊇ {‖(x − x_i)/l‖ ≤ r} around every observed x_i (None: region empty)."""
        ratio = (1.0 - self.gamma**2) * (1.0 + self.noise / self.kernel.outputscale)
        return math.sqrt(-math.log(ratio)) if ratio < 1.0 else None

    def _loop(self) -> Routine:
        while True:
            self._refit_inside_region()
            with decision_threads(torch_intra_op=True):
                x = self._next_point()
            yield from self._evaluate(x, role="query")

    def _refit_inside_region(self) -> None:
        kernel, model = self.kernel, self.model
        self._refit()
        if self.ball_radius() is None:
            logger.warning(
                "MAP outputscale %.4g empties the confidence region; keeping %.4g",
                self.kernel.outputscale,
                kernel.outputscale,
            )
            self.kernel, self.model = kernel, model

    # ------------------------------------------------------------------ the constrained search
    def _ucb_and_variance(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """μ + βσ and σ² at the rows of `x` (`m x d` → `m`, `m`)."""
        posterior = self.model.posterior(x)
        variance = posterior.variance
        return posterior.mean + self.beta * variance.clamp_min(1e-12).sqrt(), variance

    def _feasible_starts(self) -> torch.Tensor:
        """Observed points and raw samples in the ellipsoids/shells that satisfy σ ≤ γσ_f."""
        radius = self.ball_radius()
        assert radius is not None
        data = self.model.train_X.numpy()
        centres = data[self.rng.integers(data.shape[0], size=self.raw_samples)]
        directions = self.rng.standard_normal((self.raw_samples, self.dim))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        uniform = self.rng.random(self.raw_samples)
        inner = self.raw_samples // 2
        # Uniform in the inner ellipsoid, then out to twice its radius.
        scale = np.concatenate([uniform[:inner] ** (1.0 / self.dim), 1.0 + uniform[inner:]])
        samples = centres + radius * scale[:, None] * directions * self.kernel.lengthscale.numpy()
        points = np.concatenate([data, samples])
        if self.bounds is not None:
            points = np.clip(points, self.bounds[0], self.bounds[1])
        candidates = torch.as_tensor(points, dtype=DTYPE)
        with torch.no_grad():
            _, variance = self._ucb_and_variance(candidates)
        feasible = variance <= self.threshold**2 * (1 - _FEASIBILITY_MARGIN)
        if not bool(feasible.any()):
            # Only possible when points told as run lie far outside the bounds; raising here
            # would end the routine, so the least uncertain candidate is queried instead.
            logger.warning(
                "no candidate in the bounds satisfies σ ≤ %.4g; querying the least uncertain one",
                self.threshold,
            )
            return candidates[torch.argmin(variance)].reshape(1, -1)
        return candidates[feasible]

    def _next_point(self) -> np.ndarray:
        """argmax of μ + βσ over C_γ ∩ bounds (SLSQP from the best feasible starts)."""
        starts = self._feasible_starts()
        with torch.no_grad():
            values, _ = self._ucb_and_variance(starts)
        order = torch.argsort(values, descending=True)[: self.num_restarts]
        best_x, best_value = starts[order[0]].numpy(), float(values[order[0]])
        for index in order.tolist():
            x, value = self._local_maximum(starts[index].numpy())
            if value > best_value:
                best_x, best_value = x, value
        return best_x.copy()

    def _local_maximum(self, start: np.ndarray) -> tuple[np.ndarray, float]:
        """SLSQP from a feasible `start`; returns the start unless the result is feasible."""
        limit = self.threshold**2
        cache: dict[bytes, tuple[float, np.ndarray, float, np.ndarray]] = {}

        def evaluate(z: np.ndarray) -> tuple[float, np.ndarray, float, np.ndarray]:
            """−UCB, its gradient, the slack and its gradient from one posterior (memoized)."""
            key = z.tobytes()
            if key not in cache:
                x = torch.as_tensor(z, dtype=DTYPE).reshape(1, -1).requires_grad_(True)
                ucb, variance = self._ucb_and_variance(x)
                (ucb_grad,) = torch.autograd.grad(ucb.sum(), x, retain_graph=True)
                (variance_grad,) = torch.autograd.grad(variance.sum(), x)
                cache.clear()  # SLSQP asks for the value, then the constraint, of one point
                cache[key] = (
                    -float(ucb.detach()),
                    -ucb_grad.reshape(-1).numpy(),
                    limit * (1 - _CONSTRAINT_MARGIN) - float(variance.detach()),
                    -variance_grad.reshape(-1).numpy(),
                )
            return cache[key]

        def negative_ucb(z: np.ndarray) -> tuple[float, np.ndarray]:
            value, grad, _, _ = evaluate(z)
            return value, grad

        def slack(z: np.ndarray) -> np.ndarray:
            return np.array([evaluate(z)[2]])

        def slack_jacobian(z: np.ndarray) -> np.ndarray:
            return evaluate(z)[3].reshape(1, -1)

        box = None if self.bounds is None else list(zip(*self.bounds, strict=True))
        result = minimize(
            negative_ucb,
            start,
            jac=True,
            method="SLSQP",
            bounds=box,
            constraints={"type": "ineq", "fun": slack, "jac": slack_jacobian},
            options={"maxiter": 100},
        )
        x = np.asarray(result.x, dtype=np.float64)
        if self.bounds is not None:
            x = np.clip(x, self.bounds[0], self.bounds[1])
        candidate = torch.as_tensor(np.stack([start, x]), dtype=DTYPE)
        with torch.no_grad():
            values, variance = self._ucb_and_variance(candidate)
        if bool(variance[1] <= limit * (1 - _FEASIBILITY_MARGIN)) and bool(
            torch.isfinite(values[1])
        ):
            return x, float(values[1])
        return start, float(values[0])
