"""Shared state of the GP-based baselines (EI-BO, CRBO, TuRBO, LES).

Every one of them keeps a float64 GP on the real observations, in the routine's maximize
convention, with known hyperparameters (optionally refit by MAP):

    y_i = f(x_i) + ε_i,  ε_i ~ N(0, σ_n²),  f ~ GP(m, k),  k(x, x') = σ_f² exp(−½ ‖(x − x')/l‖²)

The closed-form model is :class:`~simtune.models.gp.DerivativeGP`; a BoTorch `SingleTaskGP`
with the same data and fixed hyperparameters is built from it on demand (`DerivativeGP.to_botorch`)
for the acquisitions that BoTorch provides. Only evaluated points enter the model, and the
recommendation helpers below work on them.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch

from simtune.acquisition.improvement import ClosedFormLogEI
from simtune.acquisition.optimize import maximize
from simtune.models.fitting import hyperpriors_of
from simtune.models.gp import DerivativeGP, _kernel_from_state, _kernel_state
from simtune.models.kernels import DTYPE, SEKernel
from simtune.optimizers.base import (
    Observation,
    Optimizer,
    OptimizerConfig,
    Query,
    Routine,
    StateError,
    _integer,
    check_direction,
    check_seed,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class GPBaselineConfig(OptimizerConfig):
    """Base of the GP baselines' configurations: the shared keyword arguments and their checks.

    A subclass adds its method's own keywords as fields (after these), and redeclares a shared
    one only to change its default (`bounds` without a default where the method needs them).
    """

    #: The optimizer named in messages, and whether it is undefined without bounds.
    optimizer: ClassVar[str] = ""
    needs_bounds: ClassVar[bool] = False

    bounds: Any = None
    lengthscale: Any
    outputscale: float = 1.0
    noise: float = 0.01
    mean: float = 0.0
    num_restarts: int = 5
    raw_samples: int = 64
    hyperparameters: str = "fixed"
    hyperpriors: Mapping[str, Any] | None = None
    direction: str = "maximize"
    seed: int = 0

    def __post_init__(self) -> None:
        a = self.arguments()
        check_direction(a["direction"])
        check_seed(a["seed"])
        check_shared_arguments(self.optimizer, a, needs_bounds=self.needs_bounds)


@dataclass(frozen=True, kw_only=True)
class BoundedGPBaselineConfig(GPBaselineConfig):
    """Base of the configurations of GP baselines that search inside bounds (EI-BO, TuRBO-1,
    LES): `bounds` is required."""

    needs_bounds: ClassVar[bool] = True

    # Required here: an annotation alone would inherit the base's default None.
    bounds: Any = field()


def check_shared_arguments(name: str, arguments: Mapping[str, Any], *, needs_bounds: bool) -> None:
    """Refuse invalid shared arguments of a GP baseline (`name` is named in the messages)."""
    a = arguments
    if needs_bounds and a["bounds"] is None:
        raise ValueError(f"{name} searches inside bounds; pass bounds=(lower, upper)")
    noise = a["noise"]
    if not (np.isfinite(noise) and noise > 0):
        raise ValueError(f"noise must be a positive finite variance, got {noise!r}")
    num_restarts, raw_samples = a["num_restarts"], a["raw_samples"]
    if num_restarts < 1 or raw_samples < 1:
        raise ValueError(
            f"num_restarts and raw_samples must be >= 1, got {num_restarts}, {raw_samples}"
        )


class GPBaseline(Optimizer):
    """Base of the GP baselines: validated hyperparameters, the data model, evaluation helpers.

    Every subclass takes the shared keyword arguments, the fields of :class:`GPBaselineConfig`
    (its `Config` subclasses it), and sets up its own state in `_start` after this class's:

        x0: `d` start point; the first query.
        bounds: `(lower, upper)`, required when the method `needs_bounds`.
        lengthscale: `d` (or scalar) SE lengthscales l.
        outputscale: signal variance σ_f².
        noise: observation noise variance σ_n².
        mean: constant prior mean of f (in the user's direction).
        num_restarts: starts of the acquisition maximizer (>= 1).
        raw_samples: raw samples scored to choose the starts (>= 1).
        hyperparameters: "fixed" (default) or "map" (refit l and σ_f² before each decision once
            `2·d` points are observed; see :func:`simtune.models.fitting.fit_map`).
        hyperpriors: MAP hyperpriors.
        direction: "maximize" or "minimize".
        seed: seed of every random choice.
    """

    update_unit: ClassVar[str] = "iteration"
    #: x0 and the shared keyword arguments (the fields of GPBaselineConfig).
    SHARED_ARGUMENTS: ClassVar[tuple[str, ...]] = ("x0", *GPBaselineConfig.names())
    _config: GPBaselineConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        """The shared state from the validated `config`; a subclass extends it (after this)."""
        self._setup(x0, config)
        c = self._config
        self.kernel = SEKernel.create(c.lengthscale, c.outputscale, self.dim)
        self.noise = float(c.noise)
        self.prior_mean = float(c.mean)
        self.hyperparameters = c.hyperparameters
        self.hyperpriors = hyperpriors_of(c, self.kernel)
        self.num_restarts = int(c.num_restarts)
        self.raw_samples = int(c.raw_samples)
        self.model = self._empty_model()
        self._update = 0

    # ------------------------------------------------------------------ model
    def _empty_model(self) -> DerivativeGP:
        """The GP without data (the prior), with the current kernel."""
        return DerivativeGP(
            torch.zeros(0, self.dim, dtype=DTYPE),
            torch.zeros(0, dtype=DTYPE),
            lengthscale=self.kernel.lengthscale,
            outputscale=self.kernel.outputscale,
            noise=self.noise,
            mean=self._sign * self.prior_mean,
            dim=self.dim,
        )

    def _evaluate(self, theta: np.ndarray, *, role: str = "query") -> Routine:
        """Ask for f(theta) on the robot and condition the model on what was run."""
        query = self._query(theta, "real", update=self._update, role=role)
        observation: Observation = yield query
        self._observe(observation)
        self._update += 1

    def _loop(self) -> Routine:
        """The routine after the first evaluation: refit (if "map"), then query `_next_point()`;
        every query is one turn."""
        while True:
            self._refit()
            yield from self._evaluate(self._next_point(), role="query")

    def _next_point(self) -> np.ndarray:
        """The next query (the method's acquisition maximizer)."""
        raise NotImplementedError

    def _routine(self) -> Routine:
        yield from self._evaluate(self.x0, role="query")
        yield from self._loop()

    # ------------------------------------------------------------------ snapshots
    def _resume(self, pending: Query) -> Routine:
        # Every query of a GP baseline is followed by the same bookkeeping (`_evaluate`) and
        # then the next turn of its loop, so the model is all the position there is.
        observation: Observation = yield pending
        self._observe(observation)
        self._update += 1
        yield from self._loop()

    def _state(self) -> dict[str, Any]:
        return {
            "update": self._update,
            "kernel": _kernel_state(self.kernel),
            "model": self.model.to_state(),
        }

    def _load_state(self, state: Mapping[str, Any]) -> None:
        self._update = _integer(state["update"], "update")
        self.kernel = _kernel_from_state(state["kernel"])
        model = DerivativeGP.from_state(state["model"])
        if not isinstance(model, DerivativeGP) or model.dim != self.dim:
            raise StateError("the stored model is not a single-source GP of this dimension")
        self.model = model

    def _observe(self, observation: Observation) -> None:
        self.model = self.model.condition(observation.theta.reshape(1, -1), [observation.value])

    def _refit(self) -> None:
        """MAP refit of l and σ_f² (hyperparameters="map" and at least 2·d observations)."""
        if self.hyperparameters != "map" or self.model.n < 2 * self.dim:
            return
        from simtune.models.fitting import fit_map

        fitted = fit_map(self.model, self.hyperpriors)
        self.kernel = fitted.kernel
        self.model = fitted
        logger.debug(
            "refit lengthscale %s, outputscale %.4g",
            self.kernel.lengthscale.tolist(),
            self.kernel.outputscale,
        )

    def _botorch_model(self) -> Any:
        """BoTorch `SingleTaskGP` equal to `self.model` (fixed hyperparameters, eval mode)."""
        return self.model.to_botorch()

    def _maximize_botorch(
        self, acquisition: Any, lower: Any, upper: Any
    ) -> tuple[np.ndarray, float]:
        """Maximum (point, value) of a q = 1 BoTorch acquisition inside [lower, upper].

        Multi-start L-BFGS-B (:func:`simtune.acquisition.optimize.maximize`) with this
        optimizer's `num_restarts`, `raw_samples` and generator.
        """
        best = maximize(
            lambda x: acquisition(x.unsqueeze(-2)),
            torch.as_tensor(lower, dtype=DTYPE),
            torch.as_tensor(upper, dtype=DTYPE),
            rng=self.rng,
            num_restarts=self.num_restarts,
            raw_samples=self.raw_samples,
        )
        return best.x.detach().numpy().astype(np.float64), best.value

    def _log_ei_point(self, lower: Any, upper: Any) -> np.ndarray:
        """argmax of log EI(x; y* = max y) inside [lower, upper] (BoTorch's
        `LogExpectedImprovement`: EI's maximizer, with usable gradients where EI underflows)."""
        from botorch.acquisition import LogExpectedImprovement

        acquisition = LogExpectedImprovement(
            self._botorch_model(), best_f=float(self.model.train_Y.max())
        )
        return self._maximize_botorch(acquisition, lower, upper)[0]

    def _closed_form_log_ei_point(
        self, lower: Any, upper: Any, *, closed_form_gradient: bool = True
    ) -> np.ndarray:
        """argmax of the log EI of `_log_ei_point`, evaluated on the closed-form posterior of
        `self.model` (:class:`~simtune.acquisition.improvement.ClosedFormLogEI`; no GPyTorch
        model is built, and L-BFGS-B gets the gradient in closed form, not by autograd).

        The values agree with BoTorch's to rounding for the same float64 y* (BoTorch keeps
        the float y* of `_log_ei_point` as a float32 buffer, 1e-8 relative off); the point
        found agrees to about L-BFGS-B's tolerance (≤ 3e-8 in the pinned cases). With
        `closed_form_gradient=False`, L-BFGS-B differentiates the torch expression by autograd
        (the code before the closed-form gradient; stored studies replay with it)."""
        model = self.model
        best_f = float(model.train_Y.max())
        acquisition = ClosedFormLogEI(model, best_f)
        best = maximize(
            acquisition if closed_form_gradient else acquisition.__call__,
            torch.as_tensor(lower, dtype=DTYPE),
            torch.as_tensor(upper, dtype=DTYPE),
            rng=self.rng,
            num_restarts=self.num_restarts,
            raw_samples=self.raw_samples,
        )
        return best.x.detach().numpy().astype(np.float64)

    # ------------------------------------------------------------------ recommendations
    def _best_mean_point(self) -> np.ndarray:
        """The evaluated point with the highest posterior mean (x0 before any data)."""
        if self.model.n == 0:
            return self.x0.copy()
        mean = self.model.posterior(self.model.train_X).mean
        return self.model.train_X[int(torch.argmax(mean))].numpy().copy()

    def _box(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The bounds as float64 tensors (`d`, `d`)."""
        if self.bounds is None:
            raise ValueError(f"{type(self).__name__} has no bounds to search in")
        return torch.as_tensor(self.bounds[0], dtype=DTYPE), torch.as_tensor(
            self.bounds[1], dtype=DTYPE
        )

    def _torch_generator(self) -> torch.Generator:
        """A torch Generator seeded from `self.rng` (one draw per call)."""
        return torch.Generator().manual_seed(int(self.rng.integers(2**63 - 1)))
