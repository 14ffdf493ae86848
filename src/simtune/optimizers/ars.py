"""Augmented random search (ARS, Mania et al. 2018), as the synthetic benchmark runs it.

One step (the published benchmark's "rs" method), from the centre θ:
    δ_1, …, δ_N ~ N(0, I_d)                   N = 1 + ⌊d/8⌋ directions
    r_k⁺ = f(θ + ν δ_k),  r_k⁻ = f(θ − ν δ_k)    2N counted evaluations, no centre evaluation
    keep the b directions with the largest max(r_k⁺, r_k⁻)   (b = N: all of them)
    θ ← θ + α / (b σ_R) Σ_k (r_k⁺ − r_k⁻) δ_k       σ_R = std of the 2b rewards used

The benchmark uses α = 0.02, b = N and ν = 0.2·l(d) (one tenth of the mean generating lengthscale,
docs/synthetic.md, "Generation"). With bounds, perturbed points and the centre are clipped into
them. When all rewards are equal (σ_R = 0) the differences vanish too and the step is zero.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from simtune.optimizers.base import (
    Observation,
    Optimizer,
    OptimizerConfig,
    Query,
    Routine,
    StateError,
    _array,
    _integer,
    check_direction,
    check_seed,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class ARSConfig(OptimizerConfig):
    """The keyword arguments of :class:`ARS` (see there), validated (the defaults that depend
    on the dimension are the optimizer's)."""

    nu: float
    step_size: float = 0.02
    num_directions: int | None = None
    top_directions: int | None = None
    scale_by_std: bool = True
    bounds: Any = None
    direction: str = "maximize"
    seed: int = 0

    def __post_init__(self) -> None:
        check_direction(self.direction)
        check_seed(self.seed)
        if not (np.isfinite(self.nu) and self.nu > 0):
            raise ValueError(f"nu must be a positive perturbation scale, got {self.nu!r}")
        if not (np.isfinite(self.step_size) and self.step_size > 0):
            raise ValueError(f"step_size must be positive, got {self.step_size!r}")
        if self.num_directions is not None and int(self.num_directions) < 1:
            raise ValueError(f"num_directions must be >= 1, got {self.num_directions!r}")


class ARS(Optimizer):
    """Augmented random search (Mania, Guy and Recht 2018, "Simple random search ..."), ask/tell.

    Args:
        x0: `d` start point (the first centre).
        nu: perturbation scale ν (the benchmark: 0.2·l(d), :mod:`simtune.experiments.synthetic`).
        step_size: α.
        num_directions: N, directions per step (default 1 + ⌊d/8⌋).
        top_directions: b ≤ N, directions used in the update (default N).
        scale_by_std: divide the step by the std σ_R of the rewards used (ARS "V1-t").
        bounds: optional `(lower, upper)`; queries and the centre are clipped into them.
        direction: "maximize" (default) or "minimize".
        seed: seed of the Gaussian directions.
    """

    method = "ars"
    Config = ARSConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        #: The validated configuration (what `config()` stores, with `x0`).
        c = cast(ARSConfig, config)
        self._setup(x0, c)
        nu, step_size, num_directions = c.nu, c.step_size, c.num_directions
        top_directions, scale_by_std = c.top_directions, c.scale_by_std
        self.nu = float(nu)
        self.step_size = float(step_size)
        self.num_directions = 1 + self.dim // 8 if num_directions is None else int(num_directions)
        self.top_directions = self.num_directions if top_directions is None else int(top_directions)
        if not 1 <= self.top_directions <= self.num_directions:
            raise ValueError(
                f"top_directions must lie in [1, {self.num_directions}], got {top_directions!r}"
            )
        self.scale_by_std = bool(scale_by_std)
        self._theta = self._clip(self.x0)
        self._update = 0
        self._directions = np.zeros((self.num_directions, self.dim))
        self._rewards = np.zeros((self.num_directions, 2))
        self._slot = 0
        #: The steps θ_{j+1} − θ_j taken so far (`d` each).
        self.steps: list[np.ndarray] = []

    @property
    def theta(self) -> np.ndarray:
        """The current policy (a copy)."""
        return self._theta.copy()

    def _routine(self) -> Routine:
        while True:
            self._directions = self.rng.standard_normal((self.num_directions, self.dim))
            self._rewards = np.zeros((self.num_directions, 2))
            self._slot = 0
            yield from self._round()

    def _round(self) -> Routine:
        """The rest of one update: the ± perturbation of each direction, then the step.

        The loop's variables live on the optimizer (`_directions`, `_rewards`, `_slot`), so a
        snapshot taken at any perturbation can continue it (:meth:`_resume`).
        """
        while self._slot < 2 * self.num_directions:
            k, side = divmod(self._slot, 2)
            sign = 1.0 if side == 0 else -1.0
            theta = self._clip(self._theta + sign * self.nu * self._directions[k])
            query = self._query(theta, "real", update=self._update, role="perturbation")
            observation: Observation = yield query
            self._rewards[k, side] = observation.value
            self._slot += 1
        self._step(self._directions, self._rewards)
        self._update += 1

    def _resume(self, pending: Query) -> Routine:
        observation: Observation = yield pending
        k, side = divmod(self._slot, 2)
        self._rewards[k, side] = observation.value
        self._slot += 1
        yield from self._round()
        yield from self._routine()

    def _state(self) -> dict[str, Any]:
        return {
            "theta": self._theta.copy(),
            "update": self._update,
            "steps": np.array(self.steps, dtype=np.float64).reshape(-1, self.dim),
            "directions": self._directions.copy(),
            "rewards": self._rewards.copy(),
            "slot": self._slot,
        }

    def _load_state(self, state: Mapping[str, Any]) -> None:
        n, d = self.num_directions, self.dim
        self._theta = _array(state["theta"], (d,), "theta").copy()
        self._update = _integer(state["update"], "update")
        steps = _array(state["steps"], None, "steps")
        if steps.ndim != 2 or steps.shape[1] != d:
            raise StateError(f"steps has shape {steps.shape}, expected (k, {d})")
        self.steps = [row.copy() for row in steps]
        self._directions = _array(state["directions"], (n, d), "directions").copy()
        self._rewards = _array(state["rewards"], (n, 2), "rewards").copy()
        self._slot = _integer(state["slot"], "slot")
        if not 0 <= self._slot < 2 * n:
            raise StateError(f"perturbation slot {self._slot} out of range")

    def _step(self, directions: np.ndarray, rewards: np.ndarray) -> None:
        """θ ← θ + α/(b σ_R) Σ_top (r⁺ − r⁻) δ over the b best directions (`N x d`, `N x 2`)."""
        order = np.argsort(-rewards.max(axis=1), kind="stable")[: self.top_directions]
        used = rewards[order]
        scale = 1.0
        if self.scale_by_std:
            std = float(used.std())
            scale = 1.0 / std if std > 0 else 0.0
        step = (
            self.step_size
            * scale
            / self.top_directions
            * (used[:, 0] - used[:, 1])
            @ directions[order]
        )
        new_theta = self._clip(self._theta + step)
        self.steps.append(new_theta - self._theta)
        self._theta = new_theta
        logger.debug("ARS step %d: |step| = %.3g", self._update, float(np.linalg.norm(step)))

    def _clip(self, theta: np.ndarray) -> np.ndarray:
        if self.bounds is None:
            return np.array(theta, dtype=np.float64)
        return np.clip(theta, self.bounds[0], self.bounds[1])
