"""MPD: local BO by maximizing the probability of descent (Nguyen, Wu, Gardner and Garnett,
"Local Bayesian optimization via maximizing probability of descent", NeurIPS 2022).

GIBO's loop with two changes (routines maximize, so descent is ascent here; formulas in
:mod:`simtune.acquisition.descent`). One policy update:
    1. evaluate θ* on the robot (as GIBO and the authors' code);
    2. query b points (b = `max_queries_per_step`, default d), each the maximizer in the box
       θ* ± δ of the expected squared ascent score E_y[μ_xᵀ Σ_x⁻¹ μ_x], the closed-form
       acquisition whose square root is the argument of p* = Φ(√(μᵀΣ⁻¹μ)) after the query;
    3. walk: while the most probable ascent direction v* = Σ⁻¹μ/‖Σ⁻¹μ‖ at the current point
       ascends with probability p* ≥ `threshold`, move the point by `walk_step`·v* and
       recompute (μ, Σ) there; θ* becomes the end of the walk (at most `max_walk_steps` moves).
Published defaults (synthetic benchmark): b = d, δ = 0.2, window 5·d, threshold 0.65, walk
step 0.01, at most 10 000 moves, fixed hyperparameters.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from simtune.acquisition.descent import ExpectedAscent, most_probable_ascent
from simtune.optimizers.base import OptimizerConfig, unused
from simtune.optimizers.gibo import GIBO, GIBOConfig, UpdateRecord

_STEP_IS_THE_WALK = "the step is a walk along the most probable ascent direction"


@dataclass(frozen=True, kw_only=True)
class MPDConfig(GIBOConfig):
    """The keyword arguments of :class:`MPD` (see there): GIBO's but the step's, and the
    walk's."""

    optimizer: ClassVar[str] = "MPD"

    eta: float | Mapping[int, float] = unused(0.25, _STEP_IS_THE_WALK)
    normalize_step: bool = unused(True, _STEP_IS_THE_WALK)
    threshold: float = 0.65
    walk_step: float = 0.01
    max_walk_steps: int = 10_000

    def __post_init__(self) -> None:
        if not 0.5 <= self.threshold < 1:
            raise ValueError(f"threshold must lie in [0.5, 1), got {self.threshold!r}")
        if not (np.isfinite(self.walk_step) and self.walk_step > 0):
            raise ValueError(f"walk_step must be a positive length, got {self.walk_step!r}")
        if int(self.max_walk_steps) < 0:
            raise ValueError(f"max_walk_steps must be >= 0, got {self.max_walk_steps!r}")
        super().__post_init__()


class MPD(GIBO):
    """MPD, ask/tell: GIBO's loop with the probability-of-descent acquisition and walk.

    Takes every `GIBO` argument but `eta` and `normalize_step` (the walk sets the step; they
    are refused) plus:

    Args:
        threshold: the walk continues while p* ≥ threshold (published: 0.65).
        walk_step: Euclidean length of one move along v* (published: 0.01).
        max_walk_steps: most moves per update (published: 10 000).

    With bounds, components of v* that push θ* out of an active bound are dropped (as GIBO's
    projected step) and every move is clipped into the bounds; the walk also stops when a move
    no longer changes θ*.
    """

    method = "mpd"
    Config = MPDConfig
    _config: MPDConfig

    def _start(self, x0: Any, config: OptimizerConfig) -> None:
        super()._start(x0, config)
        self.threshold = float(self._config.threshold)
        self.walk_step = float(self._config.walk_step)
        self.max_walk_steps = int(self._config.max_walk_steps)
        #: Moves of the walk in each update (for reports).
        self.walk_lengths: list[int] = []

    def _acquisition(self, source: int) -> tuple[Any, float]:
        acquisition = ExpectedAscent(self.model, self._theta)
        return (lambda x: acquisition(x, source)), acquisition.current

    def _step(self, record: UpdateRecord) -> np.ndarray:
        start = self._theta.copy()
        theta = start.copy()
        moves = 0
        probability = None
        while True:
            posterior = self.model.gradient_posterior(theta)
            ascent = most_probable_ascent(posterior.mean, posterior.covariance)
            probability = ascent.probability
            if probability < self.threshold or moves >= self.max_walk_steps:
                break
            target = self._move(theta, ascent.direction.numpy())
            if np.array_equal(target, theta):
                break
            theta, moves = target, moves + 1
        self.walk_lengths.append(moves)
        record.probability = probability
        self._theta = theta
        return theta - start

    def _move(self, theta: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """θ + walk_step·v, projected at active bounds and clipped into them."""
        if self.bounds is not None:
            lower, upper = self.bounds
            blocked = ((theta <= lower) & (direction < 0)) | ((theta >= upper) & (direction > 0))
            direction = np.where(blocked, 0.0, direction)
        norm = float(np.linalg.norm(direction))
        if norm == 0.0:
            return theta
        target = theta + self.walk_step * direction / norm
        if self.bounds is not None:
            target = np.clip(target, self.bounds[0], self.bounds[1])
        return target
