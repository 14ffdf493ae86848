"""MinUCB and LA-MinUCB (Fan, Wang, Ng and Hu, "Minimizing UCB: a Better Local Search Strategy
in Local Bayesian Optimization", NeurIPS 2024).

Both keep GIBO's loop and replace its gradient step by minimizing the upper confidence bound of
the (minimized) objective in the local region; routines maximize, so here the step maximizes
the lower bound LCB(x) = μ(x) − βσ(x) (formulas in :mod:`simtune.acquisition.confidence`).

MinUCB, one policy update:
    1. evaluate θ* on the robot (as GIBO);
    2. query b points (b = `max_queries_per_step`, default d) by GIBO's gradient information in
       θ* ± δ;
    3. θ* ← argmax_{x ∈ θ* ± δ ∩ bounds} μ(x) − βσ(x) (θ* itself when no point of the region
       has a higher bound).
LA-MinUCB replaces the query rule of step 2 by the one-step look-ahead of the bound:
    z = argmax_{z ∈ θ* ± δ} max_{x ∈ θ* ± δ} μ(x) − β σ_z(x),
σ_z the posterior standard deviation once z is observed (its value unseen, so the mean's
expectation is unchanged): the query whose observation raises the best attainable bound most.

Compute. Both bounds are maximized by multi-start L-BFGS-B; with `gradient="closed-form"`
(default) each L-BFGS-B evaluation uses the bound's closed-form numpy value and gradient
(`LowerBound.value_and_grad`, `LookAheadBound.value_and_grad` in
:mod:`simtune.acquisition.confidence`), with `gradient="autograd"` a torch forward and
`torch.autograd.grad`. The two are the same function and gradient to rounding, but the bounds are
flat near their maxima, so L-BFGS-B's stopping point moves with the last bits of the gradient:
the queries of the two paths agree to about 1e-9-1e-3, not bit for bit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from simtune.acquisition.confidence import LookAheadBound, LowerBound, lower_bound
from simtune.acquisition.optimize import Acquisition
from simtune.models.kernels import as_float64
from simtune.optimizers.base import OptimizerConfig, unused
from simtune.optimizers.gibo import GIBO, Candidate, GIBOConfig, UpdateRecord

#: How L-BFGS-B gets the bounds' gradients (the `gradient` argument).
GRADIENTS = ("closed-form", "autograd")
_STEP_IS_THE_BOUND = "the step is to the best confidence bound nearby, not along the gradient"


@dataclass(frozen=True, kw_only=True)
class MinUCBConfig(GIBOConfig):
    """The keyword arguments of :class:`MinUCB` (see there): GIBO's but the step's, and the
    bound's weight."""

    optimizer: ClassVar[str] = "MinUCB"

    eta: float | Mapping[int, float] = unused(0.25, _STEP_IS_THE_BOUND)
    normalize_step: bool = unused(True, _STEP_IS_THE_BOUND)
    beta: float = 1.0
    gradient: str = "closed-form"

    def __post_init__(self) -> None:
        if not (np.isfinite(self.beta) and self.beta > 0):
            raise ValueError(f"beta must be a positive finite weight, got {self.beta!r}")
        if self.gradient not in GRADIENTS:
            raise ValueError(f"gradient must be one of {GRADIENTS}, got {self.gradient!r}")
        super().__post_init__()


@dataclass(frozen=True, kw_only=True)
class LAMinUCBConfig(MinUCBConfig):
    """The keyword arguments of :class:`LAMinUCB`: MinUCB's."""

    optimizer: ClassVar[str] = "LAMinUCB"


class MinUCB(GIBO):
    """MinUCB, ask/tell: GIBO's queries, then a step to the best confidence bound nearby.

    Takes every `GIBO` argument but `eta` and `normalize_step` (the bound sets the step; they
    are refused) plus:

    Args:
        beta: confidence weight β of μ − βσ (default 1).
        gradient: "closed-form" (default): L-BFGS-B on the bound's closed-form value and
            gradient; "autograd": on a torch forward and autograd (the same function to
            rounding, several times slower; see the module docstring).
    """

    method = "minucb"
    Config = MinUCBConfig
    _config: MinUCBConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        super()._start(x0, config)
        self.beta = float(self._config.beta)
        self.gradient = self._config.gradient

    def _acquired(self, bound: LowerBound | LookAheadBound) -> Acquisition:
        """`bound` as `maximize` should see it: with its closed-form gradient, or (autograd)
        as a plain torch function."""
        return bound if self.gradient == "closed-form" else bound.__call__

    def bound(self, candidates: torch.Tensor) -> torch.Tensor:
        """μ(x) − βσ(x) of the current model at the rows of `candidates`."""
        return lower_bound(self.model, candidates, self.beta)

    def _step(self, record: UpdateRecord) -> np.ndarray:
        best = self._search(self._acquired(LowerBound(self.model, self.beta)), *self._box())
        here = float(self.bound(as_float64(self._theta).reshape(1, -1))[0])
        target = best.x.numpy() if best.value > here else self._theta.copy()
        record.probability = None
        step = target - self._theta
        self._theta = target
        return step


class LAMinUCB(MinUCB):
    """LA-MinUCB, ask/tell: MinUCB with the look-ahead query rule (see the module docstring).

    Takes every `MinUCB` argument. The pair (z, x) is searched jointly in the `2d`-dimensional
    box (θ* ± δ)², with the run's `num_restarts` and `raw_samples`.
    """

    method = "la-minucb"
    Config = LAMinUCBConfig

    def _best_query(self, source: int) -> Candidate:
        lower, upper = self._box()
        current = float(self.bound(as_float64(self._theta).reshape(1, -1))[0])
        best = self._search(
            self._acquired(LookAheadBound(self.model, self.beta)),
            torch.cat([lower, lower]),
            torch.cat([upper, upper]),
        )
        z = best.x[: self.dim].numpy()
        return Candidate(z, best.value, best.value - current)
