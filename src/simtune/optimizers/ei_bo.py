"""Vanilla Bayesian optimization with expected improvement (EI-BO, Jones et al. 1998).

As the synthetic benchmark runs it (the published benchmark's "vbo" method):
    D_0 = {(x0, y0)}                          the data start with the first query at x0
    x_{t+1} = argmax_{x ∈ [lower, upper]} log EI(x),   EI(x) = E[max(f(x) − y*, 0) | D_t]
    y* = max_i y_i                            the best *noisy* observation
one counted evaluation per step, GP with the known (fixed) hyperparameters. The published code uses
analytic EI; simtune uses BoTorch's log EI (`LogExpectedImprovement`: the same maximizer, but with
usable gradients where EI underflows far from the data), maximized by multi-start L-BFGS-B from
10 starts chosen among 512 Sobol raw samples, BoTorch's recipe (5 among 64 before issue 13, then
5 among 512 until the closed-form gradient made 10 affordable).

Compute. log EI is evaluated on the closed-form posterior of simtune's GP
(:class:`simtune.acquisition.improvement.ClosedFormLogEI`: the model is conditioned by a
Cholesky extension per observation, nothing is refit or rebuilt), not on a GPyTorch
`SingleTaskGP` rebuilt every step (`posterior="botorch"`, the earlier code path, kept as the
library's reference for the closed form). Inside L-BFGS-B its value and gradient are computed in
closed form in numpy (`ClosedFormLogEI.value_and_grad`), not by torch autograd; the raw samples
and the final candidates are scored by the torch expression. The closed form and the BoTorch
path agree to rounding for the same y*; the queries to about L-BFGS-B's tolerance (≤ 3e-8 in the
pinned cases; the BoTorch path also rounds y* to float32). Measured on objective 0 of the quick
profile at d = 52, 200 evaluations, one core of the busy 2-core machine: 269 s of CPU with the
BoTorch path and 5/64, 67 s with the closed form and 5/512 and autograd gradients; remeasured at
a load average of 8-12, 93 s with autograd gradients against 13 s with the closed-form gradient
(objectives 0-4: 10.8 s on average, at most 13 s). Before the closed-form gradient, BoTorch's
recipe of 10 starts among 512 cost about twice the L-BFGS-B work (the starts are optimized jointly,
and the joint run needs more iterations: 364 acquisition evaluations per decision in the first 80
decisions, against 190 with 5 starts); that job had used 135 s of CPU and not finished when it
was stopped. With the closed-form gradient the 10 starts are the default: objective 0 at d = 52
took 20.3 CPU-s, 6.7 at d = 20 and 3.2 at d = 4 (one job at a time beside one other job).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from simtune.optimizers.base import OptimizerConfig
from simtune.optimizers.gp_baseline import BoundedGPBaselineConfig, GPBaseline

#: How log EI is evaluated (the `posterior` argument).
POSTERIORS = ("closed-form", "botorch")
#: How L-BFGS-B gets the closed-form log EI's gradient (the `gradient` argument).
GRADIENTS = ("closed-form", "autograd")


@dataclass(frozen=True, kw_only=True)
class EIBOConfig(BoundedGPBaselineConfig):
    """The keyword arguments of :class:`EIBO` (see there), validated."""

    optimizer: ClassVar[str] = "EIBO"
    num_restarts: int = 10
    raw_samples: int = 512
    posterior: str = "closed-form"
    gradient: str = "closed-form"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.posterior not in POSTERIORS:
            raise ValueError(f"posterior must be one of {POSTERIORS}, got {self.posterior!r}")
        if self.gradient not in GRADIENTS:
            raise ValueError(f"gradient must be one of {GRADIENTS}, got {self.gradient!r}")


class EIBO(GPBaseline):
    """EI-BO: global BO with log expected improvement inside the bounds, ask/tell.

    The recommendation `theta` is the evaluated point with the highest posterior mean. (The
    published code reports the last query and scores the running maximum of f over all queries;
    the posterior-mean choice is what one would deploy on a robot, since a single noisy lucky
    observation does not make a point the recommendation.)

    The keywords `x0`, `lengthscale`, `outputscale`, `noise`, `mean`, `hyperparameters`,
    `hyperpriors`, `direction` are those of every GP baseline (:class:`GPBaseline`). Its own
    keywords, and the shared ones that mean more here:

    Args:
        bounds: `(lower, upper)` search box (required; the benchmark uses [0, 1]^d).
        num_restarts: L-BFGS-B starts for the acquisition (default 10, BoTorch's recipe).
        raw_samples: Sobol samples scored to choose the starts (default 512).
        posterior: "closed-form" (default): log EI on the closed-form posterior of simtune's GP;
            "botorch": on a BoTorch `SingleTaskGP` rebuilt every step (the same acquisition to
            rounding, about 20x slower at d = 52).
        gradient: with posterior="closed-form", "closed-form" (default): L-BFGS-B on log EI's
            numpy value and gradient; "autograd": on the torch expression and autograd (the
            same function to rounding, several times slower).
        seed: seed of the raw samples.
    """

    method = "ei-bo"
    Config = EIBOConfig
    _config: EIBOConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        super()._start(x0, config)
        self.posterior = self._config.posterior

    @property
    def theta(self) -> np.ndarray:
        """The recommendation: the best posterior-mean point among the data."""
        return self._best_mean_point()

    def _next_point(self) -> np.ndarray:
        """argmax of log EI(x; y* = max y) inside the bounds."""
        if self.posterior == "botorch":
            return self._log_ei_point(*self._box())
        return self._closed_form_log_ei_point(
            *self._box(), closed_form_gradient=self._config.gradient == "closed-form"
        )
